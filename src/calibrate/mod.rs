//! Calibration of (f_ss, f_sb, f_sw) against the measured A(t)/A0 curves and, where given,
//! PTV profiles, tracer paths and the front.
//!
//! - [`config`]: targets, bounds, search settings, validated before any run;
//! - [`runner`]: evaluations as pure, hashed jobs; a local parallel pool; the result store;
//! - [`slurm`]: the same jobs as a Slurm job array;
//! - [`strategy`]: what to evaluate next: grid screening, Nelder-Mead, the Bayesian search;
//! - [`gp`]: the Gaussian-process surrogate; [`design`]: Latin hypercubes and Halton points;
//! - [`objective`]: the sum of normalised squared residuals over every observable;
//! - [`posterior`]: the posterior of the friction on a surrogate of the likelihood;
//! - [`refine`]: runs after the search where that posterior is least certain;
//! - `report` (re-exported here): [`Report`], its plots and [`summary_text`];
//! - this module: the calibration itself (packings, evaluations, the noise floor).
//!
//! Objective ([`objective`]): for each target angle and observable the mean square of the
//! residuals (simulated minus measured, at the measured times and places, each over its
//! sigma), summed so that A/A0, velocities in m/s and positions in m add up. Every candidate
//! starts from the same packing (common random numbers); the best is then repeated on the
//! other packing seeds, whose spread is the noise floor.
//!
//! Exact early stopping: the running sum of squares only grows as simulated time advances, so
//! a screening run whose partial objective already exceeds the best of the earlier batches is
//! stopped and recorded with that lower bound. Thresholds come only from finished batches of
//! a fixed size, so the record is the same on any machine and after any resume.

pub mod config;
pub mod covariance;
pub mod coverage;
pub mod design;
pub mod gp;
pub mod objective;
pub mod posterior;
pub mod refine;
mod report;
pub mod runner;
pub mod slurm;
pub mod strategy;

use crate::error::{Error, Result};
use crate::io;
use crate::measure::observables::Observable;
use crate::packing::{self, Packing};
use config::{CalibrationConfig, Prepared};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use runner::{Job, RunObserver, RunResult, Runner, Store};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use strategy::{Evaluator, GridThenNelderMead, Strategy, StrategyKind, Trial};

pub use report::*;

/// Progress display: one bar for evaluations, one line per run in flight.
pub(crate) struct Progress {
    multi: MultiProgress,
    /// The evaluations' bar.
    pub(crate) bar: ProgressBar,
    lines: Mutex<Vec<Option<ProgressBar>>>,
    quiet: bool,
}

impl Progress {
    /// A display of `total` evaluations (hidden when `quiet`).
    pub(crate) fn new(total: u64, quiet: bool) -> Self {
        let multi = MultiProgress::new();
        let bar = if quiet {
            ProgressBar::hidden()
        } else {
            multi.add(crate::progress::bar(total, false, "evaluations"))
        };
        Progress {
            multi,
            bar,
            lines: Mutex::new(Vec::new()),
            quiet,
        }
    }
}

/// Stores each result as it finishes and shows the runs in flight.
struct BatchObserver<'a> {
    /// The display.
    progress: &'a Progress,
    /// Where results go.
    store: &'a Store,
    /// A label per job of the batch.
    labels: Vec<String>,
    /// Whether the bar counts runs (a prediction's), not evaluations (a calibration's).
    count_runs: bool,
}

/// Every job's result: from the store where a complete answer is there (reused: true), else
/// run as one batch on `runner`, each stored as it finishes. `what` names the runs in the
/// error of a transient failure (unreadable input, I/O: not the candidate's fault).
pub(crate) fn stored_or_run(
    jobs: &[Job],
    labels: &[String],
    (store, runner): (&Store, &dyn Runner),
    progress: &Progress,
    count_runs: bool,
    what: &str,
) -> Result<Vec<(RunResult, bool)>> {
    let stored: Vec<Option<RunResult>> = jobs
        .iter()
        .map(|j| store.get(&j.key()).and_then(|r| r.answer(j)))
        .collect();
    let todo: Vec<usize> = (0..jobs.len()).filter(|&k| stored[k].is_none()).collect();
    if count_runs {
        progress.bar.inc((jobs.len() - todo.len()) as u64);
    }
    let todo_jobs: Vec<Job> = todo.iter().map(|&k| jobs[k].clone()).collect();
    let observer = BatchObserver {
        progress,
        store,
        labels: todo.iter().map(|&k| labels[k].clone()).collect(),
        count_runs,
    };
    let fresh = runner.run_batch(&todo_jobs, &observer);
    if io::interrupted() {
        return Err(Error::Interrupted);
    }
    if let Some(r) = fresh.iter().find(|r| r.transient) {
        return Err(Error::config(what, r.failed.clone().unwrap_or_default()));
    }
    let mut results: Vec<Option<(RunResult, bool)>> =
        stored.into_iter().map(|r| r.map(|r| (r, true))).collect();
    for (k, r) in todo.into_iter().zip(fresh) {
        results[k] = Some((r, false));
    }
    Ok(results.into_iter().flatten().collect())
}

impl RunObserver for BatchObserver<'_> {
    fn started(&self, index: usize, _job: &Job) {
        if self.progress.quiet {
            return;
        }
        let line = self.progress.multi.add(ProgressBar::new_spinner());
        line.set_style(
            ProgressStyle::with_template("  running {msg} ({elapsed})").expect("static template"),
        );
        line.set_message(self.labels[index].clone());
        line.enable_steady_tick(std::time::Duration::from_millis(500));
        let mut lines = self
            .progress
            .lines
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if lines.len() <= index {
            lines.resize(index + 1, None);
        }
        lines[index] = Some(line);
    }

    fn finished(&self, index: usize, _job: &Job, result: &RunResult) {
        // stored as it completes: a kill loses only the runs in flight
        if let Err(e) = self.store.put(result) {
            self.progress
                .bar
                .println(format!("warning: could not store a result: {e}"));
        }
        let mut lines = self
            .progress
            .lines
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(Some(line)) = lines.get_mut(index).map(Option::take) {
            line.finish_and_clear();
            self.progress.multi.remove(&line);
        }
        if self.count_runs {
            self.progress.bar.inc(1);
        }
    }

    fn status(&self, message: &str) {
        self.progress.bar.set_message(message.to_string());
    }
}

/// The packing of each (seed, target) with its fingerprint: `[seed index][target index]`.
pub(crate) type Packings = Vec<Vec<(Arc<Packing>, String)>>;

/// The noise model of each target's observables, with the target's index and the
/// observable's slot in [area, profiles, tracers, front].
type NoiseModels = Vec<(usize, usize, posterior::NoiseModel)>;

/// A calibration in progress.
pub struct Calibration<'a> {
    prepared: Prepared,
    out: PathBuf,
    store: Store,
    runner: &'a dyn Runner,
    /// packings[seed index][target index]
    packings: Packings,
    evaluations: Vec<Evaluation>,
    progress: Progress,
    steps_per_target: Vec<u64>,
    listener: &'a dyn Listener,
    /// Evaluations the search may not spend (the posterior refinement's).
    held_back: usize,
}

/// Told of each evaluation as it is recorded, and asked whether to go on (the service's
/// event stream and its cancel button).
pub trait Listener: Sync {
    /// Evaluation `e` was recorded; `best` is the best complete candidate so far.
    fn evaluation(&self, e: &Evaluation, best: Option<&Evaluation>);
    /// True to stop the calibration after the runs in flight (as an interrupt does).
    fn cancelled(&self) -> bool {
        false
    }
}

/// A listener that hears nothing and never cancels.
pub struct Silent;

impl Listener for Silent {
    fn evaluation(&self, _e: &Evaluation, _best: Option<&Evaluation>) {}
}

/// Runs a whole calibration into `out` and writes `report.json` and the plots.
pub fn calibrate(
    config: CalibrationConfig,
    out: &Path,
    runner: &dyn Runner,
    quiet: bool,
) -> Result<Report> {
    calibrate_with(config, out, runner, quiet, &Silent, false)
}

/// Refuses an output folder whose `report.json` is of a calibration with other settings
/// (naming what differs), unless `force`. The local workers and the runner may differ.
fn check_out_folder(config: &CalibrationConfig, out: &Path, force: bool) -> Result<()> {
    let path = out.join("report.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let old: Report = match serde_json::from_str(&text) {
        Ok(r) => r,
        Err(_) if force => return Ok(()),
        Err(e) => {
            return Err(Error::input(
                &path,
                e.line(),
                "report",
                format!("unreadable calibration report ({e}): pass --force to calibrate there anyway and replace it"),
            ))
        }
    };
    // the refinement as resolved: an unset one means its default share
    let resolved = |c: &CalibrationConfig| {
        let mut c = c.clone();
        c.posterior.evaluations = Some(c.refinement_evaluations());
        serde_json::to_value(c).expect("plain data serialises")
    };
    let mut old = resolved(&old.config);
    let mut new = resolved(config);
    for v in [&mut old, &mut new] {
        if let Some(o) = v.as_object_mut() {
            o.remove("runner");
        }
        if let Some(o) = v.get_mut("search").and_then(|s| s.as_object_mut()) {
            o.remove("workers");
        }
    }
    let differs = crate::simulate::json_differences(&old, &new, 6);
    if differs.is_empty() || force {
        return Ok(());
    }
    Err(Error::config(
        "--out",
        format!(
            "{} holds a calibration of other settings (they differ in {}): choose another --out, or pass --force to calibrate there anyway (its stored runs are reused where they match, its report is replaced)",
            out.display(),
            differs.join(", ")
        ),
    ))
}

/// [`calibrate`], telling `listener` of every evaluation; `force` calibrates into a folder
/// that holds a calibration of other settings.
pub fn calibrate_with(
    config: CalibrationConfig,
    out: &Path,
    runner: &dyn Runner,
    quiet: bool,
    listener: &dyn Listener,
    force: bool,
) -> Result<Report> {
    let (config, held_out) = config.split_hold_out()?;
    let prepared = config.prepare()?;
    let _lock = io::DirLock::acquire(out)?;
    check_out_folder(&prepared.config, out, force)?;
    let wall = Instant::now();
    let s = &prepared.config.search;
    let planned = match s.strategy {
        StrategyKind::GridNm => {
            let grid_points: usize = s.grid_levels.iter().product();
            (grid_points
                + 4
                + s.nelder_mead_iterations as usize * s.nelder_mead_starts
                + prepared.config.packing_seeds.len() / s.ensemble)
                .min(s.max_evaluations)
        }
        StrategyKind::Bayes => s.max_evaluations,
    };
    // the refinement spends what the search leaves
    let held_back = prepared.config.refinement_evaluations();
    let planned = if held_back > 0 {
        s.max_evaluations
    } else {
        planned
    };
    let progress = Progress::new(planned as u64, quiet);
    let packings = prepare_packings(&prepared, out, &progress)?;
    let mut c = Calibration {
        store: Store::open(out)?,
        steps_per_target: vec![0; prepared.curves.len()],
        prepared,
        out: out.to_path_buf(),
        runner,
        packings,
        evaluations: Vec::new(),
        progress,
        listener,
        held_back,
    };
    let search_log = c.search()?;
    let mut noise = c.repeat_best()?;
    c.held_back = 0;
    let refinement = c.refine_posterior()?;
    if refinement.is_some() {
        // a refinement run may be the new best: repeated too (the stored repeats answer
        // for a best that stayed)
        noise = c.repeat_best()?;
    }
    c.progress.bar.finish_and_clear();
    let mut report = c.report(noise, search_log, refinement, wall.elapsed().as_secs_f64())?;
    if let Some(target) = held_out {
        report.validation = Some(validate_held_out(&report, target, out, runner, quiet)?);
        io::write_json(&out.join("report.json"), &report)?;
    }
    Ok(report)
}

/// Predicts the held-out `target` from the report just written into `out` (into
/// `<out>/holdout_a<angle>`), with every measurement of the target.
fn validate_held_out(
    report: &Report,
    target: config::Target,
    out: &Path,
    runner: &dyn Runner,
    quiet: bool,
) -> Result<crate::predict::Prediction> {
    let v = &report.config.validation;
    let request = crate::predict::PredictRequest {
        report: out.join("report.json"),
        angle: target.angle,
        out: out.join(format!("holdout_a{}", target.angle)),
        samples: if report.posterior.is_some() {
            v.samples
        } else {
            1
        },
        packings: v.packings,
        data: Some(target.data),
        profiles: target.profiles,
        tracers: target.tracers,
        front: target.front,
        until: None,
    };
    crate::predict::predict(&request, runner, quiet)
}

/// The packing of each (seed, target): read from `packing_dir` or `<out>/packings`, else filled.
pub(crate) fn prepare_packings(p: &Prepared, out: &Path, progress: &Progress) -> Result<Packings> {
    let cfg = &p.config;
    if let Some(dir) = cfg.packing_dir.as_ref().filter(|d| !d.is_dir()) {
        return Err(Error::config(
            "packing_dir",
            format!("{}: no such folder", dir.display()),
        ));
    }
    let mut all = Vec::new();
    let dirs: Vec<PathBuf> = cfg
        .packing_dir
        .iter()
        .cloned()
        .chain([out.join("packings")])
        .collect();
    for &seed in &cfg.packing_seeds {
        let mut row = Vec::new();
        for t in &cfg.targets {
            // filled with the scene's own friction, as `flumecal fill` does (the bundled
            // packings too): without friction the pour bounces over the reservoir's walls
            let scene = scene_for(cfg, t.angle, cfg.scene.pairs.friction());
            let name = packing::file_name(t.angle, seed);
            let found = dirs.iter().map(|d| d.join(&name)).find(|f| f.exists());
            let packing = match found {
                Some(f) => {
                    let packing = packing::read(&f, &scene)?;
                    packing.check_count(&f, &scene)?;
                    packing
                }
                None => {
                    progress.bar.set_message(format!("filling packing {name}"));
                    let (pk, record) = packing::fill(&scene, seed, progress.quiet)?;
                    packing::write(&out.join("packings").join(&name), &pk, Some(&record))?;
                    pk
                }
            };
            let key = crate::simulate::fingerprint(&(&packing.centres, &packing.diameters));
            row.push((Arc::new(packing), key));
        }
        all.push(row);
    }
    Ok(all)
}

/// The configuration's scene at `angle` (degrees) with `friction`.
fn scene_for(
    cfg: &CalibrationConfig,
    angle: f64,
    friction: impl Into<crate::contact::Friction>,
) -> crate::flume::Scene {
    let mut s = cfg.scene.clone();
    s.angle = angle;
    s.pairs.set_friction(friction);
    s
}

impl Evaluator for Calibration<'_> {
    fn bounds(&self) -> [[f64; 2]; 3] {
        self.prepared.config.bounds.as_array()
    }

    fn budget_left(&self) -> usize {
        self.evaluations_left()
    }

    fn batch_size(&self) -> usize {
        match self.prepared.config.search.batch_size {
            0 => self.runner.slots(),
            n => n,
        }
    }

    fn evaluate(
        &mut self,
        points: &[[f64; 3]],
        stage: Stage,
        stop_above: f64,
    ) -> Result<Vec<Trial>> {
        let n = points.len().min(self.evaluations_left());
        Ok(self
            .evaluate_on(&points[..n], 0, stop_above, stage)?
            .iter()
            .map(Evaluation::trial)
            .collect())
    }

    fn trials(&self) -> Vec<Trial> {
        self.evaluations
            .iter()
            .filter(|e| e.stage != Stage::Repeat)
            .map(Evaluation::trial)
            .collect()
    }
}

impl Evaluation {
    /// As a strategy sees it.
    pub fn trial(&self) -> Trial {
        Trial {
            friction: self.friction.into(),
            objective: self.objective,
            stopped_early: self.stopped_early,
            failed: self.failed,
        }
    }
}

/// A short label of a friction set.
fn label(f: [f64; 3]) -> String {
    format!("f_ss={:.4} f_sb={:.4} f_sw={:.4}", f[0], f[1], f[2])
}

impl Calibration<'_> {
    /// Evaluations left to the search or the refinement: the budget less the repeats on the
    /// other packing seeds (reserved for the best, also for a best the refinement finds after
    /// the search's best was repeated) and what is held back.
    fn evaluations_left(&self) -> usize {
        let cfg = &self.prepared.config;
        let reserved = (self.groups() - 1).saturating_add(self.held_back);
        cfg.search
            .max_evaluations
            .saturating_sub(reserved.saturating_add(self.evaluations.len()))
    }

    /// Best complete evaluation on the common packing.
    fn best(&self) -> Option<&Evaluation> {
        self.evaluations
            .iter()
            .filter(|e| e.stage != Stage::Repeat && !e.stopped_early && !e.failed)
            .min_by(|a, b| {
                a.objective
                    .total_cmp(&b.objective)
                    .then(a.index.cmp(&b.index))
            })
    }

    /// Packing groups: `packing_seeds` in consecutive groups of `search.ensemble`; the first
    /// is every candidate's, the others repeat the best.
    fn groups(&self) -> usize {
        let cfg = &self.prepared.config;
        cfg.packing_seeds.len() / cfg.search.ensemble
    }

    /// The seed indices of packing group `group`.
    fn members(&self, group: usize) -> std::ops::Range<usize> {
        let k = self.prepared.config.search.ensemble;
        group * k..(group + 1) * k
    }

    /// Evaluates friction sets on packing group `group`, stopping runs whose objective
    /// exceeds `stop_above` (with one packing per group: an ensemble's mean cannot be
    /// bounded by its runs' partial sums).
    fn evaluate_on(
        &mut self,
        frictions: &[[f64; 3]],
        group: usize,
        stop_above: f64,
        stage: Stage,
    ) -> Result<Vec<Evaluation>> {
        if self.listener.cancelled() {
            return Err(Error::Interrupted);
        }
        let seed = self.prepared.config.packing_seeds[self.members(group).start];
        // a point Nelder-Mead revisits is answered by its earlier record, not counted again
        if let [f] = frictions {
            if let Some(e) = self
                .evaluations
                .iter()
                .find(|e| e.friction.0 == *f && e.seed == seed && !e.stopped_early)
            {
                return Ok(vec![e.clone()]);
            }
        }
        let cfg = &self.prepared.config;
        let early = cfg.search.early_stopping && cfg.search.ensemble == 1;
        let mut jobs = Vec::new();
        let mut labels = Vec::new();
        for f in frictions {
            for (t, target) in cfg.targets.iter().enumerate() {
                let n = self.prepared.curves[t].times.len() as f64;
                for k in self.members(group) {
                    jobs.push(self.job(
                        *f,
                        k,
                        t,
                        if early { stop_above * n } else { f64::INFINITY },
                    ));
                    labels.push(format!(
                        "{} at {} deg, seed {}",
                        label(*f),
                        target.angle,
                        cfg.packing_seeds[k]
                    ));
                }
            }
        }
        // a transient failure is not the candidate's fault: stop and say so
        let results = stored_or_run(
            &jobs,
            &labels,
            (&self.store, self.runner),
            &self.progress,
            false,
            "evaluation",
        )?;
        let n_targets = cfg.targets.len();
        let ensemble = cfg.search.ensemble;
        let penalty = cfg.search.failure_penalty;
        let mut out = Vec::new();
        for (fi, f) in frictions.iter().enumerate() {
            let mut e = Evaluation {
                index: self.evaluations.len() + 1,
                stage,
                friction: (*f).into(),
                seed,
                objective: 0.0,
                per_target: Vec::new(),
                per_observable: Vec::new(),
                failed: false,
                stopped_early: false,
                reused: true,
                wall_seconds: 0.0,
                steps: 0,
                errors: Vec::new(),
            };
            for t in 0..n_targets {
                let first = (fi * n_targets + t) * ensemble;
                let members: Vec<&(RunResult, bool)> =
                    results[first..first + ensemble].iter().collect();
                let failed = members.iter().any(|(r, _)| r.failed.is_some());
                let (ms, per_observable) = match members.as_slice() {
                    _ if failed => (penalty, [penalty; 4]),
                    [(r, _)] => (
                        r.partial_sse / self.prepared.curves[t].times.len() as f64,
                        self.mean_squares(t, r),
                    ),
                    _ => {
                        let runs: Vec<&RunResult> = members.iter().map(|m| &m.0).collect();
                        let mean = ensemble_mean(&runs);
                        (self.objective_of(t, &mean), self.mean_squares(t, &mean))
                    }
                };
                e.per_target.push(ms);
                e.per_observable.push(per_observable);
                e.failed |= failed;
                for (r, reused) in members {
                    e.stopped_early |= r.stopped_early;
                    e.reused &= *reused;
                    e.wall_seconds += r.wall_seconds;
                    e.steps += r.steps;
                    if let Some(m) = &r.failed {
                        e.errors.push(m.clone());
                    }
                    if r.complete {
                        self.steps_per_target[t] = self.steps_per_target[t].max(r.steps);
                    }
                }
            }
            e.objective = e.per_target.iter().sum();
            self.progress.bar.inc(1);
            self.evaluations.push(e.clone());
            self.listener.evaluation(&e, self.best());
            out.push(e);
        }
        if self.listener.cancelled() {
            return Err(Error::Interrupted);
        }
        if let Some(b) = self.best() {
            self.progress.bar.set_message(format!(
                "best RMS {:.4} at {}",
                b.objective.sqrt(),
                label(b.friction.0)
            ));
        }
        Ok(out)
    }

    /// Runs the configured strategy; the Bayesian search's record for the report.
    fn search(&mut self) -> Result<Option<SearchLog>> {
        let s = self.prepared.config.search.clone();
        match s.strategy {
            StrategyKind::GridNm => {
                GridThenNelderMead {
                    grid: strategy::grid::GridScreening {
                        levels: s.grid_levels,
                        early_stopping: s.early_stopping,
                    },
                    refinement: strategy::nelder_mead::NelderMeadRefinement {
                        starts: s.nelder_mead_starts,
                        iterations: s.nelder_mead_iterations,
                        tolerance: s.nelder_mead_tolerance,
                    },
                }
                .run(self)?;
                Ok(None)
            }
            StrategyKind::Bayes => {
                let mut bayes = strategy::bayes::BayesianSearch {
                    initial_points: s.initial_points,
                    seed: s.seed,
                    ei_tolerance: s.ei_tolerance,
                    ..Default::default()
                };
                bayes.run(self)?;
                Ok(Some(SearchLog {
                    batches: bayes.log,
                    stopped_by: bayes.stopped_by,
                }))
            }
        }
    }

    /// The best on every other packing seed.
    fn repeat_best(&mut self) -> Result<NoiseFloor> {
        let best = self.best().cloned().ok_or_else(|| Error::Numerical {
            time: 0.0,
            sphere: None,
            what: "every candidate failed".into(),
            advice: "check the scene (time step, contact constants) with `flumecal simulate` on one candidate".into(),
        })?;
        let cfg = &self.prepared.config;
        // the first seed of each group
        let seeds: Vec<u64> = cfg
            .packing_seeds
            .iter()
            .step_by(cfg.search.ensemble)
            .copied()
            .collect();
        let mut objectives = vec![best.objective];
        for g in 1..self.groups() {
            let e = self.evaluate_on(&[best.friction.0], g, f64::INFINITY, Stage::Repeat)?;
            objectives.push(e[0].objective);
        }
        let n = objectives.len() as f64;
        let mean = objectives.iter().sum::<f64>() / n;
        let std = if objectives.len() > 1 {
            (objectives.iter().map(|o| (o - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        let spread = objectives.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - objectives.iter().copied().fold(f64::INFINITY, f64::min);
        Ok(NoiseFloor {
            seeds,
            objectives,
            mean,
            std,
            spread,
        })
    }

    /// The job of friction `f` on packing seed index `k` for target `t`.
    fn job(&self, f: [f64; 3], k: usize, t: usize, stop_above: f64) -> Job {
        job_of(&self.prepared, &self.packings, f, (k, t), stop_above)
    }

    /// Mean squares of target `t`'s observables in run `r` ([area, profiles, tracers,
    /// front], own units squared; 0 where absent).
    fn mean_squares(&self, t: usize, r: &RunResult) -> [f64; 4] {
        let obs = &self.prepared.observations[t];
        let curve = &self.prepared.curves[t];
        let area: f64 = r
            .simulated
            .iter()
            .zip(&curve.ratios)
            .map(|(s, m)| (s - m).powi(2))
            .sum();
        let mut out = [area / curve.times.len() as f64, 0.0, 0.0, 0.0];
        for (i, k) in Observable::EXTRA.into_iter().enumerate() {
            let n = obs.measured(k).len();
            if n > 0 {
                out[i + 1] = obs.sse(k, r.observed.of(k)) / n as f64;
            }
        }
        out
    }

    /// The complete run of friction `f` on packing seed index `k` for target `t`, when one
    /// is stored.
    fn stored_run(&self, f: [f64; 3], k: usize, t: usize) -> Option<RunResult> {
        let job = self.job(f, k, t, f64::INFINITY);
        self.store.get(&job.key()).filter(|r| r.complete)
    }

    /// What packing group `g` gave for friction `f` and target `t`: its one run, or the mean
    /// of its ensemble, when every run is stored complete.
    fn stored_group(&self, f: [f64; 3], g: usize, t: usize) -> Option<RunResult> {
        let runs: Vec<RunResult> = self
            .members(g)
            .map(|k| self.stored_run(f, k, t))
            .collect::<Option<_>>()?;
        match runs.as_slice() {
            [one] => Some(one.clone()),
            _ => Some(ensemble_mean(&runs.iter().collect::<Vec<_>>())),
        }
    }

    /// The objective of target `t` (A/A0 mean-square units) for a run's simulated values.
    fn objective_of(&self, t: usize, r: &RunResult) -> f64 {
        let job = self.job([0.0; 3], 0, t, f64::INFINITY);
        job.weighted_sse(&r.simulated, &r.observed) / job.times.len() as f64
    }

    /// The simulated values of observable `kind` of friction `f` on packing seed index `k`
    /// for target `t` (A/A0 at the curve's times for [`Observable::Area`]), when a complete
    /// run of it is stored.
    fn stored_values(&self, f: [f64; 3], k: usize, t: usize, kind: Observable) -> Option<Vec<f64>> {
        values_of(&self.stored_run(f, k, t)?, kind)
    }

    /// The noise model of each target's observables, with the target's index and the
    /// observable's slot in [area, profiles, tracers, front]: measurement sigma, packing
    /// sigma pooled over the friction sets run on several packings, the best fit's residuals.
    fn noise_models(&self, best: &Evaluation) -> Option<NoiseModels> {
        let cfg = &self.prepared.config;
        let ensemble = cfg.search.ensemble;
        // friction sets run on several packings: the repeats of the best, and with an
        // ensemble every candidate
        let mut repeated: Vec<[f64; 3]> = Vec::new();
        for e in self
            .evaluations
            .iter()
            .filter(|e| !e.failed && !e.stopped_early && (e.stage == Stage::Repeat || ensemble > 1))
        {
            if !repeated.contains(&e.friction.0) {
                repeated.push(e.friction.0);
            }
        }
        let mut models = Vec::new();
        for (t, (target, curve)) in cfg.targets.iter().zip(&self.prepared.curves).enumerate() {
            let obs = &self.prepared.observations[t];
            let best_run = self.stored_group(best.friction.0, 0, t)?;
            for (slot, kind) in objective::ALL.into_iter().enumerate() {
                let measured: Vec<f64> = match kind {
                    Observable::Area => curve.ratios.clone(),
                    _ => obs.measured(kind).iter().map(|m| m.1).collect(),
                };
                if measured.is_empty() {
                    continue;
                }
                let mut pooled = 0.0;
                let mut count = 0;
                let mut repeats: Vec<Vec<Vec<f64>>> = Vec::new();
                for &f in &repeated {
                    let runs: Vec<Vec<f64>> = (0..cfg.packing_seeds.len())
                        .filter_map(|k| self.stored_values(f, k, t, kind))
                        .filter(|v| v.len() == measured.len())
                        .collect();
                    if runs.len() < 2 {
                        continue;
                    }
                    let m = runs.len() as f64;
                    let points = measured.len();
                    let variance: f64 = (0..points)
                        .map(|i| {
                            let mean = runs.iter().map(|c| c[i]).sum::<f64>() / m;
                            runs.iter().map(|c| (c[i] - mean).powi(2)).sum::<f64>() / (m - 1.0)
                        })
                        .sum::<f64>()
                        / points as f64;
                    pooled += variance;
                    count += 1;
                    repeats.push(runs);
                }
                // every pair of packings of every repeated friction set
                let pairs: Vec<(&[f64], &[f64])> = repeats
                    .iter()
                    .flat_map(|runs| {
                        (0..runs.len()).flat_map(move |a| {
                            (a + 1..runs.len()).map(move |b| (&runs[a][..], &runs[b][..]))
                        })
                    })
                    .collect();
                let packing_sigma = if count > 0 {
                    (pooled / count as f64).sqrt()
                } else {
                    0.0
                };
                let residuals: Vec<f64> = match kind {
                    Observable::Area => best_run
                        .simulated
                        .iter()
                        .zip(&curve.ratios)
                        .map(|(s, m)| s - m)
                        .collect(),
                    _ => obs.residuals(kind, best_run.observed.of(kind)),
                };
                let mut model = posterior::NoiseModel::new(
                    target.angle,
                    // the file's own sigma column, else the configured one
                    self.prepared.sigmas[t][slot],
                    (packing_sigma, count),
                    ensemble,
                    &residuals,
                )
                .with_common_mode(posterior::common_mode_points(&pairs))
                .with_lab_scatter(self.prepared.scatter[t][slot], ensemble);
                model.observable = kind;
                models.push((t, slot, model));
            }
        }
        Some(models)
    }

    /// The surrogate of ln(1 + misfit) fitted to every finished evaluation (the repeats on
    /// other packings too: their scatter is part of the noise the surrogate fits), with the
    /// noise models that define the misfit. `None` with fewer than d + 2 finished
    /// evaluations.
    fn misfit_surrogate(&self, best: &Evaluation) -> Option<(gp::Gp, NoiseModels)> {
        let bounds = self.prepared.config.bounds.as_array();
        let free = posterior::free_axes(bounds);
        let models = self.noise_models(best)?;
        let trials: Vec<Trial> = self
            .evaluations
            .iter()
            .filter(|e| !e.stopped_early)
            .map(|e| Trial {
                friction: e.friction.0,
                // 1 + M: the surrogate models ln(1 + M) (see `posterior`)
                objective: 1.0
                    + models
                        .iter()
                        .map(|(t, slot, m)| {
                            // 0.4.0 evaluations held per_target alone (A/A0)
                            let ms = e
                                .per_observable
                                .get(*t)
                                .map_or(e.per_target[*t], |o| o[*slot]);
                            m.misfit(ms)
                        })
                        .sum::<f64>(),
                stopped_early: false,
                failed: e.failed,
            })
            .collect();
        if free.is_empty() || trials.iter().filter(|t| !t.failed).count() < free.len() + 2 {
            return None;
        }
        let (xs, ys) = strategy::bayes::surrogate_data(&trials, bounds);
        Some((gp::Gp::fit(xs, &ys), models))
    }

    /// The posterior on the misfit's surrogate ([`Self::misfit_surrogate`]). `None` with
    /// fewer than d + 2 finished evaluations.
    fn posterior(
        &self,
        best: &Evaluation,
    ) -> Option<(posterior::Posterior, posterior::WeightedSample)> {
        let cfg = &self.prepared.config;
        let bounds = cfg.bounds.as_array();
        let (gp, models) = self.misfit_surrogate(best)?;
        let settings = &cfg.posterior;
        let (mut p, sample) =
            posterior::on_surrogate(&gp, bounds, settings.samples, settings.level);
        let mut note = format!(
            "uniform prior on the bounds; likelihood of the residuals of every observable with the noise per target and observable in `noise`, evaluated on a Gaussian-process surrogate of the misfit fitted to {} finished evaluations (its uncertainty integrated)",
            gp.len()
        );
        let models: Vec<posterior::NoiseModel> = models.into_iter().map(|m| m.2).collect();
        if models.iter().any(|m| m.packing_repeats == 0) {
            note += "; no friction set was run on a second packing, so the packing noise is unknown: add packing seeds";
        }
        if models.iter().any(|m| m.best_rms > m.predicted_sigma) {
            note += "; the best fit misses by more than the noise explains, so sigma was scaled up to its RMS (a model error or an underestimated noise)";
        }
        if surrogate_bound(&p) {
            note += &format!(
                "; {} (see relative_widths_on_mean)",
                unexplored_hint(cfg.refinement_evaluations() > 0)
            );
        }
        if p.effective_samples < 100.0 {
            note += &format!(
                "; only {:.0} effective samples: raise posterior.samples",
                p.effective_samples
            );
        }
        p.noise = models;
        p.note = note;
        Some((p, sample))
    }
}

/// The job of friction `f` on packing seed index `k` for target `t` (`(k, t)`) of a
/// prepared configuration, stopped once its running sum exceeds `stop_above`.
pub(crate) fn job_of(
    p: &Prepared,
    packings: &Packings,
    f: [f64; 3],
    (k, t): (usize, usize),
    stop_above: f64,
) -> Job {
    let cfg = &p.config;
    let curve = &p.curves[t];
    let (packing, key) = &packings[k][t];
    let observations = p.observations[t].clone();
    Job {
        scene: scene_for(cfg, cfg.targets[t].angle, f),
        packing: packing.clone(),
        packing_key: key.clone(),
        times: curve.times.clone(),
        measured: curve.ratios.clone(),
        stop_above,
        weights: objective::weights(curve.times.len(), p.sigmas[t], &observations),
        observations,
    }
}

/// The simulated values of `kind` in run `r` (A/A0 for [`Observable::Area`]); `None` when
/// some value is missing.
pub(crate) fn values_of(r: &RunResult, kind: Observable) -> Option<Vec<f64>> {
    match kind {
        Observable::Area => Some(r.simulated.clone()),
        _ => r.observed.of(kind).iter().copied().collect(),
    }
}

/// The mean of complete runs' simulated values, value by value, as one run.
fn ensemble_mean(runs: &[&RunResult]) -> RunResult {
    let m = runs.len() as f64;
    let mean = |pick: &dyn Fn(&RunResult) -> &[f64]| -> Vec<f64> {
        let n = runs.iter().map(|r| pick(r).len()).min().unwrap_or(0);
        (0..n)
            .map(|i| runs.iter().map(|r| pick(r)[i]).sum::<f64>() / m)
            .collect()
    };
    let mean_opt = |pick: &dyn Fn(&RunResult) -> &[Option<f64>]| -> Vec<Option<f64>> {
        let n = runs.iter().map(|r| pick(r).len()).min().unwrap_or(0);
        (0..n)
            .map(|i| {
                let v: Option<Vec<f64>> = runs.iter().map(|r| pick(r)[i]).collect();
                v.map(|v| v.iter().sum::<f64>() / m)
            })
            .collect()
    };
    let first = runs[0];
    RunResult {
        simulated: mean(&|r| &r.simulated),
        observed: crate::measure::observables::Simulated {
            profiles: mean_opt(&|r| &r.observed.profiles),
            tracers: mean_opt(&|r| &r.observed.tracers),
            front: mean_opt(&|r| &r.observed.front),
        },
        complete: runs.iter().all(|r| r.complete),
        wall_seconds: runs.iter().map(|r| r.wall_seconds).sum(),
        steps: runs.iter().map(|r| r.steps).sum(),
        ..first.clone()
    }
}
