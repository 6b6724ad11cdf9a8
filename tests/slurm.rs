//! The Slurm runner against a real single-node Slurm that `scripts/slurm-local.sh` starts
//! (installing slurm-wlm and munge when missing): the same report as the local pool, a task
//! killed by `scancel` resubmitted, Ctrl-C cancelling the arrays and a rerun completing.

use flumecal::calibrate::calibrate;
use flumecal::calibrate::config::CalibrationConfig;
use flumecal::calibrate::runner::LocalPool;
use flumecal::calibrate::slurm::{RunnerKind, SlurmRunner};
use flumecal::packing;
use flumecal::simulate::{self, AreaProbe};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const SLURM_CONF: &str = "/tmp/flumecal-slurm/slurm.conf";

fn start_slurm() {
    let o = Command::new("bash")
        .arg("scripts/slurm-local.sh")
        .arg("start")
        .output()
        .expect("bash runs");
    assert!(
        o.status.success(),
        "scripts/slurm-local.sh start failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    // this process's own sbatch/squeue calls (the runner's) read it too; set before any
    // thread of this test starts
    std::env::set_var("SLURM_CONF", SLURM_CONF);
}

/// Packings 1, 2 and a curve from packing 7 on the reduced scene, and a config of 6 evaluations
/// (a 2 x 2 grid without early stopping, one Nelder-Mead-free repeat) to 0.3 s.
fn fixture() -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("flumecal-slurm-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("packings")).unwrap();
    let scene = flumecal::flume::Scene::from_file(Path::new("tests/data/calib.toml")).unwrap();
    for seed in [1, 2] {
        let (p, record) = packing::fill(&scene, seed, true).unwrap();
        packing::write(
            &dir.join(format!("packings/a19_s{seed}.csv")),
            &p,
            Some(&record),
        )
        .unwrap();
    }
    let (p, _) = packing::fill(&scene, 7, true).unwrap();
    let s = scene.clone().with_friction([0.25, 0.2, 0.1]).unwrap();
    let mut sim = simulate::start(&s, &p).unwrap();
    let mut probe = AreaProbe::new(&s, &sim);
    let mut csv = String::from("t,area_ratio\n");
    for k in 0..=30 {
        sim.run_until(k as f64 * 0.01).unwrap();
        csv += &format!("{},{}\n", k as f64 * 0.01, probe.sample(&sim).area_ratio);
    }
    std::fs::write(dir.join("area_19.csv"), csv).unwrap();
    let scene_toml = std::fs::read_to_string("tests/data/calib.toml").unwrap();
    let scene_block: String = scene_toml
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("angle"))
        .map(|l| {
            if let Some(table) = l.strip_prefix('[') {
                format!("[scene.{table}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let config = dir.join("calib.toml");
    std::fs::write(
        &config,
        format!(
            "packing_seeds = [1, 2]\npacking_dir = \"packings\"\n[[targets]]\nangle = 19.0\ndata = \"area_19.csv\"\n\
             [bounds]\nf_ss = [0.1, 0.45]\nf_sb = [0.1, 0.45]\nf_sw = [0.1, 0.1]\n\
             [search]\ngrid_levels = [2, 2, 1]\nnelder_mead_starts = 0\nmax_evaluations = 6\nearly_stopping = false\n\
             [runner]\npoll_seconds = 0.2\n[scene]\n{scene_block}"
        ),
    )
    .unwrap();
    (dir, config)
}

/// Slurm tasks of ours in the queue: (task id, state).
fn our_tasks() -> Vec<(String, String)> {
    let o = Command::new("squeue")
        .args(["-h", "-r", "-n", "flumecal", "-o", "%i|%T"])
        .env("SLURM_CONF", SLURM_CONF)
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.split_once('|'))
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect()
}

fn objectives(r: &flumecal::calibrate::Report) -> Vec<(u64, [u64; 3])> {
    r.evaluations
        .iter()
        .map(|e| (e.objective.to_bits(), e.friction.0.map(f64::to_bits)))
        .collect()
}

#[test]
fn slurm_runner_gives_the_local_report_resubmits_cancelled_tasks_and_cancels_on_ctrl_c() {
    start_slurm();
    let (dir, config) = fixture();
    let binary = PathBuf::from(env!("CARGO_BIN_EXE_flumecal"));
    let cfg = CalibrationConfig::from_file(&config).unwrap();
    assert_eq!(cfg.runner.kind, RunnerKind::Local);

    // 1. the local pool's report, then the same through Slurm
    let local = calibrate(
        cfg.clone(),
        &dir.join("local"),
        &LocalPool::new(0).unwrap(),
        true,
    )
    .unwrap();
    let out = dir.join("slurm");
    let runner = SlurmRunner::new(&out, &binary, cfg.runner.clone()).unwrap();
    let r = calibrate(cfg.clone(), &out, &runner, true).unwrap();
    assert_eq!(objectives(&r), objectives(&local));
    assert_eq!(r.best, local.best);
    assert_eq!(r.noise_floor, local.noise_floor);
    assert_eq!(runner.resubmitted(), 0);
    // the tasks wrote the evaluations the local pool would have
    let count = |d: &Path| std::fs::read_dir(d.join("evaluations")).unwrap().count();
    assert_eq!(count(&out), count(&dir.join("local")));

    // 2. a task killed by scancel while it runs is resubmitted; the report is unchanged
    let out = dir.join("scancel");
    let runner = SlurmRunner::new(&out, &binary, cfg.runner.clone()).unwrap();
    let killed = std::thread::scope(|s| {
        let calibration = s.spawn(|| calibrate(cfg.clone(), &out, &runner, true));
        let start = Instant::now();
        let mut killed = None;
        while killed.is_none()
            && start.elapsed() < Duration::from_secs(120)
            && !calibration.is_finished()
        {
            if let Some((id, _)) = our_tasks().into_iter().find(|t| t.1 == "RUNNING") {
                Command::new("scancel")
                    .arg(&id)
                    .env("SLURM_CONF", SLURM_CONF)
                    .status()
                    .unwrap();
                killed = Some(id);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let r = calibration.join().unwrap().unwrap();
        assert_eq!(objectives(&r), objectives(&local));
        killed
    });
    let killed = killed.expect("a running task to cancel");
    assert!(
        runner.resubmitted() >= 1,
        "task {killed} was cancelled but nothing was resubmitted"
    );

    // 3. Ctrl-C on the command line cancels its arrays; the rerun completes the same report
    let out = dir.join("ctrl-c");
    let args = [
        "calibrate",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--runner",
        "slurm",
        "--quiet",
    ];
    let mut child = Command::new(&binary)
        .args(args)
        .env("SLURM_CONF", SLURM_CONF)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while our_tasks().is_empty() && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(!our_tasks().is_empty(), "no task was submitted");
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "exit status after Ctrl-C");
    // its tasks were cancelled (they leave the queue within a few seconds)
    let start = Instant::now();
    while !our_tasks().is_empty() && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        our_tasks().is_empty(),
        "tasks left after Ctrl-C: {:?}",
        our_tasks()
    );
    let o = Command::new(&binary)
        .args(args)
        .env("SLURM_CONF", SLURM_CONF)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rerun: flumecal::calibrate::Report =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(objectives(&rerun), objectives(&local));

    // 4. a task that cannot see its job file says what to fix
    let o = Command::new(&binary)
        .args([
            "evaluate",
            "--job",
            dir.join("jobs/none.json").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("filesystem"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
