//! Load on `flumecal serve` during a calibration (a benchmark, not a test): the calibration's
//! wall time with no clients, then with 50 clients polling its status and 20 holding its
//! event stream, all on loopback; the poll latency percentiles.
//!
//! Needs the release binary: `cargo build --release && cargo bench --bench serve_load`.
//! Env: FLUMECAL_LOAD_POLLERS (50), FLUMECAL_LOAD_STREAMS (20), FLUMECAL_LOAD_INTERVAL_MS
//! (each poller's pause between requests, 1000: a dashboard's pace). About 2 minutes on 2 cores.

use flumecal::packing;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn request(port: u16, method: &str, path: &str, content_type: &str, body: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).ok();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).ok();
    s.write_all(body).ok();
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).to_string();
    let code = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (
        code,
        text.split_once("\r\n\r\n")
            .map(|b| b.1.to_string())
            .unwrap_or_default(),
    )
}

fn submit(port: u16, parts: &[(String, Vec<u8>)]) -> String {
    let boundary = "flumecal-load-7c2";
    let mut body = Vec::new();
    for (name, bytes) in parts {
        body.extend_from_slice(
            format!("--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}\"\r\n\r\n").as_bytes(),
        );
        body.extend_from_slice(bytes);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    let (code, answer) = request(
        port,
        "POST",
        "/api/calibrations",
        &format!("multipart/form-data; boundary={boundary}"),
        &body,
    );
    assert_eq!(code, 201, "{answer}");
    let v: serde_json::Value = serde_json::from_str(&answer).unwrap();
    v["id"].as_str().unwrap().to_string()
}

fn wait_done(port: u16, id: &str) -> f64 {
    loop {
        let (_, body) = request(
            port,
            "GET",
            &format!("/api/calibrations/{id}"),
            "text/plain",
            b"",
        );
        let v: serde_json::Value = serde_json::from_str(&body).unwrap_or_default();
        match v["state"].as_str() {
            Some("done") => break,
            Some("failed") | Some("cancelled") => panic!("calibration ended {v}"),
            _ => std::thread::sleep(Duration::from_millis(250)),
        }
    }
    let (_, report) = request(
        port,
        "GET",
        &format!("/api/calibrations/{id}/report"),
        "text/plain",
        b"",
    );
    let r: serde_json::Value = serde_json::from_str(&report).unwrap();
    r["wall_seconds"].as_f64().unwrap()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() as f64 - 1.0) * q).round() as usize]
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let binary = root.join("target/release/flumecal");
    assert!(
        binary.exists(),
        "build the release binary first: cargo build --release"
    );
    let dir = std::env::temp_dir().join(format!("flumecal-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = flumecal::flume::Scene::from_file(&root.join("tests/data/calib.toml")).unwrap();
    let mut parts: Vec<(String, Vec<u8>)> = Vec::new();
    for seed in [1, 2] {
        let (p, _) = packing::fill(&scene, seed, true).unwrap();
        let path = dir.join(format!("a19_s{seed}.csv"));
        packing::write(&path, &p, None).unwrap();
        parts.push((format!("a19_s{seed}.csv"), std::fs::read(&path).unwrap()));
    }
    let mut csv = String::from("t,area_ratio\n");
    for k in 0..=30 {
        csv += &format!("{},{}\n", k as f64 * 0.01, 1.0 - 0.015 * k as f64);
    }
    parts.push(("area_19.csv".into(), csv.into_bytes()));
    let config = "packing_seeds = [1, 2]\npacking_dir = \".\"\n[[targets]]\nangle = 19.0\ndata = \"area_19.csv\"\n\
        [search]\nstrategy = \"bayes\"\nmax_evaluations = 12\n\
        [scene]\ndownstream_length = 0.3\n[scene.reservoir]\nlength = 0.2\nheight = 0.25\nwidth = 0.08\n\
        [scene.spheres]\ndiameter = 0.016\ncount = 250\n";
    parts.insert(0, ("config".into(), config.as_bytes().to_vec()));

    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut server: Child = Command::new(&binary)
        .args([
            "serve",
            "--addr",
            &format!("127.0.0.1:{port}"),
            "--dir",
            dir.join("state").to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        std::thread::sleep(Duration::from_millis(50));
    }

    // 1. no clients
    let quiet = wait_done(port, &submit(port, &parts));
    // 2. the same calibration (a fresh folder) under load
    let pollers = env("FLUMECAL_LOAD_POLLERS", 50);
    let streams = env("FLUMECAL_LOAD_STREAMS", 20);
    let pause = Duration::from_millis(env("FLUMECAL_LOAD_INTERVAL_MS", 1000) as u64);
    let id = submit(port, &parts);
    let stop = Arc::new(AtomicBool::new(false));
    let latencies = Arc::new(Mutex::new(Vec::<f64>::new()));
    let mut handles = Vec::new();
    for _ in 0..pollers {
        let (stop, latencies, id) = (stop.clone(), latencies.clone(), id.clone());
        handles.push(std::thread::spawn(move || {
            let started = Instant::now();
            while !stop.load(Ordering::Relaxed) && started.elapsed() < Duration::from_secs(600) {
                let t = Instant::now();
                let (code, _) = request(
                    port,
                    "GET",
                    &format!("/api/calibrations/{id}"),
                    "text/plain",
                    b"",
                );
                if code == 200 {
                    latencies
                        .lock()
                        .unwrap()
                        .push(t.elapsed().as_secs_f64() * 1e3);
                }
                std::thread::sleep(pause);
            }
        }));
    }
    let events = Arc::new(Mutex::new(0usize));
    for _ in 0..streams {
        let (stop, events, id) = (stop.clone(), events.clone(), id.clone());
        handles.push(std::thread::spawn(move || {
            let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
            s.set_read_timeout(Some(Duration::from_millis(500))).ok();
            let _ = s.write_all(
                format!("GET /api/calibrations/{id}/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                    .as_bytes(),
            );
            let mut buf = [0u8; 8192];
            let started = Instant::now();
            while !stop.load(Ordering::Relaxed) && started.elapsed() < Duration::from_secs(600) {
                if let Ok(n) = s.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    let seen = String::from_utf8_lossy(&buf[..n]).matches("data: ").count();
                    *events.lock().unwrap() += seen;
                }
            }
        }));
    }
    let loaded = wait_done(port, &id);
    stop.store(true, Ordering::Relaxed);
    for h in handles {
        let _ = h.join();
    }
    let _ = server.kill();
    let _ = server.wait();
    let mut l = latencies.lock().unwrap().clone();
    l.sort_by(f64::total_cmp);
    println!("calibration (12 evaluations, reduced scene), wall time from its report:");
    println!("  no clients: {quiet:.2} s");
    println!(
        "  {pollers} pollers + {streams} event streams: {loaded:.2} s ({:+.1} %)",
        100.0 * (loaded / quiet - 1.0)
    );
    println!(
        "  status polls: {} answered; latency p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        l.len(),
        percentile(&l, 0.5),
        percentile(&l, 0.9),
        percentile(&l, 0.99),
        l.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "  events received over the streams: {}",
        events.lock().unwrap()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
