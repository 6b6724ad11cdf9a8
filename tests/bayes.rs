//! The Bayesian strategy on a reduced scene (250 spheres): a twin experiment whose "measured"
//! curve comes from a packing the calibration never sees, at known friction.
#![allow(clippy::needless_range_loop)]

use flumecal::calibrate::config::{Bounds, CalibrationConfig, PosteriorSettings, Search, Target};
use flumecal::calibrate::runner::LocalPool;
use flumecal::calibrate::strategy::StrategyKind;
use flumecal::calibrate::{calibrate, Stage};
use flumecal::flume::Scene;
use flumecal::packing;
use flumecal::simulate::{self, AreaProbe};
use std::path::{Path, PathBuf};

/// The true friction of the twin (that of the README's reduced-scene study).
const TRUTH: [f64; 3] = [0.25, 0.2, 0.1];
/// The packing seed of the "measurement"; the calibration uses seeds 1 and 2.
const MEASURED_SEED: u64 = 7;

fn scene() -> Scene {
    Scene::from_file(Path::new("tests/data/calib.toml")).unwrap()
}

/// Packings (seeds 7, 1, 2 at 19 degrees) and the curve at TRUTH from seed 7, 0 to 0.4 s.
fn fixture() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flumecal-bayes-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("packings")).unwrap();
    let s = scene();
    for seed in [MEASURED_SEED, 1, 2] {
        let (p, record) = packing::fill(&s, seed, true).unwrap();
        let name = if seed == MEASURED_SEED {
            dir.join("measured_packing.csv")
        } else {
            dir.join(format!("packings/a19_s{seed}.csv"))
        };
        packing::write(&name, &p, Some(&record)).unwrap();
        if seed == MEASURED_SEED {
            let s = s.clone().with_friction(TRUTH).unwrap();
            let mut sim = simulate::start(&s, &p).unwrap();
            let mut probe = AreaProbe::new(&s, &sim);
            let mut csv = String::from("t,area_ratio\n");
            for k in 0..=40 {
                sim.run_until(k as f64 * 0.01).unwrap();
                csv += &format!("{},{}\n", k as f64 * 0.01, probe.sample(&sim).area_ratio);
            }
            std::fs::write(dir.join("area_19.csv"), csv).unwrap();
        }
    }
    dir
}

#[test]
fn twin_posterior_intervals_cover_the_truth_within_30_runs_and_a_rerun_reproduces_them() {
    let dir = fixture();
    let config = CalibrationConfig {
        targets: vec![Target::area(19.0, dir.join("area_19.csv"))],
        scene: scene(),
        bounds: Bounds {
            f_ss: [0.08, 0.48],
            f_sb: [0.08, 0.48],
            f_sw: [0.02, 0.3],
        },
        search: Search {
            strategy: StrategyKind::Bayes,
            max_evaluations: 30,
            ..Default::default()
        },
        packing_seeds: vec![1, 2],
        packing_dir: Some(dir.join("packings")),
        // the search alone first (the default would hold a third back for the refinement)
        posterior: PosteriorSettings {
            evaluations: Some(0),
            ..Default::default()
        },
        ..Default::default()
    };
    let out = dir.join("calibration");
    let runner = LocalPool::new(0).unwrap();
    let r = calibrate(config.clone(), &out, &runner, true).unwrap();
    let p = r.posterior.as_ref().expect("a posterior");
    // the 90 % intervals cover the truth, each coefficient
    for k in 0..3 {
        let [lo, hi] = p.intervals[k];
        assert!(
            lo <= TRUTH[k] && TRUTH[k] <= hi,
            "coefficient {k}: interval {lo:.3}..{hi:.3} misses {} ({p:?})",
            TRUTH[k]
        );
        assert!(lo >= config.bounds.as_array()[k][0] && hi <= config.bounds.as_array()[k][1]);
    }
    // every run was complete: no early stopping in this strategy, 30 run-equivalents
    assert_eq!(r.stopped_early, 0);
    assert_eq!(r.evaluations.len(), 30);
    assert!((r.run_equivalents - 30.0).abs() < 1e-9);
    // the order of the stages: the design (8 = 2 d + 2 points), acquisitions, one repeat
    let stages: Vec<Stage> = r.evaluations.iter().map(|e| e.stage).collect();
    assert!(
        stages[..8].iter().all(|&s| s == Stage::Design),
        "{stages:?}"
    );
    assert!(
        stages[8..29].iter().all(|&s| s == Stage::Acquisition),
        "{stages:?}"
    );
    assert_eq!(stages[29], Stage::Repeat);
    // the noise model saw the repeat on the second packing
    let noise = &p.noise[0];
    assert!(
        noise.packing_repeats == 1 && noise.packing_sigma > 0.0,
        "{noise:?}"
    );
    assert!(noise.effective_points >= 1.0 && noise.effective_points <= 41.0);
    // the correlation matrix is one
    for a in 0..3 {
        assert_eq!(p.correlation[a][a], 1.0);
        for b in 0..3 {
            assert!((p.correlation[a][b] - p.correlation[b][a]).abs() < 1e-12);
            assert!(p.correlation[a][b].abs() <= 1.0 + 1e-12);
        }
    }
    assert!(out.join("posterior.svg").exists() && out.join("best.svg").exists());
    // the summary gives the likelihood's sigma of each observable, with its two parts
    let text = flumecal::calibrate::summary_text(&r);
    let noise = &p.noise[0];
    assert!(
        text.contains("likelihood noise")
            && text.contains(&format!("sigma {:.4}", noise.sigma))
            && text.contains(&format!("measurement {:.4}", noise.measurement_sigma)),
        "{text}"
    );
    let log = r.search_log.as_ref().unwrap();
    assert!(!log.batches.is_empty() && !log.stopped_by.is_empty());

    // rerun: every evaluation reused, the same points and the same posterior
    let again = calibrate(config.clone(), &out, &runner, true).unwrap();
    assert_eq!(again.reused, again.evaluations.len());
    let frictions = |r: &flumecal::calibrate::Report| {
        r.evaluations.iter().map(|e| e.friction).collect::<Vec<_>>()
    };
    assert_eq!(frictions(&again), frictions(&r));
    assert_eq!(again.posterior, r.posterior);
    assert_eq!(again.best, r.best);

    // the same search with 12 more runs held back for the posterior refinement: the search's
    // 29 runs and the repeat are reused, the refinement adds its own where the surrogate is
    // unsure, and the intervals still cover the truth
    let mut refined = config.clone();
    refined.search.max_evaluations = 42;
    refined.posterior.evaluations = Some(12);
    let runner = LocalPool::new(0).unwrap();
    let f = flumecal::calibrate::calibrate_with(
        refined,
        &out,
        &runner,
        true,
        &flumecal::calibrate::Silent,
        true,
    )
    .unwrap();
    // 11 refinement runs (42 less the 30 and the one repeat held in reserve for a new best),
    // then the repeat of the best when a refinement run became it
    let best_is_new = f.best.friction != r.best.friction;
    let refined_runs = 11;
    assert_eq!(
        f.evaluations.len(),
        30 + refined_runs + usize::from(best_is_new)
    );
    assert_eq!(f.reused, 30);
    let stages: Vec<Stage> = f.evaluations.iter().map(|e| e.stage).collect();
    assert_eq!(
        stages[..30],
        r.evaluations.iter().map(|e| e.stage).collect::<Vec<_>>()[..]
    );
    assert!(
        stages[30..30 + refined_runs]
            .iter()
            .all(|&s| s == Stage::Posterior),
        "{stages:?}"
    );
    if best_is_new {
        assert_eq!(stages[41], Stage::Repeat);
    }
    let log = f.refinement.as_ref().expect("the refinement's record");
    assert_eq!(
        log.batches.iter().map(|b| b.points.len()).sum::<usize>(),
        refined_runs
    );
    let fp = f.posterior.as_ref().expect("a posterior");
    for k in 0..3 {
        let [lo, hi] = fp.intervals[k];
        assert!(
            lo <= TRUTH[k] && TRUTH[k] <= hi,
            "refined, coefficient {k}: interval {lo:.3}..{hi:.3} misses {}",
            TRUTH[k]
        );
    }
    // where the surrogate was unsure it now knows: the intervals narrow (measured: 87, 90,
    // 82 % of the range before, 65, 75, 83 % after)
    let total =
        |p: &flumecal::calibrate::posterior::Posterior| p.relative_widths.iter().sum::<f64>();
    assert!(
        total(fp) < total(p) - 0.2,
        "{:?} -> {:?}",
        p.relative_widths,
        fp.relative_widths
    );
    let text = flumecal::calibrate::summary_text(&f);
    assert!(text.contains("posterior refinement: ") && text.contains("on the surrogate's mean"));
    // the surrogate's uncertainty widens (the weight exp(-exp(g)) is convex for g >= 0, and
    // g = ln(1 + misfit) is >= 0 wherever the surrogate is right)
    for p in [p, fp] {
        for k in 0..3 {
            let (on_mean, w) = (p.relative_widths_on_mean.unwrap()[k], p.relative_widths[k]);
            assert!(on_mean > 0.0 && on_mean <= w + 0.05, "{p:?}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
