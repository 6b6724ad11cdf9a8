//! Predictions from a calibration's posterior: forward runs at posterior draws on several
//! packings, measured the way the lab measures (A(t)/A0, PTV profiles, tracers, the front),
//! summarised point by point by the median and the 5-95 % band, and compared with
//! measurements where they are given.
//!
//! Two bands per point:
//! - the model's band: the 5 % and 95 % quantiles of the simulated values over every run
//!   (posterior draws times packings), what the calibrated model says a new experiment
//!   gives (the friction's uncertainty and the packing's variation, no measurement noise);
//! - the band of a measurement: the quantiles of the mixture of N(s_j, sigma^2) over the runs'
//!   values s_j, sigma the measurement's standard deviation (as the calibration takes it: the
//!   repeats' scatter of their mean, the file's `sigma` column, or `[observables]`). A
//!   measured value is inside it with 90 % probability if the model is right.
//!
//! With measurements the prediction reports the share of measured points inside the band of
//! a measurement, and the RMS of (measured - median) over the predictive standard deviation
//! sqrt(sigma^2 + var_j s_j), about 1 when the model and its uncertainty are right.
//!
//! Runs are the calibration's jobs ([`crate::calibrate::runner::Job`]): stored as they
//! finish in `<out>/evaluations`, so an interrupted prediction resumes, and run on the local
//! pool or on Slurm like a calibration's.

use crate::calibrate::config::{CalibrationConfig, Files, Prepared, Target};
use crate::calibrate::runner::{RunResult, Runner, Store};
use crate::calibrate::{stored_or_run, Progress, Report};
use crate::error::{Error, Result};
use crate::io;
use crate::measure::curve::AreaCurve;
use crate::measure::observables::Observable;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The lower and upper quantile of the bands.
pub const BAND: [f64; 2] = [0.05, 0.95];

/// What to predict.
#[derive(Debug, Clone)]
pub struct PredictRequest {
    /// The calibration's report.json.
    pub report: PathBuf,
    /// Tilt (degrees) of the prediction: any angle in the scene's range.
    pub angle: f64,
    /// Output folder: runs, packings, the band files, prediction.json, plots.
    pub out: PathBuf,
    /// Posterior draws (1: the report's headline point alone).
    pub samples: usize,
    /// Packings per draw.
    pub packings: usize,
    /// Measured A(t)/A0 (one file or repeats); without it A(t) is predicted every 0.01 s.
    pub data: Option<Files>,
    /// Measured PTV profiles (one file or repeats): predicted at their points.
    pub profiles: Option<Files>,
    /// Measured tracers: predicted at their points.
    pub tracers: Option<Files>,
    /// Measured front: predicted at its times.
    pub front: Option<Files>,
    /// End time (s) without `data` (default: the calibration's first curve's end).
    pub until: Option<f64>,
}

/// A prediction as `prediction.json` records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// flumecal version.
    pub version: String,
    /// The calibration report it came from.
    pub report: PathBuf,
    /// Tilt (degrees).
    pub angle: f64,
    /// Where the frictions come from: "posterior draws", or the report's headline point.
    pub source: String,
    /// The friction of each draw (f_ss, f_sb, f_sw).
    pub draws: Vec<[f64; 3]>,
    /// The packing seeds each draw ran on.
    pub packing_seeds: Vec<u64>,
    /// Runs (draws x packings), those that failed, and those reused from an earlier
    /// invocation.
    pub runs: usize,
    /// Runs that failed (left out of the bands).
    pub failed: usize,
    /// Runs reused from an earlier invocation into the same folder.
    pub reused: usize,
    /// The bands' quantiles.
    pub band: [f64; 2],
    /// Each observable's band.
    pub observables: Vec<ObservableBand>,
    /// Wall time of this invocation (s).
    pub wall_seconds: f64,
}

/// The band of one observable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservableBand {
    /// Which observable (its unit for the widths below).
    pub observable: Observable,
    /// Predicted points.
    pub points: usize,
    /// The CSV with the band point by point.
    pub file: String,
    /// Mean half-width (hi - lo) / 2 of the model's band.
    pub mean_half_width: f64,
    /// Largest half-width of the model's band.
    pub max_half_width: f64,
    /// The comparison with the measurement, when one was given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured: Option<Comparison>,
    /// For A(t) measured past the calibration's window (`search.window_end`): the points
    /// inside the band before and after it (after it the model extrapolates).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<WindowSplit>,
}

/// The measured points inside the band within the calibration's window and after it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowSplit {
    /// The calibration's window end (s).
    pub window_end: f64,
    /// (inside the band, points) at times up to the window's end.
    pub within: [usize; 2],
    /// (inside the band, points) at later times.
    pub after: [usize; 2],
}

/// How many `measured` values at `times` lie inside their band of a measurement, up to
/// `window_end` and after it; `None` when no time is after it.
pub fn window_split(
    times: &[f64],
    bands: &[PointBand],
    measured: &[f64],
    window_end: f64,
) -> Option<WindowSplit> {
    let mut split = WindowSplit {
        window_end,
        within: [0, 0],
        after: [0, 0],
    };
    for ((t, b), m) in times.iter().zip(bands).zip(measured) {
        let side = if *t <= window_end + 1e-9 {
            &mut split.within
        } else {
            &mut split.after
        };
        side[1] += 1;
        if b.measured[0] <= *m && *m <= b.measured[1] {
            side[0] += 1;
        }
    }
    (split.after[1] > 0).then_some(split)
}

/// A measurement against the prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// The measured files (repeats averaged).
    pub files: Vec<PathBuf>,
    /// The measurement's standard deviation used (of the repeats' mean where there are
    /// repeats).
    pub sigma: f64,
    /// Share of measured points inside the band of a measurement.
    pub inside: f64,
    /// Mean half-width of the band of a measurement.
    pub mean_half_width: f64,
    /// RMS of (measured - median) over the predictive sd sqrt(sigma^2 + var of the runs).
    pub rms_over_sigma: f64,
}

/// One point's band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointBand {
    /// Median of the runs' values.
    pub median: f64,
    /// Model band [5 %, 95 %] of the runs' values.
    pub model: [f64; 2],
    /// Band of a measurement with standard deviation sigma.
    pub measured: [f64; 2],
    /// Standard deviation of the runs' values.
    pub spread: f64,
}

/// The quantile `q` of `values` (linear interpolation between order statistics, as
/// Hyndman & Fan's definition 7); NaN for none.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        1 => v[0],
        n => {
            let h = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let (i, frac) = (h.floor() as usize, h - h.floor());
            if i + 1 < n {
                v[i] + frac * (v[i + 1] - v[i])
            } else {
                v[n - 1]
            }
        }
    }
}

/// The quantile `q` of the equal mixture of N(s_j, sigma^2) over `values`, by bisection of
/// its CDF (to 1e-12 of the span); the empirical quantile for sigma = 0.
pub fn mixture_quantile(values: &[f64], sigma: f64, q: f64) -> f64 {
    if sigma <= 0.0 || values.is_empty() {
        return quantile(values, q);
    }
    let cdf = |y: f64| {
        values
            .iter()
            .map(|s| crate::calibrate::strategy::bayes::normal_cdf((y - s) / sigma))
            .sum::<f64>()
            / values.len() as f64
    };
    let lo0 = values.iter().copied().fold(f64::INFINITY, f64::min) - 10.0 * sigma;
    let hi0 = values.iter().copied().fold(f64::NEG_INFINITY, f64::max) + 10.0 * sigma;
    let (mut lo, mut hi) = (lo0, hi0);
    while hi - lo > 1e-12 * (hi0 - lo0) {
        let mid = 0.5 * (lo + hi);
        if cdf(mid) < q {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The band of one point from the runs' `values` and a measurement's `sigma`.
pub fn point_band(values: &[f64], sigma: f64) -> PointBand {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    PointBand {
        median: quantile(values, 0.5),
        model: BAND.map(|q| quantile(values, q)),
        measured: BAND.map(|q| mixture_quantile(values, sigma, q)),
        spread: var.sqrt(),
    }
}

/// The comparison of `measured` values with their bands (see [`Comparison`]).
pub fn compare(
    bands: &[PointBand],
    measured: &[f64],
    sigma: f64,
    files: Vec<PathBuf>,
) -> Comparison {
    let n = measured.len().max(1) as f64;
    let inside = bands
        .iter()
        .zip(measured)
        .filter(|(b, &m)| b.measured[0] <= m && m <= b.measured[1])
        .count() as f64
        / n;
    let rms = (bands
        .iter()
        .zip(measured)
        .map(|(b, m)| (m - b.median).powi(2) / (sigma * sigma + b.spread * b.spread).max(1e-300))
        .sum::<f64>()
        / n)
        .sqrt();
    Comparison {
        files,
        sigma,
        inside,
        mean_half_width: bands
            .iter()
            .map(|b| 0.5 * (b.measured[1] - b.measured[0]))
            .sum::<f64>()
            / bands.len().max(1) as f64,
        rms_over_sigma: rms,
    }
}

/// Reads a calibration report.
pub fn read_report(path: &Path) -> Result<Report> {
    let text = io::read_text(path)?;
    serde_json::from_str(&text).map_err(|e| {
        Error::input(
            path,
            e.line(),
            "report",
            format!("not a flumecal calibration report ({e})"),
        )
    })
}

/// The frictions to run: `samples` posterior draws (a systematic resample of the report's
/// stored draws), or the headline point for `samples = 1`.
pub fn draws_of(report: &Report, path: &Path, samples: usize) -> Result<(Vec<[f64; 3]>, String)> {
    if samples == 0 {
        return Err(Error::config("--samples", "must be at least 1"));
    }
    let (point, source) = report.forward_point();
    if samples == 1 {
        return Ok((vec![point.0], source));
    }
    let Some(p) = &report.posterior else {
        return Err(Error::input(
            path,
            0,
            "posterior",
            "this report has no posterior (too few finished runs, or an older grid-nm calibration): predict with --samples 1 at its best evaluation, or calibrate with --strategy bayes",
        ));
    };
    if p.draws.is_empty() {
        return Err(Error::input(
            path,
            0,
            "posterior.draws",
            "this report was written before reports kept their posterior draws: rerun its calibrate command into the same --out (every finished run is reused) to add them, or predict with --samples 1",
        ));
    }
    let n = p.draws.len();
    let picks = (0..samples)
        .map(|i| p.draws[((2 * i + 1) * n / (2 * samples)).min(n - 1)])
        .collect();
    Ok((picks, "posterior draws".into()))
}

/// The calibration's configuration re-aimed at the prediction: one target at the angle with
/// the given measurements, the first `packings` packing seeds (more added after the last
/// when it has fewer), no window.
fn prediction_config(report: &Report, req: &PredictRequest) -> Result<CalibrationConfig> {
    crate::flume::validate_angle("--angle", req.angle)?;
    if req.packings == 0 || req.packings > 64 {
        return Err(Error::config("--packings", "must be 1 to 64"));
    }
    let mut cfg = report.config.clone();
    cfg.targets = vec![Target {
        angle: req.angle,
        data: req
            .data
            .clone()
            .unwrap_or_else(|| Files(vec![PathBuf::from("(predicted)")])),
        profiles: req.profiles.clone(),
        tracers: req.tracers.clone(),
        front: req.front.clone(),
    }];
    let mut seeds = cfg.packing_seeds.clone();
    while seeds.len() < req.packings {
        let next = seeds.iter().max().copied().unwrap_or(0) + 1;
        seeds.push(next);
    }
    seeds.truncate(req.packings);
    cfg.packing_seeds = seeds;
    cfg.search.ensemble = 1;
    cfg.search.window_end = None;
    cfg.validation = Default::default();
    cfg.posterior.evaluations = Some(0);
    cfg.search.max_evaluations = cfg.search.max_evaluations.max(req.packings);
    if cfg.packing_dir.as_ref().is_some_and(|d| !d.is_dir()) {
        cfg.packing_dir = None;
    }
    Ok(cfg)
}

/// The configuration prepared: the measured curve, or A(t) every 0.01 s to `until`.
fn prepare(cfg: CalibrationConfig, report: &Report, req: &PredictRequest) -> Result<Prepared> {
    if req.data.is_some() {
        return cfg.prepare();
    }
    let until = req
        .until
        .or_else(|| report.targets.first().map(|t| t.end_time))
        .unwrap_or(1.0);
    if !(until.is_finite() && until > 0.02 && until <= 60.0) {
        return Err(Error::config("--until", "must be 0.02 to 60 s"));
    }
    let n = (until / 0.01).round() as usize;
    let times: Vec<f64> = (0..=n).map(|k| k as f64 * until / n as f64).collect();
    let curve = AreaCurve {
        file: PathBuf::from("(predicted)"),
        ratios: vec![1.0; times.len()],
        times,
        sigmas: None,
    };
    cfg.prepare_with(vec![(curve, None)])
}

/// Runs a prediction into `req.out`: the runs, `prediction.json`, a CSV and an SVG per
/// observable.
pub fn predict(req: &PredictRequest, runner: &dyn Runner, quiet: bool) -> Result<Prediction> {
    let wall = Instant::now();
    let report = read_report(&req.report)?;
    let (draws, source) = draws_of(&report, &req.report, req.samples)?;
    let cfg = prediction_config(&report, req)?;
    let prepared = prepare(cfg, &report, req)?;
    let _lock = io::DirLock::acquire(&req.out)?;
    let progress = Progress::new((draws.len() * req.packings) as u64, quiet);
    let packings = crate::calibrate::prepare_packings(&prepared, &req.out, &progress)?;
    let store = Store::open(&req.out)?;
    let mut jobs = Vec::new();
    let mut labels = Vec::new();
    for f in &draws {
        for k in 0..req.packings {
            jobs.push(crate::calibrate::job_of(
                &prepared,
                &packings,
                *f,
                (k, 0),
                f64::INFINITY,
            ));
            labels.push(format!(
                "f_ss={:.4} f_sb={:.4} f_sw={:.4} at {} deg, seed {}",
                f[0], f[1], f[2], req.angle, prepared.config.packing_seeds[k]
            ));
        }
    }
    let results = stored_or_run(
        &jobs,
        &labels,
        (&store, runner),
        &progress,
        true,
        "prediction run",
    )?;
    progress.bar.finish_and_clear();
    let reused = results.iter().filter(|r| r.1).count();
    let runs: Vec<&RunResult> = results
        .iter()
        .map(|r| &r.0)
        .filter(|r| r.complete && r.failed.is_none())
        .collect();
    if runs.is_empty() {
        return Err(Error::Numerical {
            time: 0.0,
            sphere: None,
            what: "every prediction run failed".into(),
            advice:
                "check the scene at this angle with `flumecal simulate` at the report's friction"
                    .into(),
        });
    }
    let observables = write_bands(&prepared, req, &runs, report.config.search.window_end)?;
    let prediction = Prediction {
        version: env!("CARGO_PKG_VERSION").to_string(),
        report: req.report.clone(),
        angle: req.angle,
        source,
        draws,
        packing_seeds: prepared.config.packing_seeds.clone(),
        runs: results.len(),
        failed: results.len() - runs.len(),
        reused,
        band: BAND,
        observables,
        wall_seconds: wall.elapsed().as_secs_f64(),
    };
    io::write_json(&req.out.join("prediction.json"), &prediction)?;
    Ok(prediction)
}

/// The band of every observable, written as `<observable>.csv` and `<observable>.svg`.
fn write_bands(
    prepared: &Prepared,
    req: &PredictRequest,
    runs: &[&RunResult],
    window_end: Option<f64>,
) -> Result<Vec<ObservableBand>> {
    let obs = &prepared.observations[0];
    let curve = &prepared.curves[0];
    let target = &prepared.config.targets[0];
    let mut out = Vec::new();
    for (slot, kind) in crate::calibrate::objective::ALL.into_iter().enumerate() {
        let (measured, files): (Vec<f64>, Option<&Files>) = match kind {
            Observable::Area => (curve.ratios.clone(), req.data.as_ref()),
            _ => (
                obs.measured(kind).iter().map(|m| m.1).collect(),
                target.extra_files()[slot - 1],
            ),
        };
        if measured.is_empty() {
            continue;
        }
        let values: Vec<Vec<f64>> = runs
            .iter()
            .filter_map(|r| crate::calibrate::values_of(r, kind))
            .filter(|v| v.len() == measured.len())
            .collect();
        let sigma = if files.is_some() {
            prepared.sigmas[0][slot]
        } else {
            0.0
        };
        let bands: Vec<PointBand> = (0..measured.len())
            .map(|i| point_band(&values.iter().map(|v| v[i]).collect::<Vec<_>>(), sigma))
            .collect();
        let half: Vec<f64> = bands
            .iter()
            .map(|b| 0.5 * (b.model[1] - b.model[0]))
            .collect();
        let measured = files.map(|_| measured);
        let file = format!("{}.csv", kind.name());
        write_band_csv(
            &req.out.join(&file),
            kind,
            prepared,
            &bands,
            measured.as_deref(),
        )?;
        plot_band(
            &req.out,
            kind,
            prepared,
            &bands,
            measured.as_deref(),
            req.angle,
        )?;
        let window = match (kind, window_end, measured.as_deref()) {
            (Observable::Area, Some(w), Some(m)) => window_split(&curve.times, &bands, m, w),
            _ => None,
        };
        out.push(ObservableBand {
            observable: kind,
            points: bands.len(),
            file,
            mean_half_width: half.iter().sum::<f64>() / half.len() as f64,
            max_half_width: half.iter().copied().fold(0.0, f64::max),
            window,
            measured: measured.map(|m| {
                compare(
                    &bands,
                    &m,
                    sigma,
                    files.map(|f| f.0.clone()).unwrap_or_default(),
                )
            }),
        });
    }
    Ok(out)
}

/// The columns that say where each point of `kind` is, and their values.
fn point_columns(kind: Observable, prepared: &Prepared) -> (&'static str, Vec<String>) {
    let obs = &prepared.observations[0];
    match kind {
        Observable::Area => (
            "t",
            prepared.curves[0]
                .times
                .iter()
                .map(|t| format!("{t}"))
                .collect(),
        ),
        Observable::Profiles => (
            "t,x,y",
            obs.profiles
                .iter()
                .map(|p| format!("{},{},{}", p.t, p.x, p.y))
                .collect(),
        ),
        Observable::Tracers => (
            "id,t,axis",
            obs.tracers
                .iter()
                .flat_map(|tr| {
                    tr.path.iter().flat_map(move |(t, _)| {
                        [format!("{},{t},x", tr.id), format!("{},{t},y", tr.id)]
                    })
                })
                .collect(),
        ),
        Observable::Front => ("t", obs.front.iter().map(|f| format!("{}", f.t)).collect()),
    }
}

/// `<observable>.csv`: where, median, the model's band, and with a measurement the band of
/// a measurement, the measured value and whether it is inside.
fn write_band_csv(
    path: &Path,
    kind: Observable,
    prepared: &Prepared,
    bands: &[PointBand],
    measured: Option<&[f64]>,
) -> Result<()> {
    let (head, rows) = point_columns(kind, prepared);
    let mut s = format!("{head},median,lo,hi");
    if measured.is_some() {
        s += ",lo_measured,hi_measured,measured,inside";
    }
    s += "\n";
    for (i, (row, b)) in rows.iter().zip(bands).enumerate() {
        s += &format!("{row},{},{},{}", b.median, b.model[0], b.model[1]);
        if let Some(m) = measured {
            let inside = b.measured[0] <= m[i] && m[i] <= b.measured[1];
            s += &format!(
                ",{},{},{},{}",
                b.measured[0], b.measured[1], m[i], inside as u8
            );
        }
        s += "\n";
    }
    io::write_atomic(path, s.as_bytes())
}

/// `<observable>.svg`: A(t) with its band against time; the other observables point by
/// point.
fn plot_band(
    dir: &Path,
    kind: Observable,
    prepared: &Prepared,
    bands: &[PointBand],
    measured: Option<&[f64]>,
    angle: f64,
) -> Result<()> {
    let path = dir.join(format!("{}.svg", kind.name()));
    let title = format!(
        "{} at {angle} deg: median and {:.0}-{:.0} % band of the posterior predictions",
        kind.name(),
        100.0 * BAND[0],
        100.0 * BAND[1]
    );
    let xs: Vec<f64> = match kind {
        Observable::Area => prepared.curves[0].times.clone(),
        _ => (0..bands.len()).map(|i| i as f64).collect(),
    };
    let median: Vec<(f64, f64)> = xs.iter().zip(bands).map(|(&x, b)| (x, b.median)).collect();
    let band: Vec<(f64, f64, f64)> = xs
        .iter()
        .zip(bands)
        .map(|(&x, b)| (x, b.model[0], b.model[1]))
        .collect();
    let points: Option<Vec<(f64, f64)>> =
        measured.map(|m| xs.iter().copied().zip(m.iter().copied()).collect());
    match kind {
        Observable::Area => crate::plot::plot_area_band(
            &path,
            &median,
            points.as_deref(),
            &band,
            "5-95 % band of the predictions",
            &title,
        ),
        _ => crate::plot::plot_band(
            &path,
            &median,
            points.as_deref(),
            &band,
            &format!("{} [{}]", kind.name(), kind.unit()),
            &title,
        ),
    }
}

/// A human summary of a prediction.
pub fn summary_text(p: &Prediction) -> String {
    let mut s = format!(
        "prediction at {} deg: {} runs ({} x {} on {} packings; {} failed, {} reused)\n",
        p.angle,
        p.runs,
        p.source,
        p.draws.len(),
        p.packing_seeds.len(),
        p.failed,
        p.reused
    );
    for o in &p.observables {
        s += &format!(
            "  {:<8} {:>4} points  {:.0}-{:.0} % band half-width {:.4} {} (mean), {:.4} (max)  -> {}\n",
            o.observable.name(),
            o.points,
            100.0 * p.band[0],
            100.0 * p.band[1],
            o.mean_half_width,
            o.observable.unit(),
            o.max_half_width,
            o.file
        );
        if let Some(c) = &o.measured {
            s += &format!(
                "           measured: {:.0} % of the points inside the band of a measurement (sigma {:.4}, half-width {:.4}); RMS of measured - median {:.2} predictive sd\n",
                100.0 * c.inside,
                c.sigma,
                c.mean_half_width,
                c.rms_over_sigma
            );
        }
        if let Some(w) = &o.window {
            s += &format!(
                "           inside the calibration's window (to {} s): {} of {}; after it, where the model extrapolates: {} of {}\n",
                w.window_end, w.within[0], w.within[1], w.after[0], w.after[1]
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_order_statistics_and_of_a_gaussian_mixture() {
        let v = [3.0, 1.0, 2.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert!((quantile(&v, 0.05) - 1.2).abs() < 1e-12);
        // one component: mean +- 1.6449 sigma (to the CDF approximation's 1e-7)
        let z = 1.6448536269514722;
        assert!((mixture_quantile(&[0.3], 0.1, 0.95) - (0.3 + 0.1 * z)).abs() < 1e-6);
        assert!((mixture_quantile(&[0.3], 0.1, 0.05) - (0.3 - 0.1 * z)).abs() < 1e-6);
        // two far components: the median lies between them, the 5 % quantile is the lower
        // one's 10 % quantile (0.3 - 1.2816 sigma)
        let m = mixture_quantile(&[0.0, 10.0], 0.1, 0.05);
        assert!((m - (0.0 - 0.1 * 1.2815515655446004)).abs() < 1e-6, "{m}");
        // sigma 0: the empirical quantile
        assert_eq!(mixture_quantile(&v, 0.0, 0.5), 3.0);
    }

    #[test]
    fn the_band_of_a_measurement_covers_90_percent_of_draws_from_the_predictive() {
        // runs s_j ~ N(mu_i, tau^2) at 300 points, measurements m_i ~ N(mu_i, tau^2 + sigma^2):
        // the band of a measurement holds 90 % of them (binomial sd 1.7 %), the RMS over the
        // predictive sd is about 1, and the model's band alone (sigma left out) holds fewer
        let mut rng = crate::rng::SplitMix64::new(3);
        let (tau, sigma) = (0.02, 0.02);
        let mut bands = Vec::new();
        let mut measured = Vec::new();
        let mut inside_model = 0;
        for i in 0..300 {
            let mu = 0.5 + 0.001 * i as f64;
            let runs: Vec<f64> = (0..200).map(|_| mu + tau * rng.normal()).collect();
            let m = mu + (tau * tau + sigma * sigma).sqrt() * rng.normal();
            let b = point_band(&runs, sigma);
            inside_model += (b.model[0] <= m && m <= b.model[1]) as usize;
            bands.push(b);
            measured.push(m);
        }
        let c = compare(&bands, &measured, sigma, Vec::new());
        assert!((c.inside - 0.9).abs() < 0.05, "{}", c.inside);
        assert!((c.rms_over_sigma - 1.0).abs() < 0.1, "{}", c.rms_over_sigma);
        let model_share = inside_model as f64 / 300.0;
        // the model's band has the coverage of +-1.645 tau / sqrt(2) tau: 75 %
        assert!((model_share - 0.75).abs() < 0.07, "{model_share}");
        // the half-width of the band of a measurement: 1.645 sqrt(tau^2 + sigma^2)
        let want = 1.6448536269514722 * (tau * tau + sigma * sigma).sqrt();
        assert!(
            (c.mean_half_width / want - 1.0).abs() < 0.05,
            "{}",
            c.mean_half_width
        );
    }

    #[test]
    fn the_window_split_counts_points_before_and_after_the_window() {
        let band = |lo: f64, hi: f64| PointBand {
            median: 0.5 * (lo + hi),
            model: [lo, hi],
            measured: [lo, hi],
            spread: 0.0,
        };
        let times = [0.0, 0.25, 0.5, 0.75, 1.0];
        let bands: Vec<PointBand> = (0..5).map(|_| band(0.4, 0.6)).collect();
        // inside, inside, outside | inside, outside
        let measured = [0.5, 0.45, 0.7, 0.55, 0.3];
        let w = window_split(&times, &bands, &measured, 0.5).unwrap();
        assert_eq!((w.within, w.after), ([2, 3], [1, 2]));
        // nothing after the window: no split
        assert_eq!(window_split(&times, &bands, &measured, 1.0), None);
    }
}
