//! Calibration on a reduced scene (issue: calibration). Twin experiments: the "measured"
//! curve is simulated at known friction, and the calibration must find it again.

use flumecal::calibrate::config::{Bounds, CalibrationConfig, Search, Target};
use flumecal::calibrate::runner::{Job, LocalPool, RunObserver, RunResult, Runner};
use flumecal::calibrate::{calibrate, Stage};
use flumecal::contact::PairKind;
use flumecal::flume::Scene;
use flumecal::packing;
use flumecal::simulate::{self, AreaProbe};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The true friction of the twin experiment. What A(t) can tell about it (measured on this
/// scene, see the issue notes): once the base friction exceeds about 0.25 the base holds the
/// bottom layer, the outflow shears the bulk and depends on f_ss, while a larger f_sb no
/// longer changes it; below that the bulk slides on the base and A(t) depends on f_sb but
/// hardly on f_ss. So here f_ss is identifiable and f_sb only as a lower bound.
const TRUTH: [f64; 3] = [0.25, 0.3, 0.1];
const ANGLES: [f64; 2] = [19.0, 29.0];

fn scene() -> Scene {
    Scene::from_file(Path::new("tests/data/calib.toml")).unwrap()
}

/// A folder with the packing (seed 1) and the measured curve at TRUTH, made once.
fn fixture() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("flumecal-calib-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("packings")).unwrap();
        for angle in ANGLES {
            let mut s = scene();
            s.angle = angle;
            let (p, record) = packing::fill(&s, 1, true).unwrap();
            packing::write(
                &dir.join(format!("packings/a{angle}_s1.csv")),
                &p,
                Some(&record),
            )
            .unwrap();
            let s = s.with_friction(TRUTH).unwrap();
            let mut sim = simulate::start(&s, &p).unwrap();
            let mut probe = AreaProbe::new(&s, &sim);
            let mut csv = String::from("t,area_ratio\n");
            for k in 0..=50 {
                sim.run_until(k as f64 * 0.01).unwrap();
                csv += &format!("{},{}\n", k as f64 * 0.01, probe.sample(&sim).area_ratio);
            }
            std::fs::write(dir.join(format!("area_{angle}.csv")), csv).unwrap();
        }
        dir
    })
}

fn config(search: Search, bounds: Bounds) -> CalibrationConfig {
    let dir = fixture();
    CalibrationConfig {
        targets: ANGLES
            .iter()
            .map(|&angle| Target::area(angle, dir.join(format!("area_{angle}.csv"))))
            .collect(),
        scene: scene(),
        bounds,
        search,
        packing_seeds: vec![1],
        packing_dir: Some(dir.join("packings")),
        ..Default::default()
    }
}

#[test]
fn twin_experiment_recovers_f_ss_within_0_05_and_bounds_f_sb_from_below() {
    // Joint calibration on the curves at 19 and 29 degrees (see TRUTH). f_sw is held at its
    // true value: in this narrow reservoir (5 diameters wide) the walls and the base both brake
    // the outflow and trade off along a valley of nearly equal A(t), so f_sw is not
    // identifiable together with f_sb here.
    let bounds = Bounds {
        f_ss: [0.08, 0.48],
        f_sb: [0.08, 0.48],
        f_sw: [0.1, 0.1],
    };
    let search = Search {
        grid_levels: [4, 4, 1],
        nelder_mead_iterations: 10,
        max_evaluations: 28,
        ..Default::default()
    };
    let out = fixture().join("twin");
    let runner = LocalPool::new(0).unwrap();
    let r = calibrate(config(search, bounds), &out, &runner, true).unwrap();
    let f = r.best.friction.0;
    assert!(
        (f[0] - TRUTH[0]).abs() < 0.05,
        "f_ss = {} (true {})",
        f[0],
        TRUTH[0]
    );
    // f_sb is pinned from below only: a base slipperier than the truth changes A(t) at both
    // angles, a rougher one does not
    assert!(
        f[1] > TRUTH[1] - 0.05,
        "f_sb = {} (true {}, identifiable as a lower bound)",
        f[1],
        TRUTH[1]
    );
    // f_sw is held by its equal bounds: no evaluation of the search moved it
    assert!(
        r.evaluations.iter().all(|e| e.friction.0[2] == TRUTH[2]),
        "a fixed coefficient moved"
    );
    // the grid did not contain the truth: the refinement found it
    assert!(r.evaluations.iter().any(|e| e.stage == Stage::NelderMead));
    assert!(
        out.join("report.json").exists()
            && out.join("best_a19.svg").exists()
            && out.join("objective.svg").exists()
    );
    // rerunning reuses every evaluation: nothing is simulated again
    let again = calibrate(config(r.config.search.clone(), bounds), &out, &runner, true).unwrap();
    assert_eq!(again.reused, again.evaluations.len());
    assert_eq!(again.best.friction, r.best.friction);
    // and reports what the calibration saved by early stopping, as the first invocation did
    assert!(r.stopped_early > 0 && r.steps_saved_by_early_stopping > 0);
    assert_eq!(
        (again.stopped_early, again.steps_saved_by_early_stopping),
        (r.stopped_early, r.steps_saved_by_early_stopping)
    );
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
                observed: Default::default(),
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
    // the penalty counts once per target
    assert_eq!(
        failed[0].objective,
        search.failure_penalty * ANGLES.len() as f64
    );
    assert!(failed[0].errors[0].contains("numerical failure"));
    assert_eq!(r.best.friction[PairKind::SphereSphere], 0.2);
}

#[test]
fn missing_packings_are_filled_with_the_scenes_friction_and_a_missing_packing_dir_is_refused() {
    let search = || Search {
        grid_levels: [1, 1, 1],
        nelder_mead_starts: 0,
        max_evaluations: 1,
        window_end: Some(0.05),
        ..Default::default()
    };
    let bounds = || Bounds {
        f_ss: [0.3, 0.3],
        f_sb: [0.3, 0.3],
        f_sw: [0.1, 0.1],
    };
    let runner = LocalPool::new(0).unwrap();
    let mut cfg = config(search(), bounds());
    cfg.packing_dir = Some(fixture().join("no-such-folder"));
    let err = calibrate(cfg, &fixture().join("no-dir"), &runner, true).unwrap_err();
    let message = err.to_string();
    assert!(
        message.contains("packing_dir") && message.contains("no such folder"),
        "{message}"
    );
    // no packing folder: the calibration fills its packing, with the scene's own friction
    // as `packing::fill` (and `flumecal fill`) does, so it equals the fixture's
    let mut cfg = config(search(), bounds());
    cfg.packing_dir = None;
    cfg.targets.truncate(1);
    let out = fixture().join("filled");
    calibrate(cfg, &out, &runner, true).unwrap();
    let name = format!("packings/a{}_s1.csv", ANGLES[0]);
    let filled = std::fs::read_to_string(out.join(&name)).unwrap();
    let expected = std::fs::read_to_string(fixture().join(&name)).unwrap();
    assert!(filled == expected, "{name} differs from packing::fill's");
}

/// Counts the runs in flight and the most seen at once.
#[derive(Default)]
struct InFlight {
    now: std::sync::atomic::AtomicUsize,
    most: std::sync::atomic::AtomicUsize,
}

impl RunObserver for InFlight {
    fn started(&self, _index: usize, _job: &Job) {
        use std::sync::atomic::Ordering::SeqCst;
        let now = self.now.fetch_add(1, SeqCst) + 1;
        self.most.fetch_max(now, SeqCst);
    }
    fn finished(&self, _index: usize, _job: &Job, _result: &RunResult) {
        self.now.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

#[test]
fn a_pool_runs_at_most_its_workers_at_once_and_refuses_more_workers_than_cores() {
    let mut s = scene();
    s.angle = ANGLES[0];
    let path = fixture().join(format!("packings/a{}_s1.csv", ANGLES[0]));
    let packing = std::sync::Arc::new(packing::read(&path, &s).unwrap());
    let jobs: Vec<Job> = [0.2, 0.3, 0.4]
        .iter()
        .map(|&f_ss| Job {
            scene: s.clone().with_friction([f_ss, 0.3, 0.1]).unwrap(),
            packing: packing.clone(),
            packing_key: "fixture".into(),
            times: vec![0.0, 0.01, 0.02],
            measured: vec![1.0; 3],
            stop_above: f64::INFINITY,
            observations: Default::default(),
            weights: [0.0; 3],
        })
        .collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    for workers in [1, cores] {
        let observer = InFlight::default();
        let results = LocalPool::new(workers).unwrap().run_batch(&jobs, &observer);
        let most = observer.most.into_inner();
        assert!(most <= workers, "{most} runs at once on {workers} workers");
        // in the jobs' order, each complete
        for (job, r) in jobs.iter().zip(&results) {
            assert_eq!(r.key, job.key());
            assert!(r.complete && r.simulated.len() == 3, "{r:?}");
        }
    }
    let err = LocalPool::new(cores + 1).unwrap_err().to_string();
    assert!(
        err.contains("search.workers") && err.contains("cores"),
        "{err}"
    );
}

/// The observables of a forward run at TRUTH on the common packing at 19 degrees, measured
/// from its frames by the file-based tools (`profiles`, `trajectories`, area.csv's front),
/// written as lab files: (profiles, tracers, front).
fn forward_observables(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    use flumecal::measure::{follow_tracers, simulated_profiles, ProfileSettings, Tracer};
    let mut s = scene().with_friction(TRUTH).unwrap();
    s.angle = 19.0;
    let pk_path = fixture().join("packings/a19_s1.csv");
    let pk = packing::read(&pk_path, &s).unwrap();
    let run = dir.join("forward");
    let options = simulate::ForwardOptions {
        until: 0.3,
        ptv_times: vec![0.1, 0.2],
        frame_interval: Some(0.05),
        stop_early: false,
        ..Default::default()
    };
    let inputs = simulate::RunInputs {
        scene: &s,
        packing: &pk,
        packing_path: &pk_path,
        friction_source: "--friction",
    };
    simulate::run_forward(&inputs, &options, &run, true).unwrap();
    let settings = ProfileSettings {
        xs: vec![0.06, 0.14],
        times: vec![0.1, 0.2],
        ..Default::default()
    };
    let rows = simulated_profiles(&run, &settings).unwrap();
    let mut profiles = String::from("t,x,y,u\n");
    for r in &rows {
        profiles += &format!("{},{},{},{}\n", r.t, r.x, r.y, r.u_x);
    }
    // two tracers by the wall, followed through the 0.05 s frames
    let starts: Vec<Tracer> = [[0.05, 0.01], [0.15, 0.03]]
        .iter()
        .enumerate()
        .map(|(i, &start)| Tracer {
            id: i as u32,
            start,
            path: vec![],
            sigma: None,
            lines: vec![],
        })
        .collect();
    let tracks = follow_tracers(&run.join("frames"), &starts, &Default::default()).unwrap();
    let mut tracers = String::from("id,t,x,y\n");
    for tr in &tracks {
        assert!(tr.path.len() >= 5, "{tr:?}");
        for (t, p) in &tr.path {
            tracers += &format!("{},{},{},{}\n", tr.tracer, t, p[0], p[1]);
        }
    }
    let area = flumecal::io::read_table(
        &run.join("area.csv"),
        &["t", "area_ratio", "in_reservoir", "count_ratio", "x_front"],
        &[],
    )
    .unwrap();
    let mut front = String::from("t,x_front\n");
    for (_, v) in area.rows.iter().filter(|(_, v)| v[0] > 0.0).step_by(10) {
        front += &format!("{},{}\n", v[0], v[4]);
    }
    let files = (
        dir.join("profiles.csv"),
        dir.join("tracers.csv"),
        dir.join("front.csv"),
    );
    std::fs::write(&files.0, profiles).unwrap();
    std::fs::write(&files.1, tracers).unwrap();
    std::fs::write(&files.2, front).unwrap();
    files
}

#[test]
fn observables_measured_in_memory_equal_those_of_a_forward_runs_frames() {
    // Twin on the very packing the "lab" data came from, candidate = TRUTH: every residual
    // of every observable is exactly 0 when the shortened run measures in memory what
    // `simulate` + `profiles` + `trajectories` measure from frames (the same state at the
    // same times; extra stops do not change a run).
    let dir = fixture().join("observables");
    std::fs::create_dir_all(&dir).unwrap();
    let (profiles, tracers, front) = forward_observables(&dir);
    let fixed = |v: f64| [v, v];
    let bounds = Bounds {
        f_ss: fixed(TRUTH[0]),
        f_sb: fixed(TRUTH[1]),
        f_sw: fixed(TRUTH[2]),
    };
    let mut cfg = config(
        Search {
            grid_levels: [1, 1, 1],
            nelder_mead_iterations: 0,
            max_evaluations: 2,
            ..Default::default()
        },
        bounds,
    );
    cfg.targets = vec![Target {
        profiles: Some(profiles.into()),
        tracers: Some(tracers.into()),
        front: Some(front.clone().into()),
        ..Target::area(19.0, fixture().join("area_19.csv"))
    }];
    let runner = LocalPool::new(0).unwrap();
    let r = calibrate(cfg.clone(), &dir.join("calib"), &runner, true).unwrap();
    let e = &r.evaluations[0];
    assert_eq!(e.friction, TRUTH.into());
    let c = &r.best.contributions;
    let names: Vec<&str> = c.iter().map(|c| c.observable.name()).collect();
    assert_eq!(names, ["area", "profiles", "tracers", "front"]);
    for c in c {
        assert!(c.points > 0, "{c:?}");
        assert_eq!(c.rms, 0.0, "{c:?}");
    }
    assert_eq!(r.best.objective, 0.0);
    assert_eq!(r.targets[0].observations.len(), 3);
    for plot in ["profiles_a19.svg", "tracers_a19.svg", "best.svg"] {
        assert!(dir.join("calib").join(plot).exists(), "{plot}");
    }

    // Off the truth (f_ss 0.4) each observable misses, and the contributions add up to the
    // objective (1e-12 relative).
    let off = Bounds {
        f_ss: fixed(0.4),
        ..bounds
    };
    cfg.bounds = off;
    let r = calibrate(cfg.clone(), &dir.join("off"), &runner, true).unwrap();
    let sum: f64 = r.best.contributions.iter().map(|c| c.objective).sum();
    assert!(
        (sum - r.best.objective).abs() <= 1e-12 * r.best.objective,
        "{sum} vs {}",
        r.best.objective
    );
    for c in &r.best.contributions {
        assert!(c.rms > 0.0, "{c:?}");
    }
    let text = flumecal::calibrate::summary_text(&r);
    assert!(
        text.contains("profiles") && text.contains("RMS/sigma"),
        "{text}"
    );
    // a rerun reuses every stored run and gives the bits the fresh runs gave: the running sum
    // of a run and that of a stored one are one computation
    let again = calibrate(cfg.clone(), &dir.join("off"), &runner, true).unwrap();
    assert_eq!(again.reused, again.evaluations.len());
    let bits = |r: &flumecal::calibrate::Report| -> Vec<(u64, Vec<u64>)> {
        r.evaluations
            .iter()
            .map(|e| {
                let per: Vec<u64> = e.per_target.iter().map(|v| v.to_bits()).collect();
                (e.objective.to_bits(), per)
            })
            .collect()
    };
    assert_eq!(bits(&again), bits(&r));

    // A front time past the run's end (the A(t) curve ends at 0.5 s) is named as such.
    let late = dir.join("late_front.csv");
    std::fs::write(&late, "t,x_front\n0.2,0.3\n0.6,0.4\n").unwrap();
    cfg.targets[0].front = Some(late.into());
    let e = calibrate(cfg, &dir.join("late"), &runner, true)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("late_front.csv:3") && e.contains("past the run's end"),
        "{e}"
    );
}

#[test]
fn an_ensemble_compares_the_mean_of_its_packings_with_the_data() {
    // The curve was measured on packing 1 at TRUTH, so at TRUTH packing 1 misses by exactly 0
    // and the mean of packings 1 and 2 misses by half of what packing 2 alone does: the
    // ensemble's mean square is a quarter of packing 2's (1e-12 relative).
    let dir = fixture().join("ensemble");
    let fixed = |v: f64| [v, v];
    let bounds = Bounds {
        f_ss: fixed(TRUTH[0]),
        f_sb: fixed(TRUTH[1]),
        f_sw: fixed(TRUTH[2]),
    };
    let search = Search {
        grid_levels: [1, 1, 1],
        nelder_mead_iterations: 0,
        max_evaluations: 2,
        ..Default::default()
    };
    let mut cfg = config(search, bounds);
    cfg.targets.truncate(1);
    let runner = LocalPool::new(0).unwrap();
    cfg.packing_seeds = vec![2];
    let alone = calibrate(cfg.clone(), &dir.join("seed2"), &runner, true).unwrap();
    let ms2 = alone.evaluations[0].per_target[0];
    assert!(ms2 > 0.0);
    cfg.packing_seeds = vec![1, 2];
    cfg.search.ensemble = 2;
    let r = calibrate(cfg.clone(), &dir.join("pair"), &runner, true).unwrap();
    let e = &r.evaluations[0];
    assert_eq!(r.evaluations.len(), 1, "one group: no repeat");
    assert!(
        (e.per_target[0] - ms2 / 4.0).abs() <= 1e-12 * ms2,
        "{} vs {}",
        e.per_target[0],
        ms2 / 4.0
    );
    assert_eq!(r.dem_runs, 2);
    assert!(flumecal::calibrate::summary_text(&r).contains("ensemble of 2 packings"));
    // seeds that do not make whole groups are refused, naming the setting
    cfg.packing_seeds = vec![1, 2, 3];
    let err = calibrate(cfg, &dir.join("bad"), &runner, true)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("packing_seeds") && err.contains("groups"),
        "{err}"
    );
}
