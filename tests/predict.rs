//! Repeated experiments, the posterior's headline point, predictions and the validation on a
//! held-out angle, on a reduced-scene twin (250 spheres) whose "lab" repeats come from
//! packings the calibration never sees, at known friction, with seeded measurement noise.

use flumecal::calibrate::config::{Bounds, CalibrationConfig, Files, Search, Target, Validation};
use flumecal::calibrate::runner::LocalPool;
use flumecal::calibrate::strategy::StrategyKind;
use flumecal::calibrate::{calibrate, Report};
use flumecal::flume::Scene;
use flumecal::packing;
use flumecal::predict::{predict, PredictRequest};
use flumecal::rng::SplitMix64;
use flumecal::simulate::{self, AreaProbe};
use std::path::{Path, PathBuf};

/// The twin's true friction.
const TRUTH: [f64; 3] = [0.25, 0.2, 0.1];
/// The lab's repeats: one packing each, none of them the calibration's (1, 2).
const LAB_SEEDS: [u64; 2] = [7, 8];
/// The lab's measurement noise of A/A0.
const NOISE: f64 = 0.003;

fn scene() -> Scene {
    Scene::from_file(Path::new("tests/data/calib.toml")).unwrap()
}

/// Calibration packings (seeds 1, 2) and the lab's repeats (A(t) every 0.01 s to 0.4 s with
/// noise) at 19, 24 and 29 degrees.
fn fixture() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flumecal-predict-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("packings")).unwrap();
    let mut rng = SplitMix64::new(2026);
    for angle in [19.0, 24.0, 29.0] {
        let mut s = scene();
        s.angle = angle;
        for seed in [1, 2] {
            let (p, record) = packing::fill(&s, seed, true).unwrap();
            packing::write(
                &dir.join(format!("packings/a{angle}_s{seed}.csv")),
                &p,
                Some(&record),
            )
            .unwrap();
        }
        for (r, seed) in LAB_SEEDS.into_iter().enumerate() {
            let (p, _) = packing::fill(&s, seed, true).unwrap();
            let s = s.clone().with_friction(TRUTH).unwrap();
            let mut sim = simulate::start(&s, &p).unwrap();
            let mut probe = AreaProbe::new(&s, &sim);
            let mut csv = String::from("t,area_ratio\n");
            for k in 0..=40 {
                let t = k as f64 * 0.01;
                sim.run_until(t).unwrap();
                let a = probe.sample(&sim).area_ratio + NOISE * rng.normal();
                csv += &format!("{t},{}\n", a.clamp(0.0, 1.05));
            }
            std::fs::write(dir.join(format!("area_{angle}_r{}.csv", r + 1)), csv).unwrap();
        }
    }
    dir
}

fn repeats(dir: &Path, angle: f64) -> Files {
    Files(
        (1..=LAB_SEEDS.len())
            .map(|r| dir.join(format!("area_{angle}_r{r}.csv")))
            .collect(),
    )
}

#[test]
fn repeats_at_two_angles_calibrate_and_predict_the_held_out_angle_within_its_band() {
    let dir = fixture();
    let config = CalibrationConfig {
        targets: [19.0, 24.0, 29.0]
            .map(|a| Target {
                angle: a,
                data: repeats(&dir, a),
                profiles: None,
                tracers: None,
                front: None,
            })
            .to_vec(),
        scene: scene(),
        bounds: Bounds {
            f_ss: [0.08, 0.48],
            f_sb: [0.08, 0.48],
            f_sw: [0.02, 0.3],
        },
        search: Search {
            strategy: StrategyKind::Bayes,
            max_evaluations: 24,
            ..Default::default()
        },
        packing_seeds: vec![1, 2],
        packing_dir: Some(dir.join("packings")),
        validation: Validation {
            hold_out: Some(24.0),
            samples: 12,
            packings: 2,
        },
        ..Default::default()
    };
    let out = dir.join("calibration");
    let runner = LocalPool::new(0).unwrap();
    let r = calibrate(config.clone(), &out, &runner, true).unwrap();
    // the held-out angle is not calibrated on
    assert_eq!(
        r.config.targets.iter().map(|t| t.angle).collect::<Vec<_>>(),
        vec![19.0, 29.0]
    );
    // the default refinement spent its third (8 of 24)
    let refinement = r.refinement.as_ref().expect("a refinement by default");
    assert!(!refinement.batches.is_empty());

    // the likelihood took the lab's scatter between the two repeats
    let p = r.posterior.as_ref().expect("a posterior");
    for n in &p.noise {
        assert_eq!(n.lab_repeats, Some(2), "{n:?}");
        let lab = n.lab_sigma.unwrap();
        // the scatter of two packings and the noise: at least the noise, and the measurement
        // sigma is that of their mean
        assert!(lab > 0.5 * NOISE && lab < 0.05, "{n:?}");
        assert!((n.measurement_sigma - lab / 2f64.sqrt()).abs() < 1e-12);
    }
    // one answer: the posterior median, inside every 90 % interval, and so is the truth
    let h = r.headline.as_ref().unwrap();
    assert_eq!(h.source, "posterior median");
    for (k, truth) in TRUTH.into_iter().enumerate() {
        let [lo, hi] = p.intervals[k];
        assert!(lo <= h.friction.0[k] && h.friction.0[k] <= hi, "{h:?}");
        assert!(lo <= truth && truth <= hi, "truth {k}: {lo}..{hi}");
    }
    assert_eq!(p.draws.len(), flumecal::calibrate::posterior::STORED_DRAWS);

    // the held-out angle's measured mean lies in the band of a measurement at most times
    let v = r.validation.as_ref().expect("a validation");
    assert_eq!((v.angle, v.runs, v.failed), (24.0, 24, 0));
    let area = &v.observables[0];
    let c = area.measured.as_ref().unwrap();
    assert!(c.inside >= 0.8, "{v:?}");
    assert!(
        area.mean_half_width > 0.0 && area.mean_half_width < 0.1,
        "{area:?}"
    );
    let band = std::fs::read_to_string(out.join("holdout_a24/area.csv")).unwrap();
    assert_eq!(band.lines().count(), 42);
    assert!(band.starts_with("t,median,lo,hi,lo_measured,hi_measured,measured,inside"));
    assert!(out.join("holdout_a24/area.svg").exists());

    // rerun: every run reused, the same posterior and the same prediction
    let again = calibrate(config, &out, &runner, true).unwrap();
    assert_eq!(again.reused, again.evaluations.len());
    assert_eq!(again.posterior, r.posterior);
    let w = again.validation.as_ref().unwrap();
    assert_eq!(w.reused, w.runs);
    assert_eq!(w.observables, v.observables);

    // a prediction at a calibrated angle from the report, without measurements: A(t) every
    // 0.01 s to the calibration's end; the headline point alone with --samples 1
    let report = out.join("report.json");
    let request = PredictRequest {
        report: report.clone(),
        angle: 19.0,
        out: dir.join("p19"),
        samples: 1,
        packings: 2,
        data: None,
        profiles: None,
        tracers: None,
        front: None,
        until: Some(0.2),
    };
    let one = predict(&request, &runner, true).unwrap();
    assert_eq!((one.runs, one.draws.len()), (2, 1));
    assert_eq!(one.draws[0], h.friction.0);
    assert!(one.observables[0].measured.is_none());
    assert_eq!(one.observables[0].points, 21);

    // bad requests: an angle out of range, a report without a posterior
    let e = predict(
        &PredictRequest {
            angle: 75.0,
            ..request.clone()
        },
        &runner,
        true,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--angle"), "{e}");
    let mut bare: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    bare["posterior"] = serde_json::Value::Null;
    let bare_path = dir.join("bare-report.json");
    std::fs::write(&bare_path, bare.to_string()).unwrap();
    let _: Report = serde_json::from_value(bare).unwrap();
    let e = predict(
        &PredictRequest {
            report: bare_path,
            samples: 8,
            ..request
        },
        &runner,
        true,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("no posterior") && e.contains("--samples 1"),
        "{e}"
    );
}

#[test]
fn repeats_measured_at_other_times_are_refused_naming_both_files() {
    let dir = std::env::temp_dir().join(format!("flumecal-repeats-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a = dir.join("r1.csv");
    let b = dir.join("r2.csv");
    std::fs::write(&a, "t,area_ratio\n0,1\n0.1,0.9\n0.2,0.8\n").unwrap();
    std::fs::write(&b, "t,area_ratio\n0,1\n0.1,0.9\n0.25,0.8\n").unwrap();
    let config = CalibrationConfig {
        targets: vec![Target {
            angle: 19.0,
            data: Files(vec![a.clone(), b.clone()]),
            profiles: None,
            tracers: None,
            front: None,
        }],
        ..Default::default()
    };
    let e = config.clone().prepare().unwrap_err().to_string();
    assert!(
        e.contains(&b.display().to_string()) && e.contains(&a.display().to_string()),
        "{e}"
    );
    // an unreadable repeat is named with its line
    std::fs::write(&b, "t,area_ratio\n0,1\n0.1,x\n0.2,0.8\n").unwrap();
    let e = config.clone().prepare().unwrap_err().to_string();
    assert!(e.contains(&format!("{}:3", b.display())), "{e}");
    // the same times: the mean, and the scatter of two repeats
    std::fs::write(&b, "t,area_ratio\n0,1\n0.1,0.8\n0.2,0.8\n").unwrap();
    let p = config.prepare().unwrap();
    for (got, want) in p.curves[0].ratios.iter().zip([1.0, 0.85, 0.8]) {
        assert!((got - want).abs() < 1e-12, "{:?}", p.curves[0].ratios);
    }
    assert_eq!(p.curves[0].ratios.len(), 3);
    let s = p.scatter[0][0].unwrap();
    // one pair differs by 0.1: squares 2 x 0.05^2 over 3 points x (2 - 1)
    assert!((s.sigma - (0.005f64 / 3.0).sqrt()).abs() < 1e-12, "{s:?}");
    assert!((p.sigmas[0][0] - s.sigma / 2f64.sqrt()).abs() < 1e-15);
}
