//! End-to-end tests of the `flumecal` binary in temporary folders: exit codes, messages,
//! locks, interruption and resumption (issues: robustness, flume, calibration).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_flumecal"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts that `o` exited with `code` and that its stderr holds every one of `needles`.
fn assert_fails(o: &Output, code: i32, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(code), "{err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` missing from: {err}");
    }
}

/// A folder with a small packing (tests/data/small.toml, seed 1) and a measured curve.
fn fixture() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("flumecal-cli-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("packings")).unwrap();
        let packing = dir.join("packings/a24_s1.csv");
        let o = run(&["fill", "--scene", "tests/data/small.toml", "--seed", "1", "--out", packing.to_str().unwrap(), "--quiet"]);
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::copy(&packing, dir.join("packings/a24_s2.csv")).unwrap();
        std::fs::write(dir.join("area.csv"), "t,area_ratio\n0,1\n0.02,0.99\n0.04,0.97\n0.06,0.94\n0.08,0.9\n").unwrap();
        std::fs::write(
            dir.join("calib.toml"),
            format!(
                "packing_seeds = [1, 2]\npacking_dir = \"{}\"\n[[targets]]\nangle = 24.0\ndata = \"{}\"\n[scene]\ndownstream_length = 0.2\n[scene.reservoir]\nlength = 0.1\nheight = 0.2\nwidth = 0.06\n[scene.spheres]\ncount = 200\n[search]\ngrid_levels = [3, 2, 1]\nbatch_size = 2\nnelder_mead_starts = 0\nmax_evaluations = 8\n",
                dir.join("packings").display(),
                dir.join("area.csv").display()
            ),
        )
        .unwrap();
        dir
    })
}

#[test]
fn contact_prints_constants_as_table_and_json() {
    let o = run(&["contact"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("sphere_sphere") && text.contains("k_n"),
        "{text}"
    );
    let o = run(&["contact", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // glass pair at 1 m/s: Hertz time 5.05e-5 s (PHYSICS.md / LAMMPS peer)
    let tau = v["pairs"][0]["contact_time"].as_f64().unwrap();
    assert!((tau / 5.05e-5 - 1.0).abs() < 2e-3, "{tau}");
    assert!(text.contains("(shortest contact duration / 25)"), "{text}");
    // a scene's own time step is printed as such
    let scene = fixture().join("dt.toml");
    std::fs::write(&scene, "time_step = 1e-6\n").unwrap();
    let o = run(&["contact", "--config", scene.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("time step: 1.0000e-6 s (the scene's time_step)"),
        "{text}"
    );
}

#[test]
fn bad_inputs_exit_2_naming_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("bad.csv");
    std::fs::write(&data, "t,area_ratio\n0,1\n0.1,0.9\n0.1,0.8\n").unwrap();
    let out = dir.path().join("out");
    let o = run(&[
        "calibrate",
        "--angle",
        "19",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_fails(&o, 2, &["bad.csv:4: field `t`"]);
    let o = run(&[
        "calibrate",
        "--angle",
        "75",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails(&o, 2, &["angle", "75"]);
    let scene = dir.path().join("scene.toml");
    std::fs::write(
        &scene,
        "angle = 19\n[spheres]\ndiameter = 0.016\ncolour = \"red\"\n",
    )
    .unwrap();
    let o = run(&["contact", "--config", scene.to_str().unwrap()]);
    assert_fails(&o, 2, &["scene.toml:4", "colour"]);
    let o = run(&[
        "simulate",
        "--packing",
        "nowhere.csv",
        "--friction",
        "0.3,3,0.1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails(&o, 2, &["friction"]);
    // a negative angle is read as a number (and refused as one), more threads than cores
    // are refused naming the option
    let o = run(&[
        "simulate",
        "--packing",
        "p.csv",
        "--angle",
        "-5",
        "--out",
        "x",
    ]);
    assert_fails(&o, 2, &["angle", "-5"]);
    let o = run(&[
        "simulate",
        "--packing",
        "p.csv",
        "--threads",
        "100000",
        "--out",
        "x",
    ]);
    assert_fails(&o, 2, &["--threads"]);
    // the strategy and the posterior's settings are checked like every other key
    let curve = dir.path().join("a.csv");
    std::fs::write(&curve, "t,area_ratio\n0,1\n0.1,0.9\n0.2,0.8\n").unwrap();
    let cfg = dir.path().join("calib.toml");
    for (body, needles) in [
        (
            "[search]\nstrategy = \"bayse\"\n",
            ["calib.toml:5", "search.strategy", "bayes"],
        ),
        (
            "[posterior]\nlevel = 1.5\n",
            ["calib.toml:5", "posterior.level", "between 0 and 1"],
        ),
        (
            "[posterior]\narea_sigma = -0.1\n",
            ["calib.toml:5", "posterior.area_sigma", "standard deviation"],
        ),
    ] {
        std::fs::write(
            &cfg,
            format!("[[targets]]\nangle = 19.0\ndata = \"a.csv\"\n{body}"),
        )
        .unwrap();
        let o = run(&[
            "calibrate",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_fails(&o, 2, &needles);
    }
    let o = run(&[
        "calibrate",
        "--angle",
        "19",
        "--data",
        curve.to_str().unwrap(),
        "--strategy",
        "nope",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails(&o, 2, &["--strategy", "grid-nm, bayes"]);
}

#[test]
fn numerical_failure_exits_3_and_keeps_what_it_had() {
    let dir = fixture();
    let scene = dir.join("strict.toml");
    let mut text = std::fs::read_to_string("tests/data/small.toml").unwrap();
    text = text.replace("angle = 24.0", "angle = 24.0\nmax_overlap = 0.0001");
    std::fs::write(&scene, text).unwrap();
    let out = dir.join("failed");
    let o = run(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--packing",
        dir.join("packings/a24_s1.csv").to_str().unwrap(),
        "--friction",
        "0.3,0.3,0.1",
        "--until",
        "0.2",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_fails(&o, 3, &["numerical failure", "time step"]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stop"], "failed");
    assert!(out.join("area.csv").exists());
}

fn wait_for(cond: impl Fn() -> bool, limit: Duration) {
    let start = Instant::now();
    while !cond() {
        assert!(start.elapsed() < limit, "timed out");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn count_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter(|e| {
                e.as_ref()
                    .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "json"))
            })
            .count()
        })
        .unwrap_or(0)
}

fn report(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}

#[test]
fn kill_9_loses_only_runs_in_flight_and_the_rerun_matches_an_uninterrupted_one() {
    let dir = fixture();
    let config = dir.join("calib.toml");
    let args = |out: &Path| {
        vec![
            "calibrate".to_string(),
            "--config".into(),
            config.display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--quiet".into(),
        ]
    };
    // uninterrupted
    let clean = dir.join("clean");
    let o = bin().args(args(&clean)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    // killed after the first stored evaluation, then resumed
    let killed = dir.join("killed");
    let mut child = bin()
        .args(args(&killed))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for(
        || count_files(&killed.join("evaluations")) >= 1,
        Duration::from_secs(300),
    );
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let stored = count_files(&killed.join("evaluations"));
    let o = bin().args(args(&killed)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (report(&clean), report(&killed));
    assert!(
        b["reused"].as_u64().unwrap() >= stored as u64,
        "stored {stored}, reused {}",
        b["reused"]
    );
    assert_eq!(a["best_evaluation"], b["best_evaluation"]);
    assert_eq!(a["noise_floor"], b["noise_floor"]);
    let objectives = |r: &serde_json::Value| {
        r["evaluations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["objective"].clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(objectives(&a), objectives(&b));
    // with few evaluations near the best, the report says they are too few to judge by
    let id = &a["identifiability"];
    let few = id["within_noise"].as_u64().unwrap() < 5;
    assert_eq!(
        id["note"].as_str().unwrap().contains("too few"),
        few,
        "{id}"
    );
}

#[test]
fn a_second_calibration_on_the_same_folder_is_refused() {
    let dir = fixture();
    let out = dir.join("locked");
    let config = dir.join("calib.toml");
    let mut first = bin()
        .args([
            "calibrate",
            "--config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for(
        || out.join(".flumecal.lock").exists(),
        Duration::from_secs(60),
    );
    std::thread::sleep(Duration::from_millis(200));
    let second = run(&[
        "calibrate",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(second.status.code(), Some(4), "{}", stderr(&second));
    assert!(
        stderr(&second).contains("another flumecal process"),
        "{}",
        stderr(&second)
    );
    assert!(first.wait().unwrap().success());
    // the first finished undisturbed: its report is complete and valid
    assert!(report(&out)["best_evaluation"]["friction"].is_array());
}

#[test]
fn ctrl_c_during_simulate_saves_and_the_rerun_resumes_to_the_same_numbers() {
    let dir = fixture();
    // the full flume on its bundled packing, one thread: the small scene empties within a
    // second of wall time on a fast machine, before any signal could arrive
    let packing = Path::new("data/packings/a24_s1.csv");
    let args = |out: &Path| {
        vec![
            "simulate".to_string(),
            "--angle".into(),
            "24".into(),
            "--threads".into(),
            "1".into(),
            "--packing".into(),
            packing.display().to_string(),
            "--friction".into(),
            "0.3,0.2,0.1".into(),
            "--until".into(),
            "0.15".into(),
            "--out".into(),
            out.display().to_string(),
            "--quiet".into(),
            "--no-early-stop".into(),
            "--frame-interval".into(),
            "0".into(),
        ]
    };
    let clean = dir.join("sim-clean");
    assert!(bin().args(args(&clean)).output().unwrap().status.success());
    let cut = dir.join("sim-cut");
    let child = bin()
        .args(args(&cut))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    // 0.15 s of 2937 spheres on one thread is about 4 s of work: far longer than the 1 s we
    // wait
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(stderr(&o).contains("interrupted"), "{}", stderr(&o));
    assert!(cut.join("checkpoint.json").exists());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cut.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stop"], "interrupted");
    let o = bin().args(args(&cut)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(clean.join("area.csv")).unwrap(),
        std::fs::read_to_string(cut.join("area.csv")).unwrap()
    );
    assert!(!cut.join("checkpoint.json").exists());
}

#[test]
fn simulate_takes_the_friction_from_a_calibration_report() {
    let dir = fixture();
    let report = dir.join("fake-report.json");
    std::fs::write(&report, r#"{"best": {"friction": [0.31, 0.21, 0.11]}}"#).unwrap();
    let out = dir.join("from-report");
    let o = run(&[
        "simulate",
        "--scene",
        "tests/data/small.toml",
        "--packing",
        dir.join("packings/a24_s1.csv").to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--until",
        "0.007",
        "--no-frames",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let pairs = &summary["scene"]["pairs"];
    assert_eq!(pairs["sphere_sphere"]["friction"], 0.31);
    assert_eq!(pairs["sphere_base"]["friction"], 0.21);
    assert_eq!(pairs["sphere_wall"]["friction"], 0.11);
    // the run ends at --until, off the 5 ms sample grid too, with a last sample there
    let end = summary["simulated_time"].as_f64().unwrap();
    let dt = summary["time_step"].as_f64().unwrap();
    assert!((end - 0.007).abs() <= 0.5 * dt, "ended at {end} s");
    let area = std::fs::read_to_string(out.join("area.csv")).unwrap();
    let last = area.lines().last().unwrap();
    assert!(last.starts_with("0.007,"), "{last}");
    // a report without a best friction is refused with its path named
    std::fs::write(&report, "{}").unwrap();
    let o = run(&[
        "simulate",
        "--packing",
        "p.csv",
        "--report",
        report.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails(&o, 2, &["fake-report.json", "best_evaluation.friction"]);
}

#[test]
fn simulate_takes_the_scene_from_a_calibration_report_and_checks_the_packing_against_it() {
    let dir = fixture();
    let packing = dir.join("packings/a24_s1.csv");
    let mut scene = flumecal::flume::Scene::from_file(Path::new("tests/data/small.toml")).unwrap();
    scene.angle = 19.0; // the report's target angle below, not the scene file's
    let report = dir.join("scene-report.json");
    let write_report = |angles: &[f64]| {
        let targets: Vec<_> = angles
            .iter()
            .map(|a| serde_json::json!({"angle": a, "data": "area.csv"}))
            .collect();
        let json = serde_json::json!({
            "best": {"friction": [0.32, 0.22, 0.12]},
            "config": {"scene": scene, "targets": targets},
        });
        std::fs::write(&report, json.to_string()).unwrap();
    };
    let simulate = |extra: &[&str]| {
        let out = dir.join("scene-from-report");
        let mut args = vec![
            "simulate",
            "--packing",
            packing.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
            "--until",
            "0.005",
            "--no-frames",
            "--quiet",
            // one folder for several runs of this test: each replaces the last
            "--force",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        (run(&args), out)
    };
    // one calibrated angle: the report's scene at that angle, with its best friction
    write_report(&[19.0]);
    let (o, out) = simulate(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let expected = scene.clone().with_friction([0.32, 0.22, 0.12]).unwrap();
    assert_eq!(summary["scene"], serde_json::to_value(&expected).unwrap());
    // the packing was settled at 24 degrees (its record says so): the run at 19 warns
    assert!(
        stderr(&o).contains("was settled at 24 degrees and this run tilts it to 19"),
        "{}",
        stderr(&o)
    );
    // several: --angle chooses, and without it the run is refused naming --angle
    write_report(&[19.0, 29.0]);
    let (o, _) = simulate(&[]);
    assert_fails(&o, 2, &["--angle"]);
    let (o, out) = simulate(&["--angle", "29"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scene"]["angle"], 29.0);
    // with --scene as well, the angle still follows the report (the file says 24)
    let (o, _) = simulate(&["--scene", "tests/data/small.toml"]);
    assert_fails(&o, 2, &["--angle"]);
    write_report(&[19.0]);
    let (o, out) = simulate(&["--scene", "tests/data/small.toml"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scene"]["angle"], 19.0);
    // a packing that cannot be written is refused (before the settling), naming the file
    // asked for rather than a temporary
    // (a folder no one can create files in, root included: Linux's /proc)
    let unwritable = Path::new("/proc/flumecal-p.csv");
    let o = run(&[
        "fill",
        "--scene",
        "tests/data/small.toml",
        "--out",
        unwritable.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("/proc/flumecal-p.csv") && !stderr(&o).contains(".tmp"),
        "{}",
        stderr(&o)
    );
    let o = run(&[
        "fill",
        "--scene",
        "tests/data/small.toml",
        "--out",
        dir.to_str().unwrap(), // a folder
        "--quiet",
    ]);
    assert_fails(&o, 4, &["is a folder"]);
    // profiles at a station beyond the run's flume (0.1 m reservoir + 0.2 m) are refused
    let o = run(&[
        "profiles",
        "--run",
        out.to_str().unwrap(),
        "--x",
        "0.1,5",
        "--out",
        dir.join("profiles-beyond").to_str().unwrap(),
    ]);
    assert_fails(&o, 2, &["x = 5 m", "0 to 0.3"]);
    // a packing of another scene (200 spheres in the paper's flume) is refused, not run
    let o = run(&[
        "simulate",
        "--packing",
        packing.to_str().unwrap(),
        "--friction",
        "0.3,0.2,0.1",
        "--out",
        dir.join("wrong-scene").to_str().unwrap(),
        "--quiet",
    ]);
    assert_fails(&o, 2, &["a24_s1.csv", "200 spheres"]);
}

#[test]
fn trajectories_warn_when_the_run_ends_before_until() {
    let dir = fixture();
    let out = dir.join("short-run");
    let o = run(&[
        "simulate",
        "--scene",
        "tests/data/small.toml",
        "--packing",
        dir.join("packings/a24_s1.csv").to_str().unwrap(),
        "--friction",
        "0.3,0.2,0.1",
        "--until",
        "0.02",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let tracers = dir.join("tracers.csv");
    std::fs::write(&tracers, "id,t,x,y\n1,0,0.05,0.03\n").unwrap();
    let traj = |until: &str| {
        run(&[
            "trajectories",
            "--run",
            out.to_str().unwrap(),
            "--tracers",
            tracers.to_str().unwrap(),
            "--until",
            until,
            "--out",
            dir.join("short-traj").to_str().unwrap(),
        ])
    };
    let o = traj("0.02");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
    let o = traj("0.5");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning: the run's frames end at 0.02 s, before --until 0.5 s")
            && stderr(&o).contains("rerun simulate with --until 0.5"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn an_output_folder_holds_one_run_and_force_clears_it() {
    let dir = fixture();
    let packing = dir.join("packings/a24_s1.csv");
    let out = dir.join("one-run");
    let sim = |friction: &str, until: &str, extra: &[&str]| {
        let mut args = vec![
            "simulate",
            "--scene",
            "tests/data/small.toml",
            "--packing",
            packing.to_str().unwrap(),
            "--friction",
            friction,
            "--until",
            until,
            "--frame-interval",
            "0.005",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    let o = sim("0.3,0.2,0.1", "0.04", &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    // it says which friction it used, and why it stopped, in words
    assert!(stderr(&o).contains("friction: f_ss = 0.3, f_sb = 0.2, f_sw = 0.1 (--friction)"));
    assert!(String::from_utf8_lossy(&o.stdout).contains("stopped: reached --until"));
    // and summary.json records where the friction came from
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["friction_source"], "--friction");
    let csv_files = |d: &Path| std::fs::read_dir(d).map_or(0, |d| d.count());
    let frames = csv_files(&out.join("frames"));
    // the same run again (a resume or a repeat) is welcome
    let o = sim("0.3,0.2,0.1", "0.04", &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    // another friction and a shorter run: refused, naming what differs
    let o = sim("0.2,0.2,0.1", "0.02", &[]);
    assert_fails(
        &o,
        2,
        &["holds another run", "friction", "options.until", "--force"],
    );
    // --force clears the old run's files: no frame of the longer run is left behind
    let o = sim("0.2,0.2,0.1", "0.02", &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let now = csv_files(&out.join("frames"));
    assert!(now < frames, "{now} frames now, {frames} before");
    // a negative --until is read as a number and refused as one
    let o = run(&[
        "simulate",
        "--scene",
        "tests/data/small.toml",
        "--packing",
        packing.to_str().unwrap(),
        "--until",
        "-1",
        "--out",
        dir.join("refused").to_str().unwrap(),
    ]);
    assert_fails(&o, 2, &["until", "-1", "positive"]);
    // a refused run writes nothing
    assert!(!dir.join("refused").exists(), "a refused run left a folder");
    // a calibration folder of other settings is refused too, naming them
    let config = dir.join("calib.toml");
    let cal = dir.join("one-calibration");
    let calibrate = |extra: &[&str]| {
        let mut args = vec![
            "calibrate",
            "--config",
            config.to_str().unwrap(),
            "--out",
            cal.to_str().unwrap(),
            "--quiet",
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    let o = calibrate(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = calibrate(&["--max-evaluations", "7"]);
    assert_fails(
        &o,
        2,
        &["other settings", "search.max_evaluations", "--force"],
    );
    let o = calibrate(&["--max-evaluations", "7", "--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn the_portable_kernel_gives_the_same_bits_as_the_avx2_one() {
    // FLUMECAL_SIMD=portable forces the portable lanes in the pairs, walls and kick; on a
    // CPU with AVX2 the default run uses the AVX2 ones. The A(t) of a chaotic flow, written
    // to 17 digits, is a digest of the whole state: it must be the same bytes.
    let dir = tempfile::tempdir().unwrap();
    let packing = dir.path().join("p.csv");
    let o = run(&[
        "fill",
        "--scene",
        "tests/data/small.toml",
        "--seed",
        "3",
        "--out",
        packing.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let simulate = |name: &str, simd: Option<&str>| {
        let out = dir.path().join(name);
        let mut c = Command::new(env!("CARGO_BIN_EXE_flumecal"));
        c.args([
            "simulate",
            "--scene",
            "tests/data/small.toml",
            "--packing",
            packing.to_str().unwrap(),
            "--friction",
            "0.3,0.2,0.1",
            "--until",
            "0.05",
            "--no-frames",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]);
        match simd {
            Some(v) => c.env("FLUMECAL_SIMD", v),
            None => c.env_remove("FLUMECAL_SIMD"),
        };
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        (
            std::fs::read(out.join("area.csv")).unwrap(),
            summary["kernel"].as_str().unwrap().to_string(),
        )
    };
    let (default, kernel) = simulate("default", None);
    let (portable, forced) = simulate("portable", Some("portable"));
    assert_eq!(forced, "portable");
    if kernel == "portable" {
        // .ci/run sets FLUMECAL_REQUIRE_AVX=1 where the CPU has AVX2, so the comparison
        // cannot pass there by comparing the portable kernel with itself
        assert!(
            std::env::var("FLUMECAL_REQUIRE_AVX").as_deref() != Ok("1"),
            "FLUMECAL_REQUIRE_AVX=1 but the default run used the portable kernel"
        );
        eprintln!("this CPU has no AVX2: both runs used the portable kernel (nothing compared)");
    }
    assert!(
        default == portable,
        "the {kernel} and portable kernels differ"
    );
}

/// Every subcommand's `--help` reads as plain text: no rustdoc link syntax or Rust paths
/// leak from the doc comments clap shows.
#[test]
fn help_texts_show_no_rustdoc_syntax() {
    let top = String::from_utf8_lossy(&run(&["--help"]).stdout).into_owned();
    let commands: Vec<String> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|c| c != "help")
        .collect();
    assert!(commands.len() >= 10, "{commands:?}");
    for c in std::iter::once(String::new()).chain(commands) {
        let args: Vec<&str> = [c.as_str(), "--help"]
            .into_iter()
            .filter(|a| !a.is_empty())
            .collect();
        let o = run(&args);
        assert!(o.status.success(), "{c}: {}", stderr(&o));
        let text = String::from_utf8_lossy(&o.stdout);
        for bad in ["[`", "::"] {
            assert!(!text.contains(bad), "`{c} --help` shows `{bad}`:\n{text}");
        }
    }
}

/// The `flumecal ...` command lines of the README and the guide (in `sh` blocks, continued
/// lines joined, and in inline code), split into arguments.
fn documented_commands() -> Vec<(String, Vec<String>)> {
    let mut out = Vec::new();
    for doc in ["README.md", "docs/guide.md"] {
        let text = std::fs::read_to_string(doc).unwrap();
        let mut in_sh = false;
        let mut pending = String::new();
        for line in text.lines() {
            if line.starts_with("```") {
                in_sh = line == "```sh" && !in_sh;
                continue;
            }
            let mut candidates = Vec::new();
            if in_sh {
                let code = line.split(" #").next().unwrap_or("").trim();
                if let Some(rest) = code.strip_suffix('\\') {
                    pending += rest;
                    continue;
                }
                candidates.push(std::mem::take(&mut pending) + code);
            } else {
                candidates.extend(line.split('`').skip(1).step_by(2).map(str::to_string));
            }
            for c in candidates {
                let c = c.trim();
                let args = c
                    .strip_prefix("flumecal ")
                    .or_else(|| c.strip_prefix("cargo run --release -- "));
                if let Some(args) = args {
                    out.push((format!("{doc}: {c}"), shell_words(args)));
                }
            }
        }
    }
    out
}

/// Splits a command line at blanks outside double quotes, the quotes removed.
fn shell_words(line: &str) -> Vec<String> {
    let (mut words, mut word, mut quoted) = (Vec::new(), String::new(), false);
    for ch in line.chars() {
        match ch {
            '"' => quoted = !quoted,
            c if c.is_whitespace() && !quoted => {
                if !word.is_empty() {
                    words.push(std::mem::take(&mut word));
                }
            }
            c => word.push(c),
        }
    }
    if !word.is_empty() {
        words.push(word);
    }
    words
}

/// Every documented command line names a real subcommand and real options: each parses up
/// to a `--help` put after it (clap checks the names before it prints the help).
#[test]
fn the_documented_command_lines_parse() {
    let commands = documented_commands();
    assert!(commands.len() >= 15, "{commands:?}");
    let mut failed = Vec::new();
    for (where_, args) in commands {
        let mut args: Vec<&str> = args.iter().map(String::as_str).collect();
        args.push("--help");
        let o = run(&args);
        if !o.status.success() {
            failed.push(format!("{where_}\n{}", stderr(&o)));
        }
    }
    assert!(failed.is_empty(), "{}", failed.join("\n"));
}
