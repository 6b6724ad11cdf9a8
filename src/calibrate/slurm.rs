//! A runner that spreads a calibration's evaluations over a Slurm cluster.
//!
//! Each batch becomes one job array (`sbatch --array=0-(n-1)`), one task per evaluation. A
//! task runs `flumecal evaluate --job <out>/jobs/<key>.json`, which executes the job exactly
//! as the local pool does and writes `<out>/evaluations/<key>.json` atomically (same key,
//! same file), so the report does not depend on the runner nor on the order in which tasks
//! finish. The output folder and the flumecal binary must be on a filesystem that the
//! compute nodes share (`evaluate` says so when it cannot read its job file).
//!
//! Faults: a task that ends without a result (failed, cancelled by `scancel`, node failure,
//! time limit) is resubmitted up to `max_retries` times and then recorded as a failed run with
//! Slurm's reason. Ctrl-C cancels the batch's arrays (`scancel`); the rerun resubmits only
//! what is missing. A failing `squeue` (lost controller) is retried, never fatal: the
//! results are files, and the runner keeps waiting for them.

use super::runner::{execute, Job, RunObserver, RunResult, Runner, Store};
use crate::error::{Error, Result};
use crate::flume::Scene;
use crate::io;
use crate::measure::observables::Observations;
use crate::packing::Packing;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Where a calibration's runs execute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RunnerKind {
    // runs in a `runner::LocalPool`; the doc lines are the CLI's help, so no links there
    /// This machine's cores, one run per worker.
    #[default]
    Local,
    // runs through `SlurmRunner`
    /// A Slurm cluster, one job array per batch.
    Slurm,
}

/// `[runner]` of a calibration config (`--runner`, `--slurm-partition`, `--slurm-args`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSettings {
    /// `"local"` or `"slurm"`.
    pub kind: RunnerKind,
    /// Partition (`sbatch --partition`); none: the cluster's default.
    pub partition: Option<String>,
    /// Further `sbatch` arguments, split on whitespace (e.g. `--time=00:30:00 --mem=1G`).
    pub args: String,
    /// Resubmissions of a task that ended without a result.
    pub max_retries: usize,
    /// Threads per task (`--cpus-per-task`).
    pub cpus_per_task: usize,
    /// Tasks of a batch that may run at once (the array's `%` limit; 0: no limit). Also the
    /// batch width the runner reports to a search that asks (`batch_size = 0`).
    pub slots: usize,
    /// Seconds between two looks at the queue.
    pub poll_seconds: f64,
}

impl Default for SlurmSettings {
    fn default() -> Self {
        SlurmSettings {
            kind: RunnerKind::Local,
            partition: None,
            args: String::new(),
            max_retries: 2,
            cpus_per_task: 1,
            slots: 0,
            poll_seconds: 0.5,
        }
    }
}

/// A job as a task reads it: everything `execute` needs, and where to store the result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobFile {
    /// flumecal version that wrote it (a task of another version refuses it).
    pub version: String,
    /// [`Job::key`].
    pub key: String,
    /// The output folder whose `evaluations/` receives the result.
    pub out: PathBuf,
    /// Scene with the candidate friction.
    pub scene: Scene,
    /// Packing centres (m).
    pub centres: Vec<[f64; 3]>,
    /// Packing diameters (m).
    pub diameters: Vec<f64>,
    /// Fingerprint of the packing.
    pub packing_key: String,
    /// Sample times (s).
    pub times: Vec<f64>,
    /// Measured A/A0 at those times.
    pub measured: Vec<f64>,
    /// Early-stopping threshold on the running sum of squares (`null`: never).
    pub stop_above: Option<f64>,
    /// The observables beyond A(t) the run measures.
    #[serde(default)]
    pub observations: Observations,
    /// Their weights in the running sum (see [`Job::weights`]).
    #[serde(default)]
    pub weights: [f64; 3],
}

impl JobFile {
    /// The job file of `job` for output folder `out`.
    pub fn new(job: &Job, out: &Path) -> Self {
        JobFile {
            version: env!("CARGO_PKG_VERSION").to_string(),
            key: job.key(),
            out: out.to_path_buf(),
            scene: job.scene.clone(),
            centres: job.packing.centres.clone(),
            diameters: job.packing.diameters.clone(),
            packing_key: job.packing_key.clone(),
            times: job.times.clone(),
            measured: job.measured.clone(),
            stop_above: job.stop_above.is_finite().then_some(job.stop_above),
            observations: (*job.observations).clone(),
            weights: job.weights,
        }
    }

    /// The job it describes.
    pub fn job(&self) -> Job {
        Job {
            scene: self.scene.clone(),
            packing: Arc::new(Packing {
                centres: self.centres.clone(),
                diameters: self.diameters.clone(),
                lines: Vec::new(),
            }),
            packing_key: self.packing_key.clone(),
            times: self.times.clone(),
            measured: self.measured.clone(),
            stop_above: self.stop_above.unwrap_or(f64::INFINITY),
            observations: Arc::new(self.observations.clone()),
            weights: self.weights,
        }
    }
}

/// `flumecal evaluate --job FILE`: runs one job file and stores its result where the
/// calibration looks for it. Returns the result.
pub fn evaluate_job_file(path: &Path) -> Result<RunResult> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(
            e.kind(),
            format!("{e}: cannot read the job file; the calibration's output folder must be on a filesystem that this node shares with the one running `calibrate`"),
        ),
    })?;
    let file: JobFile = serde_json::from_str(&text)
        .map_err(|e| Error::input(path, e.line(), "job", e.to_string()))?;
    if file.version != env!("CARGO_PKG_VERSION") {
        return Err(Error::input(
            path,
            0,
            "version",
            format!(
                "written by flumecal {}, this is {}: the nodes must run the same binary",
                file.version,
                env!("CARGO_PKG_VERSION")
            ),
        ));
    }
    let job = file.job();
    if job.key() != file.key {
        return Err(Error::input(
            path,
            0,
            "key",
            "does not match the job's contents (the file was edited or damaged)",
        ));
    }
    let result = execute(&job);
    if result.transient {
        return Err(Error::config("evaluate", result.failed.unwrap_or_default()));
    }
    Store::open(&file.out)?.put(&result)?;
    Ok(result)
}

/// The Slurm runner of one calibration output folder.
#[derive(Debug)]
pub struct SlurmRunner {
    out: PathBuf,
    binary: PathBuf,
    settings: SlurmSettings,
    resubmitted: AtomicUsize,
    batches: AtomicUsize,
}

/// State of one task as `squeue` reports it.
#[derive(Debug, Clone, PartialEq)]
struct Queued {
    state: String,
    reason: String,
}

impl SlurmRunner {
    /// A runner writing job files into `<out>/jobs` and submitting `binary evaluate` tasks.
    /// Checks that `sbatch` and `squeue` answer.
    pub fn new(out: &Path, binary: &Path, settings: SlurmSettings) -> Result<Self> {
        let out = std::path::absolute(out).map_err(|e| Error::io(out, e))?;
        let binary = std::path::absolute(binary).map_err(|e| Error::io(binary, e))?;
        std::fs::create_dir_all(out.join("jobs/logs")).map_err(|e| Error::io(&out, e))?;
        let probe = Command::new("squeue").args(["-h", "-o", "%i"]).output();
        match probe {
            Ok(o) if o.status.success() => {}
            Ok(o) => {
                return Err(Error::config(
                    "runner",
                    format!(
                        "squeue cannot reach the Slurm controller: {} (is SLURM_CONF set? for a local test cluster: scripts/slurm-local.sh start)",
                        String::from_utf8_lossy(&o.stderr).trim()
                    ),
                ))
            }
            Err(e) => {
                return Err(Error::config(
                    "runner",
                    format!("cannot run squeue ({e}): is Slurm installed on this machine?"),
                ))
            }
        }
        Ok(SlurmRunner {
            out,
            binary,
            settings,
            resubmitted: AtomicUsize::new(0),
            batches: AtomicUsize::new(0),
        })
    }

    /// Tasks resubmitted so far (after a failure, cancellation or node loss).
    pub fn resubmitted(&self) -> usize {
        self.resubmitted.load(Ordering::SeqCst)
    }

    /// Submits an array over `keys` (job files in `<out>/jobs`); returns the array's job id.
    fn submit(&self, keys: &[String]) -> Result<String> {
        let n = self.batches.fetch_add(1, Ordering::SeqCst);
        let jobs = self.out.join("jobs");
        let list = jobs.join(format!("array-{}-{n}.txt", std::process::id()));
        let text: String = keys
            .iter()
            .map(|k| format!("{}\n", jobs.join(format!("{k}.json")).display()))
            .collect();
        io::write_atomic(&list, text.as_bytes())?;
        let script = format!(
            "#!/bin/sh\n# one flumecal evaluation per array task\nJOB=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" '{}')\nexport RAYON_NUM_THREADS=${{SLURM_CPUS_PER_TASK:-1}}\nexec '{}' evaluate --job \"$JOB\"\n",
            list.display(),
            self.binary.display()
        );
        let script_path = jobs.join(format!("array-{}-{n}.sh", std::process::id()));
        io::write_atomic(&script_path, script.as_bytes())?;
        let mut array = format!("0-{}", keys.len() - 1);
        if self.settings.slots > 0 {
            array += &format!("%{}", self.settings.slots);
        }
        let mut cmd = Command::new("sbatch");
        cmd.arg("--parsable")
            .arg(format!("--array={array}"))
            .arg("--job-name=flumecal")
            .arg(format!("--cpus-per-task={}", self.settings.cpus_per_task))
            .arg(format!("--output={}/logs/%A_%a.out", jobs.display()))
            .arg(format!("--chdir={}", self.out.display()));
        if let Some(p) = &self.settings.partition {
            cmd.arg(format!("--partition={p}"));
        }
        cmd.args(self.settings.args.split_whitespace())
            .arg(&script_path);
        // a lost controller: a few tries before giving up
        let mut last = String::new();
        for attempt in 0..5 {
            match cmd.output() {
                Ok(o) if o.status.success() => {
                    let id = String::from_utf8_lossy(&o.stdout).trim().to_string();
                    let id = id.split(';').next().unwrap_or_default().to_string();
                    if !id.is_empty() {
                        return Ok(id);
                    }
                    last = "sbatch printed no job id".into();
                }
                Ok(o) => last = String::from_utf8_lossy(&o.stderr).trim().to_string(),
                Err(e) => last = e.to_string(),
            }
            std::thread::sleep(Duration::from_secs(1 << attempt));
        }
        Err(Error::config("runner", format!("sbatch failed: {last}")))
    }

    /// The tasks of array `id` still in the queue, by task index; `None` when squeue fails.
    fn queue(&self, id: &str) -> Option<HashMap<usize, Queued>> {
        let o = Command::new("squeue")
            .args(["-h", "-r", "-j", id, "-o", "%i|%T|%r"])
            .output()
            .ok()?;
        if !o.status.success() {
            // squeue fails for a job id the controller has already forgotten: empty queue
            let err = String::from_utf8_lossy(&o.stderr);
            return err.contains("Invalid job id").then(HashMap::new);
        }
        let mut tasks = HashMap::new();
        for line in String::from_utf8_lossy(&o.stdout).lines() {
            let mut parts = line.split('|');
            let (Some(jid), Some(state), reason) = (parts.next(), parts.next(), parts.next())
            else {
                continue;
            };
            let Some(index) = jid.rsplit('_').next().and_then(|t| t.parse::<usize>().ok()) else {
                continue;
            };
            tasks.insert(
                index,
                Queued {
                    state: state.to_string(),
                    reason: reason.unwrap_or_default().to_string(),
                },
            );
        }
        Some(tasks)
    }

    /// Slurm's word on a task that left the queue without a result.
    fn reason(&self, id: &str, index: usize) -> String {
        let task = format!("{id}_{index}");
        let state = Command::new("scontrol")
            .args(["show", "job", &task])
            .output()
            .ok()
            .map(|o| String::from_utf8_lossy(&o.stdout).to_string())
            .and_then(|t| {
                let field = |name: &str| {
                    t.split_whitespace()
                        .find_map(|w| w.strip_prefix(name).map(str::to_string))
                };
                let state = field("JobState=")?;
                Some(match field("Reason=") {
                    Some(r) if r != "None" => format!("{state} ({r})"),
                    _ => state,
                })
            });
        let log = self.out.join(format!("jobs/logs/{id}_{index}.out"));
        let tail = std::fs::read_to_string(&log).ok().and_then(|t| {
            t.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(str::to_string)
        });
        match (state, tail) {
            (Some(s), Some(t)) => format!("task {task} ended {s}: {t}"),
            (Some(s), None) => format!("task {task} ended {s}"),
            (None, Some(t)) => format!("task {task} left the queue without a result: {t}"),
            (None, None) => format!("task {task} left the queue without a result"),
        }
    }

    fn cancel(&self, ids: &[String]) {
        if !ids.is_empty() {
            let _ = Command::new("scancel").args(ids).output();
        }
    }
}

/// One job of a batch as the runner tracks it.
struct Tracked {
    key: String,
    array: String,
    task: usize,
    attempts: usize,
    started: bool,
    result: Option<RunResult>,
}

impl Runner for SlurmRunner {
    fn slots(&self) -> usize {
        if self.settings.slots > 0 {
            self.settings.slots
        } else {
            // the node count times their cores is unknown here: ask sinfo for the CPUs
            Command::new("sinfo")
                .args(["-h", "-o", "%C"])
                .output()
                .ok()
                .and_then(|o| {
                    // allocated/idle/other/total
                    String::from_utf8_lossy(&o.stdout)
                        .trim()
                        .rsplit('/')
                        .next()
                        .and_then(|t| t.parse::<usize>().ok())
                })
                .map_or(1, |cpus| (cpus / self.settings.cpus_per_task.max(1)).max(1))
        }
    }

    fn run_batch(&self, jobs: &[Job], observer: &dyn RunObserver) -> Vec<RunResult> {
        let store = match Store::open(&self.out) {
            Ok(s) => s,
            Err(e) => return jobs.iter().map(|j| transient(j, e.to_string())).collect(),
        };
        let mut tracked: Vec<Tracked> = Vec::with_capacity(jobs.len());
        for job in jobs {
            let key = job.key();
            let path = self.out.join(format!("jobs/{key}.json"));
            if let Err(e) = io::write_json(&path, &JobFile::new(job, &self.out)) {
                return jobs.iter().map(|j| transient(j, e.to_string())).collect();
            }
            // a stored result settles the job only if `RunResult::answer` says so (a stale
            // stopped-early one of a lower threshold does not)
            tracked.push(Tracked {
                key,
                array: String::new(),
                task: 0,
                attempts: 0,
                started: false,
                result: None,
            });
        }
        let mut arrays: Vec<String> = Vec::new();
        let submit = |indices: &[usize],
                      tracked: &mut Vec<Tracked>,
                      arrays: &mut Vec<String>|
         -> Result<()> {
            let keys: Vec<String> = indices.iter().map(|&i| tracked[i].key.clone()).collect();
            let id = self.submit(&keys)?;
            for (task, &i) in indices.iter().enumerate() {
                tracked[i].array = id.clone();
                tracked[i].task = task;
                tracked[i].attempts += 1;
            }
            arrays.push(id);
            Ok(())
        };
        let all: Vec<usize> = (0..jobs.len()).collect();
        if let Err(e) = submit(&all, &mut tracked, &mut arrays) {
            return jobs.iter().map(|j| transient(j, e.to_string())).collect();
        }
        let poll = Duration::from_secs_f64(self.settings.poll_seconds.max(0.05));
        let mut last_status = Instant::now() - Duration::from_secs(60);
        // a task missing from the queue is only judged once it stays missing for a while
        // (a result file is written just before the task ends)
        let mut missing_since: HashMap<usize, Instant> = HashMap::new();
        loop {
            if io::interrupted() {
                self.cancel(&arrays);
                return (0..jobs.len())
                    .map(|i| {
                        tracked[i]
                            .result
                            .clone()
                            .unwrap_or_else(|| transient(&jobs[i], "interrupted".into()))
                    })
                    .collect();
            }
            // results first: they are what counts
            for (i, t) in tracked.iter_mut().enumerate() {
                if t.result.is_none() {
                    if let Some(r) = store.get(&t.key).and_then(|r| r.answer(&jobs[i])) {
                        if !t.started {
                            observer.started(i, &jobs[i]);
                        }
                        observer.finished(i, &jobs[i], &r);
                        t.result = Some(r);
                    }
                }
            }
            let open: Vec<usize> = (0..jobs.len())
                .filter(|&i| tracked[i].result.is_none())
                .collect();
            if open.is_empty() {
                break;
            }
            let mut queues: HashMap<String, Option<HashMap<usize, Queued>>> = HashMap::new();
            for &i in &open {
                let array = tracked[i].array.clone();
                queues
                    .entry(array.clone())
                    .or_insert_with(|| self.queue(&array));
            }
            let mut retry = Vec::new();
            let mut pending = 0;
            let mut running = 0;
            let mut waiting_for = String::new();
            for &i in &open {
                let Some(Some(queue)) = queues.get(&tracked[i].array) else {
                    continue; // squeue failed: the controller is away, wait
                };
                match queue.get(&tracked[i].task) {
                    Some(q) => {
                        missing_since.remove(&i);
                        if q.state == "RUNNING" && !tracked[i].started {
                            tracked[i].started = true;
                            observer.started(i, &jobs[i]);
                        }
                        if q.state == "PENDING" {
                            pending += 1;
                            if waiting_for.is_empty() {
                                waiting_for = q.reason.clone();
                            }
                        } else {
                            running += 1;
                        }
                    }
                    None => {
                        let since = *missing_since.entry(i).or_insert_with(Instant::now);
                        if since.elapsed() < Duration::from_secs(2) {
                            continue;
                        }
                        missing_since.remove(&i);
                        // a last look for the result, then a verdict
                        if let Some(r) = store.get(&tracked[i].key).and_then(|r| r.answer(&jobs[i]))
                        {
                            observer.finished(i, &jobs[i], &r);
                            tracked[i].result = Some(r);
                            continue;
                        }
                        let reason = self.reason(&tracked[i].array, tracked[i].task);
                        if tracked[i].attempts <= self.settings.max_retries {
                            observer.status(&format!("resubmitting: {reason}"));
                            retry.push(i);
                        } else {
                            let r = RunResult {
                                key: tracked[i].key.clone(),
                                simulated: Vec::new(),
                                observed: Default::default(),
                                partial_sse: 0.0,
                                complete: false,
                                stopped_early: false,
                                failed: Some(format!(
                                    "slurm: {reason}, after {} attempts",
                                    tracked[i].attempts
                                )),
                                wall_seconds: 0.0,
                                steps: 0,
                                transient: false,
                            };
                            let _ = store.put(&r);
                            if !tracked[i].started {
                                observer.started(i, &jobs[i]);
                            }
                            observer.finished(i, &jobs[i], &r);
                            tracked[i].result = Some(r);
                        }
                    }
                }
            }
            if !retry.is_empty() {
                self.resubmitted.fetch_add(retry.len(), Ordering::SeqCst);
                for &i in &retry {
                    tracked[i].started = false;
                }
                if let Err(e) = submit(&retry, &mut tracked, &mut arrays) {
                    observer.status(&format!("resubmission failed, will retry: {e}"));
                    for &i in &retry {
                        tracked[i].attempts -= 1;
                    }
                }
            }
            if last_status.elapsed() > Duration::from_secs(2) {
                last_status = Instant::now();
                let unreachable = queues.values().any(Option::is_none);
                observer.status(&if unreachable {
                    "slurm controller not answering; waiting (results are files, nothing is lost)"
                        .to_string()
                } else {
                    match waiting_for.as_str() {
                        "" => format!("slurm: {running} running, {pending} pending"),
                        why => format!("slurm: {running} running, {pending} pending ({why})"),
                    }
                });
            }
            std::thread::sleep(poll);
        }
        tracked
            .into_iter()
            .map(|t| t.result.expect("every job settled"))
            .collect()
    }
}

/// A result that says the run could not be made (never stored; the calibration stops).
fn transient(job: &Job, message: String) -> RunResult {
    RunResult {
        key: job.key(),
        simulated: Vec::new(),
        observed: Default::default(),
        partial_sse: 0.0,
        complete: false,
        stopped_early: false,
        failed: Some(message),
        wall_seconds: 0.0,
        steps: 0,
        transient: true,
    }
}
