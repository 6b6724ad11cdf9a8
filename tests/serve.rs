//! `flumecal serve` over HTTP on a loopback port, and its dashboard in headless Chromium.
//! The client is a few lines over `TcpStream` (HTTP/1.1, `Connection: close`).

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flumecal"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Server {
    child: Child,
    port: u16,
}

impl Server {
    fn start(dir: &Path, port: u16, extra: &[&str]) -> Server {
        let child = bin()
            .args([
                "serve",
                "--addr",
                &format!("127.0.0.1:{port}"),
                "--dir",
                dir.to_str().unwrap(),
            ])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let start = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "server did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Server { child, port }
    }

    fn kill(mut self) {
        self.child.kill().unwrap(); // SIGKILL
        self.child.wait().unwrap();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One request; returns (status, body). The body is read to the end (the server closes).
fn request(
    port: u16,
    method: &str,
    path: &str,
    headers: &[(&str, String)],
    body: &[u8],
) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let mut head = format!("{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Length: {}\r\n", body.len());
    for (k, v) in headers {
        head += &format!("{k}: {v}\r\n");
    }
    head += "\r\n";
    s.write_all(head.as_bytes()).unwrap();
    // a server may answer (413) before reading it all: a broken pipe then is no error
    let _ = s.write_all(body);
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).to_string();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|b| b.1.to_string())
        .unwrap_or_default();
    (status, body)
}

fn get(port: u16, path: &str) -> (u16, String) {
    request(port, "GET", path, &[], &[])
}

/// A multipart/form-data body of named parts.
fn multipart(parts: &[(&str, Vec<u8>)]) -> (String, Vec<u8>) {
    let boundary = "flumecal-test-boundary-7d1e";
    let mut body = Vec::new();
    for (name, bytes) in parts {
        body.extend_from_slice(
            format!("--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}\"\r\nContent-Type: application/octet-stream\r\n\r\n").as_bytes(),
        );
        body.extend_from_slice(bytes);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), body)
}

fn submit(port: u16, parts: &[(&str, Vec<u8>)], token: Option<&str>) -> (u16, String) {
    let (content_type, body) = multipart(parts);
    let mut headers = vec![("Content-Type", content_type)];
    if let Some(t) = token {
        headers.push(("Authorization", format!("Bearer {t}")));
    }
    request(port, "POST", "/api/calibrations", &headers, &body)
}

fn json(body: &str) -> serde_json::Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

/// The reduced scene's packings 1 and 2 and a curve, and a calibration config over them.
struct Inputs {
    dir: PathBuf,
    parts: Vec<(&'static str, Vec<u8>)>,
}

fn inputs(tag: &str, max_evaluations: usize) -> Inputs {
    use flumecal::packing;
    let dir = std::env::temp_dir().join(format!("flumecal-serve-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = flumecal::flume::Scene::from_file(Path::new("tests/data/calib.toml")).unwrap();
    for seed in [1, 2] {
        let (p, _) = packing::fill(&scene, seed, true).unwrap();
        packing::write(&dir.join(format!("a19_s{seed}.csv")), &p, None).unwrap();
    }
    let mut csv = String::from("t,area_ratio\n");
    for k in 0..=10 {
        csv += &format!("{},{}\n", k as f64 * 0.01, 1.0 - 0.02 * k as f64);
    }
    std::fs::write(dir.join("area_19.csv"), &csv).unwrap();
    let levels = if max_evaluations > 5 {
        "[3, 3, 1]"
    } else {
        "[2, 2, 1]"
    };
    let config = format!(
        "packing_seeds = [1, 2]\npacking_dir = \".\"\n[[targets]]\nangle = 19.0\ndata = \"area_19.csv\"\n\
         [bounds]\nf_ss = [0.1, 0.45]\nf_sb = [0.1, 0.45]\nf_sw = [0.1, 0.1]\n\
         [search]\ngrid_levels = {levels}\nnelder_mead_starts = 0\nmax_evaluations = {max_evaluations}\nbatch_size = 1\n\
         [scene]\ndownstream_length = 0.3\n[scene.reservoir]\nlength = 0.2\nheight = 0.25\nwidth = 0.08\n\
         [scene.spheres]\ndiameter = 0.016\ncount = 250\n"
    );
    std::fs::write(dir.join("config.toml"), &config).unwrap();
    let read = |n: &str| std::fs::read(dir.join(n)).unwrap();
    let parts = vec![
        ("config", config.into_bytes()),
        ("area_19.csv", read("area_19.csv")),
        ("a19_s1.csv", read("a19_s1.csv")),
        ("a19_s2.csv", read("a19_s2.csv")),
    ];
    Inputs { dir, parts }
}

/// The report of `flumecal calibrate` on the same inputs, into `<inputs>/<name>`.
fn cli_report(inputs: &Inputs, name: &str) -> serde_json::Value {
    let out = inputs.dir.join(name);
    let o = bin()
        .args(["calibrate", "--config"])
        .arg(inputs.dir.join("config.toml"))
        .arg("--out")
        .arg(&out)
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    json(&std::fs::read_to_string(out.join("report.json")).unwrap())
}

/// Waits (at most a minute) until calibration `id` has recorded `n` evaluations.
fn wait_evaluations(port: u16, id: &str, n: u64) {
    let start = Instant::now();
    while json(&get(port, &format!("/api/calibrations/{id}")).1)["evaluations_done"]
        .as_u64()
        .unwrap()
        < n
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "fewer than {n} evaluations"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_state(port: u16, id: &str, states: &[&str], limit: Duration) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let (code, body) = get(port, &format!("/api/calibrations/{id}"));
        assert_eq!(code, 200, "{body}");
        let v = json(&body);
        if states.contains(&v["state"].as_str().unwrap()) {
            return v;
        }
        assert!(
            start.elapsed() < limit,
            "still {} after {limit:?}",
            v["state"]
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The DOM of `url` after headless Chromium ran its scripts (10 s of virtual time).
fn dump_dom(chromium: &str, profile: &Path, url: &str) -> String {
    let o = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=10000",
            "--timeout=20000",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Polls the status at `path` until its state is no longer "running".
fn wait_finished(port: u16, path: &str, limit: Duration) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let v = json(&get(port, path).1);
        if v["state"] != "running" {
            return v;
        }
        assert!(start.elapsed() < limit, "{path}: {v}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn objectives(report: &serde_json::Value) -> Vec<serde_json::Value> {
    report["evaluations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["objective"].clone())
        .collect()
}

#[test]
fn submit_watch_events_fetch_report_and_plots_cancel_and_refuse_bad_uploads() {
    let inputs = inputs("api", 5);
    let state = inputs.dir.join("state");
    let server = Server::start(&state, free_port(), &[]);
    let port = server.port;

    // bad uploads: the CLI's message with the line, part names that are paths, paths in the
    // config that leave the upload, a request over the size limit
    let mut bad = inputs.parts.clone();
    bad[0].1 =
        b"[search]\nmax_evaluations = 0\n[[targets]]\nangle = 19.0\ndata = \"area_19.csv\"\n"
            .to_vec();
    let (code, body) = submit(port, &bad, None);
    assert_eq!(code, 400, "{body}");
    assert!(
        body.contains("config:2") && body.contains("max_evaluations"),
        "{body}"
    );
    let mut traversal = inputs.parts.clone();
    traversal.push(("../escape.csv", b"t,area_ratio\n".to_vec()));
    let (code, body) = submit(port, &traversal, None);
    assert!(
        code == 400 && body.contains("never a path"),
        "{code} {body}"
    );
    let mut outside = inputs.parts.clone();
    outside[0].1 = String::from_utf8(outside[0].1.clone())
        .unwrap()
        .replace("\"area_19.csv\"", "\"/etc/passwd\"")
        .into_bytes();
    let (code, body) = submit(port, &outside, None);
    assert!(
        code == 400 && body.contains("not an uploaded file"),
        "{code} {body}"
    );
    let mut huge = inputs.parts.clone();
    huge.push((
        "big.csv",
        vec![b'0'; (flumecal::serve::MAX_REQUEST_BYTES) + 1024],
    ));
    let (code, _) = submit(port, &huge, None);
    assert_eq!(code, 413);
    // nothing was queued by them
    let (_, list) = get(port, "/api/calibrations");
    assert_eq!(json(&list).as_array().unwrap().len(), 0);

    // submit, and watch the event stream to the end
    let (code, body) = submit(port, &inputs.parts, None);
    assert_eq!(code, 201, "{body}");
    let id = json(&body)["id"].as_str().unwrap().to_string();
    let done = wait_state(port, &id, &["done", "failed"], Duration::from_secs(120));
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["evaluations_done"], 5);
    let (code, report) = get(port, &format!("/api/calibrations/{id}/report"));
    assert_eq!(code, 200);
    let report = json(&report);
    assert_eq!(report["evaluations"].as_array().unwrap().len(), 5);
    assert_eq!(
        done["best"]["friction"],
        report["best_evaluation"]["friction"]
    );
    let mut names = vec!["best", "objective"];
    if !report["posterior"].is_null() {
        names.push("posterior");
    }
    for plot in names {
        let (code, svg) = get(port, &format!("/api/calibrations/{id}/plots/{plot}.svg"));
        assert!(code == 200 && svg.starts_with("<svg"), "{plot}: {code}");
    }
    let (code, _) = get(
        port,
        &format!("/api/calibrations/{id}/plots/..%2Fstatus.json"),
    );
    assert_eq!(code, 404);
    // a forward run from its best friction: A(t) and plots
    let body = format!("{{\"calibration\": \"{id}\", \"until\": 0.05}}");
    let (code, answer) = request(
        port,
        "POST",
        "/api/simulations",
        &[("Content-Type", "application/json".into())],
        body.as_bytes(),
    );
    assert_eq!(code, 201, "{answer}");
    let sim = json(&answer)["id"].as_str().unwrap().to_string();
    let status = wait_finished(
        port,
        &format!("/api/simulations/{sim}"),
        Duration::from_secs(60),
    );
    assert_eq!(status["state"], "done", "{status}");
    assert_eq!(status["friction"], report["headline"]["friction"]);
    let (code, area) = get(port, &format!("/api/simulations/{sim}/area.csv"));
    assert!(
        code == 200 && area.starts_with("t,area_ratio"),
        "{code} {area}"
    );
    let last_t: f64 = area
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((last_t - 0.05).abs() < 1e-9, "ends at {last_t}");
    let (code, svg) = get(port, &format!("/api/simulations/{sim}/area.svg"));
    assert!(code == 200 && svg.starts_with("<svg"));
    let (code, _) = request(
        port,
        "POST",
        "/api/simulations",
        &[],
        b"{\"calibration\": \"999\"}",
    );
    assert_eq!(code, 404);
    let (code, answer) = request(
        port,
        "POST",
        "/api/simulations",
        &[],
        b"{\"calibraton\": \"1\"}",
    );
    assert!(
        code == 400 && answer.contains("calibraton"),
        "{code} {answer}"
    );

    // a prediction with a band from its headline point on both packings, compared with the
    // uploaded measurement at 19 degrees
    let body = format!("{{\"calibration\": \"{id}\", \"angle\": 19.0, \"samples\": 1}}");
    let (code, answer) = request(port, "POST", "/api/predictions", &[], body.as_bytes());
    assert_eq!(code, 201, "{answer}");
    let pid = json(&answer)["id"].as_str().unwrap().to_string();
    let predicted = wait_finished(
        port,
        &format!("/api/predictions/{pid}"),
        Duration::from_secs(120),
    );
    assert_eq!(predicted["state"], "done", "{predicted}");
    let p = &predicted["prediction"];
    assert_eq!(
        (p["runs"].as_u64(), p["failed"].as_u64()),
        (Some(2), Some(0))
    );
    assert_eq!(p["draws"][0], report["headline"]["friction"], "{p}");
    let area = &p["observables"][0];
    assert_eq!(area["observable"], "area");
    let inside = area["measured"]["inside"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&inside), "{area}");
    let (code, csv) = get(port, &format!("/api/predictions/{pid}/area.csv"));
    assert!(
        code == 200 && csv.starts_with("t,median,lo,hi,lo_measured,hi_measured,measured,inside"),
        "{code} {csv}"
    );
    assert_eq!(csv.lines().count(), 12, "11 measured times");
    let (code, svg) = get(port, &format!("/api/predictions/{pid}/area.svg"));
    assert!(code == 200 && svg.starts_with("<svg"));
    let (code, _) = get(port, &format!("/api/predictions/{pid}/..%2Fstatus.json"));
    assert_eq!(code, 404);
    // refusals: an angle out of range, an unknown key, and draws without a posterior
    for (body, code, says) in [
        (
            format!("{{\"calibration\": \"{id}\", \"angle\": 75.0}}"),
            400,
            "angle",
        ),
        (
            format!("{{\"calibration\": \"{id}\", \"angel\": 19.0}}"),
            400,
            "angel",
        ),
        (
            "{\"calibration\": \"999\", \"angle\": 19.0}".to_string(),
            404,
            "999",
        ),
    ] {
        let (c, answer) = request(port, "POST", "/api/predictions", &[], body.as_bytes());
        assert!(c == code && answer.contains(says), "{body}: {c} {answer}");
    }
    if report["posterior"].is_null() {
        let body = format!("{{\"calibration\": \"{id}\", \"angle\": 19.0}}");
        let (c, answer) = request(port, "POST", "/api/predictions", &[], body.as_bytes());
        assert!(c == 409 && answer.contains("--samples 1"), "{c} {answer}");
    }

    // the same inputs through the CLI give the same report
    let cli = cli_report(&inputs, "cli");
    assert_eq!(objectives(&cli), objectives(&report));

    // the event stream of a running calibration: one event per evaluation, then its end
    let (_, body) = submit(port, &inputs.parts, None);
    let second = json(&body)["id"].as_str().unwrap().to_string();
    let events = read_events(port, &second, Duration::from_secs(120));
    let kinds: Vec<&str> = events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(
        kinds.iter().filter(|k| **k == "evaluation").count(),
        5,
        "{kinds:?}"
    );
    assert_eq!(
        events.last().unwrap()["status"]["state"],
        "done",
        "{:?}",
        events.last()
    );

    // cancel: a longer calibration stops after the runs in flight, its evaluations kept
    let long = self::inputs("long", 10);
    let (_, body) = submit(port, &long.parts, None);
    let third = json(&body)["id"].as_str().unwrap().to_string();
    wait_evaluations(port, &third, 1);
    let (code, _) = request(
        port,
        "DELETE",
        &format!("/api/calibrations/{third}"),
        &[],
        &[],
    );
    assert_eq!(code, 200);
    let v = wait_state(
        port,
        &third,
        &["cancelled", "done"],
        Duration::from_secs(60),
    );
    assert_eq!(v["state"], "cancelled", "{v}");
    assert!(v["evaluations_done"].as_u64().unwrap() < 10);
    let kept = std::fs::read_dir(state.join(&third).join("out/evaluations"))
        .unwrap()
        .count();
    assert!(kept >= 1, "finished evaluations kept");

    // the dashboard of a finished calibration in headless Chromium shows its best friction
    let chromium = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| Path::new(p).exists())
        .expect("headless Chromium is needed for the dashboard test: apt-get install chromium (.ci/run does)");
    let url = format!("http://127.0.0.1:{port}/#/calibrations/{id}");
    let profile = inputs.dir.join("chromium-profile");
    let dom = dump_dom(chromium, &profile, &url);
    let f = report["best_evaluation"]["friction"].as_array().unwrap();
    let shown = format!(
        "f_ss = {:.4}, f_sb = {:.4}, f_sw = {:.4}",
        f[0].as_f64().unwrap(),
        f[1].as_f64().unwrap(),
        f[2].as_f64().unwrap()
    );
    assert!(
        dom.contains(&shown),
        "the dashboard does not show `{shown}`:\n{dom}"
    );
    assert!(
        dom.contains("Posterior") && dom.contains("Evaluations"),
        "{dom}"
    );
    // the prediction's page shows the band beside the measurement and the share inside
    let dom = dump_dom(
        chromium,
        &profile,
        &format!("http://127.0.0.1:{port}/#/predictions/{pid}"),
    );
    let share = format!("{:.0} %", 100.0 * inside);
    assert!(
        dom.contains("measured points inside the band")
            && dom.contains(&share)
            && dom.contains(&format!("/api/predictions/{pid}/area.svg")),
        "the prediction page does not show its band and `{share}`:\n{dom}"
    );
    let shot = std::env::temp_dir().join("flumecal-dashboard.png");
    let _ = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=10000",
            "--timeout=20000",
            "--window-size=1200,2000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(&url)
        .output();
    println!("dashboard screenshot: {}", shot.display());
    drop(server);
    let _ = std::fs::remove_dir_all(&inputs.dir);
    let _ = std::fs::remove_dir_all(&long.dir);
}

/// Reads the event stream of `id` until its state is final; the `data:` payloads.
fn read_events(port: u16, id: &str, limit: Duration) -> Vec<serde_json::Value> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    s.write_all(
        format!("GET /api/calibrations/{id}/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").as_bytes(),
    )
    .unwrap();
    let start = Instant::now();
    let mut raw = String::new();
    let mut buf = [0u8; 4096];
    loop {
        if let Ok(n) = s.read(&mut buf) {
            if n == 0 {
                break;
            }
            raw += &String::from_utf8_lossy(&buf[..n]);
        }
        let events: Vec<serde_json::Value> = raw
            .lines()
            .filter_map(|l| l.strip_prefix("data: "))
            .filter_map(|d| serde_json::from_str(d).ok())
            .collect();
        if let Some(last) = events.last() {
            if ["done", "failed", "cancelled"]
                .contains(&last["status"]["state"].as_str().unwrap_or(""))
            {
                return events;
            }
        }
        assert!(start.elapsed() < limit, "stream did not end: {raw}");
    }
    panic!("stream closed early: {raw}");
}

#[test]
fn a_server_killed_with_kill_9_finishes_its_calibration_after_a_restart_with_the_same_report() {
    let inputs = inputs("kill", 5);
    let state = inputs.dir.join("state-kill");
    let port = free_port();
    let server = Server::start(&state, port, &[]);
    let (code, body) = submit(port, &inputs.parts, None);
    assert_eq!(code, 201, "{body}");
    let id = json(&body)["id"].as_str().unwrap().to_string();
    wait_evaluations(port, &id, 2);
    server.kill();
    let server = Server::start(&state, port, &[]);
    let done = wait_state(port, &id, &["done", "failed"], Duration::from_secs(120));
    assert_eq!(done["state"], "done", "{done}");
    let report = json(&get(port, &format!("/api/calibrations/{id}/report")).1);
    assert!(
        report["reused"].as_u64().unwrap() >= 2,
        "the restart reused the stored runs"
    );
    // an uninterrupted calibration of the same inputs
    let clean = cli_report(&inputs, "uninterrupted");
    assert_eq!(objectives(&report), objectives(&clean));
    assert_eq!(report["best_evaluation"], clean["best_evaluation"]);
    assert_eq!(report["posterior"], clean["posterior"]);
    drop(server);
    let _ = std::fs::remove_dir_all(&inputs.dir);
}

#[test]
fn a_token_is_required_beyond_loopback_and_checked_when_given() {
    let dir = tempfile::tempdir().unwrap();
    // binding all interfaces without a token: refused before anything listens
    let o = bin()
        .args([
            "serve",
            "--addr",
            "0.0.0.0:0",
            "--dir",
            dir.path().to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--token"));
    // with a token on loopback: the API wants it, the page does not
    let server = Server::start(dir.path(), free_port(), &["--token", "s3cret"]);
    let (code, _) = get(server.port, "/api/calibrations");
    assert_eq!(code, 401);
    let (code, body) = request(
        server.port,
        "GET",
        "/api/calibrations",
        &[("Authorization", "Bearer s3cret".into())],
        &[],
    );
    assert_eq!((code, body.trim()), (200, "[]"));
    let (code, _) = request(
        server.port,
        "GET",
        "/api/calibrations",
        &[("Authorization", "Bearer wrong".into())],
        &[],
    );
    assert_eq!(code, 401);
    let (code, page) = get(server.port, "/");
    assert!(code == 200 && page.contains("flumecal"));
}
