//! Evaluations and the runner that executes them.
//!
//! A [`Job`] is one shortened DEM run: a pure function of (scene with its friction, packing,
//! sample times) identified by a hash of them, [`Job::key`]. Its [`RunResult`] is a file
//! `<out>/evaluations/<key>.json`, written atomically when the run ends, so a killed
//! calibration loses only the runs in flight and a rerun reuses every finished one.
//!
//! The search hands batches of jobs to a [`Runner`]; [`LocalPool`] runs them in parallel on
//! this machine (one DEM run per worker). A cluster back end implements the same trait.

use crate::error::{Error, Result};
use crate::flume::Scene;
use crate::io;
use crate::measure::observables::{Observations, Recorder, Simulated};
use crate::packing::Packing;
use crate::simulate::{self, AreaProbe, Flow};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// One shortened DEM run of a candidate friction set at one angle.
#[derive(Debug, Clone)]
pub struct Job {
    /// The scene (angle, friction and all).
    pub scene: Scene,
    /// The packing it starts from.
    pub packing: Arc<Packing>,
    /// Fingerprint of the packing (part of the key).
    pub packing_key: String,
    /// Times at which A/A0 is sampled: the measured times (s); the run ends at the last.
    pub times: Vec<f64>,
    /// The measured A/A0 at those times, for early stopping.
    pub measured: Vec<f64>,
    /// Stop once the running sum of squared differences exceeds this (infinity: never).
    pub stop_above: f64,
    /// The observables beyond A(t) measured along the run (empty: A(t) alone).
    pub observations: Arc<Observations>,
    /// Weight of each observable's squared residuals in the running sum, relative to those of
    /// A/A0 (profiles, tracers, front; see [`crate::calibrate::objective`]).
    pub weights: [f64; 3],
}

impl Job {
    /// The identity of the run: a hash of the flumecal version, scene, packing and sample
    /// times (the measured values are not part of it: a stored run is compared anew with
    /// the current curve).
    pub fn key(&self) -> String {
        let version = env!("CARGO_PKG_VERSION");
        if self.observations.is_empty() {
            return simulate::fingerprint(&(version, &self.scene, &self.packing_key, &self.times))
                [..24]
                .to_string();
        }
        // what the run measures, not the measured values (see Observations::plan)
        let plan = self.observations.plan();
        simulate::fingerprint(&(version, &self.scene, &self.packing_key, &self.times, &plan))[..24]
            .to_string()
    }

    /// The running sum of a run's simulated values: squared differences of A/A0 plus the
    /// weighted ones of the other observables.
    pub fn weighted_sse(&self, simulated: &[f64], observed: &Simulated) -> f64 {
        self.observations
            .add_weighted_sse(self.sse(simulated), observed, self.weights)
    }

    /// Sum of squared differences of `simulated` (a prefix of the sample times) to the
    /// measured values.
    pub fn sse(&self, simulated: &[f64]) -> f64 {
        simulated
            .iter()
            .zip(&self.measured)
            .map(|(s, m)| (s - m).powi(2))
            .sum()
    }
}

/// What a run gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// [`Job::key`].
    pub key: String,
    /// Simulated A/A0 at the job's times, as far as the run got.
    pub simulated: Vec<f64>,
    /// Simulated values of the other observables at their measured points, as far as the
    /// run got (empty for A(t) alone).
    #[serde(default, skip_serializing_if = "Simulated::is_empty")]
    pub observed: Simulated,
    /// Running sum of squared differences to the measured values (A/A0, plus the weighted
    /// other observables) over what the run got to.
    pub partial_sse: f64,
    /// True when the run reached the last time.
    pub complete: bool,
    /// True when stopped early because it could no longer win.
    pub stopped_early: bool,
    /// The failure message of a run that blew up.
    pub failed: Option<String>,
    /// Wall time (s).
    pub wall_seconds: f64,
    /// Steps simulated.
    pub steps: u64,
    /// True when the failure is not the run's own (interrupted, unreadable input): such a
    /// result is never stored, so the run is tried again.
    #[serde(default)]
    pub transient: bool,
}

impl RunResult {
    /// This stored result against `job`'s measured values (the curve may have changed since
    /// it was stored): `None` when it does not settle the job, i.e. when it is neither
    /// complete, nor failed, nor stopped early with a lower bound above the job's threshold.
    pub fn answer(mut self, job: &Job) -> Option<Self> {
        self.partial_sse = job.weighted_sse(&self.simulated, &self.observed);
        let settles = self.complete
            || self.failed.is_some()
            || (self.stopped_early && self.partial_sse > job.stop_above);
        settles.then_some(self)
    }
}

/// Runs one job (the pure function behind every evaluation).
pub fn execute(job: &Job) -> RunResult {
    let wall = Instant::now();
    let mut simulated = Vec::with_capacity(job.times.len());
    let mut recorder = Recorder::new(&job.observations);
    let mut sse = 0.0;
    let mut stopped = false;
    let mut steps = 0;
    let outcome = (|| -> Result<()> {
        let mut sim = simulate::start(&job.scene, &job.packing)?;
        let mut probe = AreaProbe::new(&job.scene, &sim);
        let events = merge_times(&job.times, recorder.events());
        let r = simulate::drive(&mut sim, &events, |sim, t| {
            let k = simulated.len();
            if job.times.get(k).is_some_and(|&a| same_time(a, t)) {
                simulated.push(probe.sample(sim).area_ratio);
            }
            if recorder.wants(t) {
                let mut frame = simulate::frame_of(sim);
                frame.time = t;
                recorder.record(t, &frame)?;
            }
            // the running sum as a stored run's is computed (`RunResult::answer`), in the same
            // order, so that a fresh run and a reused one give the same bits
            sse = job.weighted_sse(&simulated, &recorder.simulated);
            if sse > job.stop_above {
                stopped = simulated.len() < job.times.len() || !recorder.done();
                return Ok(Flow::Stop);
            }
            Ok(Flow::Continue)
        });
        steps = sim.steps;
        r.map(|_| ())
    })();
    let (failed, transient) = match outcome {
        Ok(()) => (None, false),
        Err(e @ Error::Numerical { .. }) => (Some(e.to_string()), false),
        Err(e) => (Some(e.to_string()), true),
    };
    RunResult {
        key: job.key(),
        complete: failed.is_none() && simulated.len() == job.times.len() && recorder.done(),
        stopped_early: stopped && failed.is_none(),
        simulated,
        observed: recorder.simulated,
        partial_sse: sse,
        failed,
        wall_seconds: wall.elapsed().as_secs_f64(),
        steps,
        transient,
    }
}

/// Equality of an event time with a sample time (relative 1e-9).
fn same_time(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

/// The sorted union of two sorted lists of times, equal times once.
fn merge_times(a: &[f64], b: &[f64]) -> Vec<f64> {
    if b.is_empty() {
        return a.to_vec();
    }
    let mut t: Vec<f64> = a.iter().chain(b).copied().collect();
    t.sort_by(f64::total_cmp);
    t.dedup_by(|x, y| same_time(*x, *y));
    t
}

/// Told when each job of a batch starts and ends (progress display, storing results).
pub trait RunObserver: Sync {
    /// Job `index` of the batch started.
    fn started(&self, index: usize, job: &Job);
    /// Job `index` of the batch finished with `result`.
    fn finished(&self, index: usize, job: &Job, result: &RunResult);
    /// A word on the batch as a whole (e.g. a cluster queue's state).
    fn status(&self, _message: &str) {}
}

/// Executes batches of jobs.
pub trait Runner: Sync {
    /// Runs every job (in any order, in parallel if it can) and returns their results in the
    /// jobs' order, telling `observer` as each starts and finishes.
    fn run_batch(&self, jobs: &[Job], observer: &dyn RunObserver) -> Vec<RunResult>;

    /// How many runs it executes at once (the batch width a search should use to fill it).
    fn slots(&self) -> usize {
        1
    }
}

/// A local parallel pool: one DEM run per worker thread.
#[derive(Debug)]
pub struct LocalPool {
    /// Worker threads (at least 1).
    workers: usize,
}

impl LocalPool {
    /// A pool of `workers` threads (0 = one per core); more than the machine's cores is an
    /// error (DEM runs on shared cores only slow each other down).
    pub fn new(workers: usize) -> Result<Self> {
        let workers = crate::engine::team::threads_for("search.workers (--workers)", workers)?;
        Ok(LocalPool { workers })
    }
}

impl Runner for LocalPool {
    fn slots(&self) -> usize {
        self.workers
    }

    fn run_batch(&self, jobs: &[Job], observer: &dyn RunObserver) -> Vec<RunResult> {
        use std::sync::atomic::{AtomicUsize, Ordering};
        // runs are the unit of parallelism: one thread per run at a time, each taking the
        // next job when done, and each run gets a rayon pool of its own with its share of
        // the workers (all of them for a lone Nelder-Mead evaluation), so that the parallel
        // passes of one run never wait on a thread busy with another run. Plain threads,
        // not a rayon pool: a rayon worker waiting on another pool takes further jobs
        // meanwhile, which ran more runs at once than there are workers. A run's numbers
        // do not depend on how many threads it gets.
        let threads = self.workers.min(jobs.len()).max(1);
        let per_run = (self.workers / jobs.len().max(1)).max(1);
        let next = AtomicUsize::new(0);
        let run_jobs = || {
            let mut done = Vec::new();
            loop {
                let index = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(index) else {
                    return done;
                };
                observer.started(index, job);
                let r = match rayon::ThreadPoolBuilder::new().num_threads(per_run).build() {
                    Ok(own) => own.install(|| execute(job)),
                    // no thread to spare: run on this thread, correct if slower
                    Err(_) => execute(job),
                };
                observer.finished(index, job, &r);
                done.push((index, r));
            }
        };
        let mut results: Vec<Option<RunResult>> = (0..jobs.len()).map(|_| None).collect();
        std::thread::scope(|scope| {
            let helpers: Vec<_> = (1..threads).map(|_| scope.spawn(run_jobs)).collect();
            let mut all = run_jobs();
            for h in helpers {
                match h.join() {
                    Ok(done) => all.extend(done),
                    Err(panic) => std::panic::resume_unwind(panic),
                }
            }
            for (index, r) in all {
                results[index] = Some(r);
            }
        });
        results
            .into_iter()
            .map(|r| r.expect("every job run once"))
            .collect()
    }
}

/// The folder of stored results.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
}

impl Store {
    /// The store in `<out>/evaluations`.
    pub fn open(out: &Path) -> Result<Self> {
        let dir = out.join("evaluations");
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        Ok(Store { dir })
    }

    /// The stored result of `key`, if any (an unreadable file counts as absent).
    pub fn get(&self, key: &str) -> Option<RunResult> {
        let text = std::fs::read_to_string(self.dir.join(format!("{key}.json"))).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Stores a result atomically. Transient failures (interruption, I/O) are not stored.
    pub fn put(&self, r: &RunResult) -> Result<()> {
        if r.transient {
            return Ok(());
        }
        io::write_json(&self.dir.join(format!("{}.json", r.key)), r)
    }
}
