//! Calibration on a reduced scene (issue: calibration). Twin experiments: the "measured"
//! curve is simulated at known friction, and the calibration must find it again.

use flumecal::calibrate::config::{Bounds, CalibrationConfig, Search, Target};
use flumecal::calibrate::runner::{Job, LocalPool, RunObserver, RunResult, Runner};
use flumecal::calibrate::{calibrate, Stage};
use flumecal::flume::Scene;
use flumecal::packing;
use flumecal::simulate::{self, AreaProbe};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// In the sensitive range of this scene: at 19 degrees a base friction above about 0.3 no
/// longer changes A(t) (spheres on the base roll rather than slide), nor does f_ss above
/// about 0.35, so a truth there could not be recovered from A(t) at all.
const TRUTH: [f64; 3] = [0.25, 0.2, 0.1];

fn scene() -> Scene {
    Scene::from_file(Path::new("tests/data/calib.toml")).unwrap()
}

/// A folder with the packing (seed 1) and the measured curve at TRUTH, made once.
fn fixture() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("flumecal-calib-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("packings")).unwrap();
        let s = scene();
        let (p, record) = packing::fill(&s, 1, true).unwrap();
        packing::write(&dir.join("packings/a19_s1.csv"), &p, Some(&record)).unwrap();
        let s = s.with_friction(TRUTH).unwrap();
        let mut sim = simulate::start(&s, &p).unwrap();
        let mut probe = AreaProbe::new(&s, &sim);
        let mut csv = String::from("t,area_ratio\n");
        for k in 0..=35 {
            sim.run_until(k as f64 * 0.01).unwrap();
            csv += &format!("{},{}\n", k as f64 * 0.01, probe.sample(&sim).area_ratio);
        }
        std::fs::write(dir.join("area.csv"), csv).unwrap();
        dir
    })
}

fn config(search: Search, bounds: Bounds) -> CalibrationConfig {
    let dir = fixture();
    CalibrationConfig {
        targets: vec![Target {
            angle: 19.0,
            data: dir.join("area.csv"),
        }],
        scene: scene(),
        bounds,
        search,
        packing_seeds: vec![1],
        packing_dir: Some(dir.join("packings")),
    }
}

#[test]
fn twin_experiment_recovers_f_ss_and_f_sb_within_0_05() {
    // f_sw is held at its true value: in this narrow reservoir the wall and base friction
    // both brake the outflow and trade off against each other along a valley of equal A(t),
    // so a single curve cannot pin both (the identifiability report says so when it is
    // free). With f_sw known, f_ss and f_sb are identifiable.
    let bounds = Bounds {
        f_ss: [0.08, 0.48],
        f_sb: [0.08, 0.48],
        f_sw: [0.1, 0.1],
    };
    let search = Search {
        grid_levels: [3, 3, 1],
        nelder_mead_iterations: 10,
        max_evaluations: 24,
        ..Default::default()
    };
    let out = fixture().join("twin");
    let runner = LocalPool::new(0).unwrap();
    let r = calibrate(config(search, bounds), &out, &runner, true).unwrap();
    let f = r.best.friction;
    assert!(
        (f[0] - TRUTH[0]).abs() < 0.05,
        "f_ss = {} (true {})",
        f[0],
        TRUTH[0]
    );
    assert!(
        (f[1] - TRUTH[1]).abs() < 0.05,
        "f_sb = {} (true {})",
        f[1],
        TRUTH[1]
    );
    assert_eq!(f[2], TRUTH[2]);
    // the grid did not contain the truth: the refinement found it
    assert!(r.evaluations.iter().any(|e| e.stage == Stage::NelderMead));
    assert!(
        out.join("report.json").exists()
            && out.join("best.svg").exists()
            && out.join("objective.svg").exists()
    );
    // rerunning reuses every evaluation: nothing is simulated again
    let again = calibrate(config(r.config.search.clone(), bounds), &out, &runner, true).unwrap();
    assert_eq!(again.reused, again.evaluations.len());
    assert_eq!(again.best.friction, r.best.friction);
}

/// Fails every job with f_ss above 0.4 as a blown-up run would.
struct Faulty(LocalPool);

impl Runner for Faulty {
    fn run_batch(&self, jobs: &[Job], observer: &dyn RunObserver) -> Vec<RunResult> {
        let (bad, good): (Vec<usize>, Vec<usize>) =
            (0..jobs.len()).partition(|&k| jobs[k].scene.pairs.sphere_sphere.friction > 0.4);
        let good_jobs: Vec<Job> = good.iter().map(|&k| jobs[k].clone()).collect();
        let mut results: Vec<Option<RunResult>> = vec![None; jobs.len()];
        for (k, r) in good.into_iter().zip(self.0.run_batch(&good_jobs, observer)) {
            results[k] = Some(r);
        }
        for k in bad {
            let r = RunResult {
                key: jobs[k].key(),
                simulated: vec![],
                partial_sse: 0.0,
                complete: false,
                stopped_early: false,
                failed: Some(
                    "numerical failure at t = 0.01 s (sphere 3): overlap of 9 % of the diameter"
                        .into(),
                ),
                wall_seconds: 0.0,
                steps: 0,
                transient: false,
            };
            observer.finished(k, &jobs[k], &r);
            results[k] = Some(r);
        }
        results.into_iter().map(|r| r.unwrap()).collect()
    }
}

#[test]
fn blown_up_candidates_are_recorded_as_failed_and_the_calibration_finishes() {
    let bounds = Bounds {
        f_ss: [0.2, 0.5],
        f_sb: [0.3, 0.3],
        f_sw: [0.1, 0.1],
    };
    let search = Search {
        grid_levels: [2, 1, 1],
        nelder_mead_starts: 0,
        max_evaluations: 4,
        window_end: Some(0.1),
        ..Default::default()
    };
    let runner = Faulty(LocalPool::new(0).unwrap());
    let out = fixture().join("faulty");
    let r = calibrate(config(search.clone(), bounds), &out, &runner, true).unwrap();
    let failed: Vec<_> = r.evaluations.iter().filter(|e| e.failed).collect();
    assert_eq!(failed.len(), 1);
    assert_eq!(failed[0].objective, search.failure_penalty);
    assert!(failed[0].errors[0].contains("numerical failure"));
    assert_eq!(r.best.friction[0], 0.2);
}
