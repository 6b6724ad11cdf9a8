//! Every calibration preset in calib/ reads, validates and prepares (its data files exist
//! and parse), and the presets whose committed report was made without the default
//! refinement say so, so that rerunning one gives the committed report.

use flumecal::calibrate::config::CalibrationConfig;
use flumecal::calibrate::strategy::StrategyKind;
use std::path::{Path, PathBuf};

/// The calibration configs (those with targets) in calib/ and its subfolders.
fn presets() -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut dirs = vec![PathBuf::from("calib")];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "toml")
                && std::fs::read_to_string(&p).unwrap().contains("[[targets]]")
            {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn every_preset_reads_and_prepares_and_matches_its_committed_report() {
    let all = presets();
    assert!(all.len() >= 20, "{all:?}");
    for p in &all {
        let cfg = CalibrationConfig::from_file(p).unwrap_or_else(|e| panic!("{e}"));
        let refinement = cfg.refinement_evaluations();
        let strategy = cfg.search.strategy;
        cfg.prepare()
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        // a committed report beside it (calib/NAME/report.json) was made with the refinement
        // the config resolves to
        let report = p.with_extension("").join("report.json");
        if !report.exists() || strategy != StrategyKind::Bayes {
            continue;
        }
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        let refined = r["evaluations"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["stage"] == "posterior")
            .count();
        assert_eq!(
            refined > 0,
            refinement > 0,
            "{}: {refined} refinement runs in {}, the config resolves to {refinement}",
            p.display(),
            report.display()
        );
    }
    assert!(Path::new("calib/lab.toml").exists());
}
