//! Forward runs: open the gate on a packing and follow the avalanche, measuring what the lab
//! measures (A(t)/A0 of the reservoir, frames for PTV and trajectories).
//!
//! [`AreaProbe`] measures one simulation; [`drive`] advances a simulation through a list of
//! event times, which both `flumecal simulate` ([`run_forward`]) and the calibration's
//! shortened runs use.

use crate::engine::Simulation;
use crate::error::{Error, Result};
use crate::flume::Scene;
use crate::io;
use crate::measure::area::{projected_area, AreaSettings};
use crate::measure::frames::{write_frame, Frame};
use crate::packing::Packing;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Default interval between A(t) samples (s).
pub const DEFAULT_SAMPLE_INTERVAL: f64 = 0.005;
/// Default PTV interval Delta_T between the two frames of a pair (s) (the paper's 2 ms).
pub const DEFAULT_PTV_INTERVAL: f64 = 0.002;

/// One sample of the reservoir's contents.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AreaSample {
    /// Time since the gate opened (s).
    pub time: f64,
    /// Projected area of the spheres in the reservoir window over its value at t = 0 (-).
    pub area_ratio: f64,
    /// Spheres whose centre is in the reservoir (x < reservoir length).
    pub in_reservoir: usize,
    /// `in_reservoir` over its value at t = 0 (-).
    pub count_ratio: f64,
    /// Front position (m), see [`crate::measure::front`].
    #[serde(default)]
    pub x_front: f64,
}

/// Measures A(t)/A0 and the count in the reservoir of a simulation.
#[derive(Debug, Clone)]
pub struct AreaProbe {
    settings: AreaSettings,
    area0: f64,
    count0: usize,
    diameters: Vec<f64>,
    gate_x: f64,
}

impl AreaProbe {
    /// A probe for the reservoir window of `scene`, normalised by the state of `sim` now.
    pub fn new(scene: &Scene, sim: &Simulation) -> Self {
        let mut probe = AreaProbe {
            settings: AreaSettings {
                x_min: 0.0,
                x_max: scene.reservoir.length,
                ..Default::default()
            },
            area0: 1.0,
            count0: 1,
            diameters: Vec::new(),
            gate_x: scene.reservoir.length,
        };
        let (area, count) = probe.raw(sim);
        probe.area0 = area.max(f64::MIN_POSITIVE);
        probe.count0 = count.max(1);
        probe
    }

    fn raw(&mut self, sim: &Simulation) -> (f64, usize) {
        let p = &sim.particles;
        self.diameters.clear();
        self.diameters.extend(p.radius.iter().map(|r| 2.0 * r));
        let area = projected_area(&p.position, &self.diameters, &self.settings);
        let count = p
            .position
            .iter()
            .filter(|c| c[0] < self.settings.x_max)
            .count();
        (area, count)
    }

    /// The sample at the current time of `sim`.
    pub fn sample(&mut self, sim: &Simulation) -> AreaSample {
        let (area, count) = self.raw(sim);
        AreaSample {
            time: sim.time,
            area_ratio: area / self.area0,
            in_reservoir: count,
            count_ratio: count as f64 / self.count0 as f64,
            x_front: crate::measure::front::front_position(
                &sim.particles.position,
                &sim.particles.radius,
                self.gate_x,
            ),
        }
    }
}

/// The simulation of `scene` starting from `packing` at rest with the gate open, t = 0.
pub fn start(scene: &Scene, packing: &Packing) -> Result<Simulation> {
    scene.validate()?;
    let mut walls = scene.walls(scene.reservoir.height);
    scene.open_gate(&mut walls);
    Simulation::new(
        packing.particles(scene.materials.sphere.density),
        walls,
        scene.contact_table(),
        scene.engine_settings(),
    )
}

/// What the caller of [`drive`] wants after an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Go on to the next event.
    Continue,
    /// Stop now.
    Stop,
}

/// Advances `sim` to each time of `events` (sorted, s) in turn and calls `on_event` there with
/// the nominal event time (the simulation is within half a step of it);
/// stops after the last event or when `on_event` says so. Returns the number of events
/// handled. Checks the Ctrl-C flag at every event.
pub fn drive(
    sim: &mut Simulation,
    events: &[f64],
    mut on_event: impl FnMut(&mut Simulation, f64) -> Result<Flow>,
) -> Result<usize> {
    let half = 0.5 * sim.settings.time_step;
    let mut done = 0;
    for &t in events {
        if t + half < sim.time {
            continue;
        }
        sim.run_until(t)?;
        done += 1;
        if on_event(sim, t)? == Flow::Stop {
            break;
        }
        if io::interrupted() {
            return Err(Error::Interrupted);
        }
    }
    Ok(done)
}

/// Times 0, dt, 2 dt, ... up to and including `until` (s).
pub fn time_grid(interval: f64, until: f64) -> Vec<f64> {
    let n = (until / interval + 1e-9).floor() as usize;
    // rounded to the picosecond so that 7 x 0.1 prints as 0.7
    (0..=n)
        .map(|k| (k as f64 * interval * 1e12).round() / 1e12)
        .collect()
}

/// What `flumecal simulate` writes and when it stops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForwardOptions {
    /// End time (s after the gate opens).
    pub until: f64,
    /// Interval between A(t) samples (s).
    pub sample_interval: f64,
    /// Times (s) at which a PTV pair of frames is written, at t - Delta_T/2 and t + Delta_T/2.
    pub ptv_times: Vec<f64>,
    /// PTV interval Delta_T (s).
    pub ptv_interval: f64,
    /// Interval of regular frames for trajectories (s); `None` writes none.
    pub frame_interval: Option<f64>,
    /// Interval of VTK snapshots (s); `None` writes none.
    pub vtk_interval: Option<f64>,
    /// Stop early when the reservoir is empty or nothing moves any more.
    pub stop_early: bool,
    /// Seconds of wall time between checkpoints.
    pub checkpoint_seconds: f64,
}

impl Default for ForwardOptions {
    fn default() -> Self {
        ForwardOptions {
            until: 1.0,
            sample_interval: DEFAULT_SAMPLE_INTERVAL,
            ptv_times: vec![0.1, 0.2, 0.3],
            ptv_interval: DEFAULT_PTV_INTERVAL,
            frame_interval: Some(0.01),
            vtk_interval: None,
            stop_early: true,
            checkpoint_seconds: 60.0,
        }
    }
}

impl ForwardOptions {
    /// Checks the times and intervals.
    pub fn validate(&self) -> Result<()> {
        let pos = |f: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(
                    f,
                    format!("{v} must be a positive number of seconds"),
                ))
            }
        };
        pos("until", self.until)?;
        pos("sample_interval", self.sample_interval)?;
        pos("ptv_interval", self.ptv_interval)?;
        if let Some(v) = self.frame_interval {
            pos("frame_interval", v)?;
        }
        if let Some(v) = self.vtk_interval {
            pos("vtk_interval", v)?;
        }
        for &t in &self.ptv_times {
            if !(t.is_finite() && t - 0.5 * self.ptv_interval >= 0.0) {
                return Err(Error::config(
                    "ptv_times",
                    format!(
                        "{t} s must be at least Delta_T/2 = {} s",
                        0.5 * self.ptv_interval
                    ),
                ));
            }
        }
        Ok(())
    }

    fn events(&self) -> Vec<f64> {
        let mut t = time_grid(self.sample_interval, self.until);
        for &p in &self.ptv_times {
            t.push(p - 0.5 * self.ptv_interval);
            t.push(p + 0.5 * self.ptv_interval);
        }
        if let Some(v) = self.frame_interval {
            t.extend(time_grid(v, self.until));
        }
        if let Some(v) = self.vtk_interval {
            t.extend(time_grid(v, self.until));
        }
        // the end itself, also off the grids
        t.push(self.until);
        t.retain(|&x| x <= self.until + 1e-12);
        t.sort_by(f64::total_cmp);
        t.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        t
    }
}

/// Why a forward run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Reached the end time.
    Until,
    /// The reservoir is empty.
    ReservoirEmpty,
    /// Nothing moves any more.
    AtRest,
    /// Numerical failure (see the error).
    Failed,
    /// Interrupted by the user; resumable.
    Interrupted,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StopReason::Until => "reached --until",
            StopReason::ReservoirEmpty => "the reservoir is empty",
            StopReason::AtRest => "nothing moves any more",
            StopReason::Failed => "numerical failure",
            StopReason::Interrupted => "interrupted (rerun to resume)",
        })
    }
}

/// `summary.json` of a forward run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    /// flumecal version.
    pub version: String,
    /// The scene, friction included.
    pub scene: Scene,
    /// The packing file.
    pub packing: PathBuf,
    /// Where the friction came from: `--friction`, a calibration report, or the scene's
    /// defaults.
    #[serde(default)]
    pub friction_source: String,
    /// Options.
    pub options: ForwardOptions,
    /// Derived contact constants per pair kind.
    pub contact: crate::contact::ContactTable,
    /// The engine's kernel: `avx2`, or `portable` (no AVX2, or `FLUMECAL_SIMD=portable`);
    /// both give the same bits.
    #[serde(default)]
    pub kernel: String,
    /// Time step (s).
    pub time_step: f64,
    /// Steps taken.
    pub steps: u64,
    /// Simulated time reached (s).
    pub simulated_time: f64,
    /// Wall time of this invocation (s).
    pub wall_seconds: f64,
    /// Particle-steps per second of wall time in this invocation.
    pub particle_steps_per_second: f64,
    /// Spheres at the start.
    pub spheres: usize,
    /// Spheres removed past the flume end.
    pub removed: usize,
    /// Why it stopped.
    pub stop: StopReason,
    /// The error, if it failed.
    pub error: Option<String>,
    /// Final A/A0.
    pub final_area_ratio: Option<f64>,
}

/// Everything needed to continue an interrupted forward run.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Checkpoint {
    fingerprint: String,
    sim: Simulation,
    samples: Vec<AreaSample>,
    probe_area0: f64,
    probe_count0: usize,
}

/// What `simulate` writes into a run folder (and `--force` clears).
pub const RUN_FILES: [&str; 6] = [
    "area.csv",
    "area.svg",
    "summary.json",
    "checkpoint.json",
    "frames",
    "vtk",
];

/// Leaves of two JSON values that differ, as dotted paths (at most `limit`).
pub fn json_differences(a: &serde_json::Value, b: &serde_json::Value, limit: usize) -> Vec<String> {
    fn walk(
        a: &serde_json::Value,
        b: &serde_json::Value,
        path: String,
        out: &mut Vec<String>,
        limit: usize,
    ) {
        if out.len() >= limit || a == b {
            return;
        }
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let null = serde_json::Value::Null;
                    let p = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    walk(
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        p,
                        out,
                        limit,
                    );
                }
            }
            _ => out.push(if path.is_empty() {
                "(all)".into()
            } else {
                path
            }),
        }
    }
    let mut out = Vec::new();
    walk(a, b, String::new(), &mut out, limit);
    out
}

/// A run folder must hold one run: refuses `out` when its `summary.json` is of another run
/// (other scene, friction, packing or options), naming what differs, unless `force`, which
/// clears what `simulate` wrote there ([`RUN_FILES`]; nothing else is touched). The same
/// run again (a resume) passes.
pub fn check_run_folder(
    out: &Path,
    scene: &Scene,
    packing_path: &Path,
    options: &ForwardOptions,
    force: bool,
) -> Result<()> {
    let summary = out.join("summary.json");
    let Ok(text) = std::fs::read_to_string(&summary) else {
        return Ok(());
    };
    let old: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let new = serde_json::json!({
        "scene": scene,
        "packing": packing_path,
        "options": options,
    });
    let old = serde_json::json!({
        "scene": old["scene"],
        "packing": old["packing"],
        "options": old["options"],
    });
    let differs = json_differences(&old, &new, 6);
    if differs.is_empty() {
        return Ok(());
    }
    if force {
        for name in RUN_FILES {
            let p = out.join(name);
            let removed = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else if p.exists() {
                std::fs::remove_file(&p)
            } else {
                Ok(())
            };
            removed.map_err(|e| Error::io(&p, e))?;
        }
        return Ok(());
    }
    Err(Error::config(
        "--out",
        format!(
            "{} holds another run (its summary.json differs in {}): choose another --out, or pass --force to clear it",
            out.display(),
            differs.join(", ")
        ),
    ))
}

/// A fingerprint of the inputs of a run (hex SHA-256 of their JSON).
pub fn fingerprint<T: Serialize>(value: &T) -> String {
    use sha2::{Digest, Sha256};
    let json = serde_json::to_vec(value).expect("plain data serialises");
    Sha256::digest(&json)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Writes `area.csv` (t, area_ratio, in_reservoir, count_ratio, x_front).
pub fn write_area_csv(path: &Path, samples: &[AreaSample]) -> Result<()> {
    let rows = samples.iter().map(|s| {
        vec![
            s.time,
            s.area_ratio,
            s.in_reservoir as f64,
            s.count_ratio,
            s.x_front,
        ]
    });
    io::write_atomic(
        path,
        io::format_csv(
            &["t", "area_ratio", "in_reservoir", "count_ratio", "x_front"],
            rows,
        )
        .as_bytes(),
    )
}

fn is_at(t: f64, target: f64, half: f64) -> bool {
    (t - target).abs() <= half
}

/// What a forward run starts from.
#[derive(Debug, Clone, Copy)]
pub struct RunInputs<'a> {
    /// The scene, friction included.
    pub scene: &'a Scene,
    /// The packing.
    pub packing: &'a Packing,
    /// The packing's file (recorded in the summary).
    pub packing_path: &'a Path,
    /// Where the friction came from, in words (recorded in the summary).
    pub friction_source: &'a str,
}

/// Runs the avalanche of `scene` from `packing` and writes `area.csv`, frames, VTK snapshots,
/// `summary.json` and checkpoints into `out`; resumes from a checkpoint of the same inputs.
/// On failure it still writes what it had, then returns the error.
pub fn run_forward(
    inputs: &RunInputs,
    options: &ForwardOptions,
    out: &Path,
    quiet: bool,
) -> Result<Summary> {
    let RunInputs {
        scene,
        packing,
        packing_path,
        friction_source,
    } = *inputs;
    options.validate()?;
    let _lock = io::DirLock::acquire(out)?;
    // the version is part of it: another engine may sum in another order, and a resumed run
    // must give the numbers of an uninterrupted one
    let version = env!("CARGO_PKG_VERSION");
    let fp = fingerprint(&(
        version,
        scene,
        &packing.centres,
        &packing.diameters,
        options,
    ));
    let checkpoint_path = out.join("checkpoint.json");
    let (mut sim, mut samples, mut probe) = match load_checkpoint(&checkpoint_path, &fp)? {
        Some(c) => {
            let mut probe = AreaProbe::new(scene, &c.sim);
            probe.area0 = c.probe_area0;
            probe.count0 = c.probe_count0;
            (c.sim, c.samples, probe)
        }
        None => {
            let sim = start(scene, packing)?;
            let probe = AreaProbe::new(scene, &sim);
            (sim, Vec::new(), probe)
        }
    };
    let spheres = packing.len();
    let half = 0.5 * sim.settings.time_step;
    let events = options.events();
    let frames_dir = out.join("frames");
    let vtk_dir = out.join("vtk");
    let bar = crate::progress::bar(
        (options.until * 1000.0).round() as u64,
        quiet,
        "simulating (ms)",
    );
    let wall = Instant::now();
    let steps0 = sim.steps;
    let mut last_checkpoint = Instant::now();
    let mut stop = StopReason::Until;
    let save = |sim: &Simulation, samples: &[AreaSample], probe: &AreaProbe| -> Result<()> {
        write_area_csv(&out.join("area.csv"), samples)?;
        let c = Checkpoint {
            fingerprint: fp.clone(),
            sim: sim.clone(),
            samples: samples.to_vec(),
            probe_area0: probe.area0,
            probe_count0: probe.count0,
        };
        io::write_json(&checkpoint_path, &c)
    };
    let result = drive(&mut sim, &events, |sim, t| {
        bar.set_position((t * 1000.0).round() as u64);
        let on_grid =
            |interval: Option<f64>| interval.is_some_and(|v| is_at(t, (t / v).round() * v, half));
        // A/A0 on its grid and at the end
        if (on_grid(Some(options.sample_interval)) || is_at(t, options.until, half))
            && samples.last().is_none_or(|s| s.time + half < t)
        {
            let mut s = probe.sample(sim);
            s.time = t;
            bar.set_message(format!("A/A0 {:.3}", s.area_ratio));
            samples.push(s);
        }
        let ptv = options.ptv_times.iter().any(|&p| {
            is_at(t, p - 0.5 * options.ptv_interval, half)
                || is_at(t, p + 0.5 * options.ptv_interval, half)
        });
        if ptv || on_grid(options.frame_interval) {
            let mut frame = frame_of(sim);
            frame.time = t;
            write_frame(&frames_dir, &frame)?;
        }
        if on_grid(options.vtk_interval) {
            let name = format!("spheres_t{:010}us.vtp", (t * 1e6).round() as u64);
            crate::vtk::write_vtp(&vtk_dir.join(name), &sim.particles, t)?;
        }
        if last_checkpoint.elapsed().as_secs_f64() > options.checkpoint_seconds {
            save(sim, &samples, &probe)?;
            last_checkpoint = Instant::now();
        }
        if options.stop_early && t > 0.05 {
            if samples.last().is_some_and(|s| s.in_reservoir == 0) {
                stop = StopReason::ReservoirEmpty;
                return Ok(Flow::Stop);
            }
            let still = sim
                .particles
                .velocity
                .iter()
                .all(|v| v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < 1e-6);
            if still {
                stop = StopReason::AtRest;
                return Ok(Flow::Stop);
            }
        }
        Ok(Flow::Continue)
    });
    bar.finish_and_clear();
    let error = match &result {
        Ok(_) => None,
        Err(Error::Interrupted) => {
            stop = StopReason::Interrupted;
            Some(Error::Interrupted.to_string())
        }
        Err(e) => {
            stop = StopReason::Failed;
            Some(e.to_string())
        }
    };
    let seconds = wall.elapsed().as_secs_f64();
    let summary = Summary {
        version: env!("CARGO_PKG_VERSION").to_string(),
        scene: scene.clone(),
        packing: packing_path.to_path_buf(),
        friction_source: friction_source.to_string(),
        options: options.clone(),
        contact: sim.contact,
        kernel: crate::engine::kernel_bench::kernel_name().to_string(),
        time_step: sim.settings.time_step,
        steps: sim.steps,
        simulated_time: sim.time,
        wall_seconds: seconds,
        particle_steps_per_second: (sim.steps - steps0) as f64 * sim.len().max(1) as f64
            / seconds.max(1e-9),
        spheres,
        removed: sim.removed.len(),
        stop,
        error,
        final_area_ratio: samples.last().map(|s| s.area_ratio),
    };
    write_area_csv(&out.join("area.csv"), &samples)?;
    io::write_json(&out.join("summary.json"), &summary)?;
    match (result, stop) {
        (Err(Error::Interrupted), _) => {
            save(&sim, &samples, &probe)?;
            Err(Error::Interrupted)
        }
        (Err(e), _) => Err(e),
        (Ok(_), _) => {
            if checkpoint_path.exists() {
                std::fs::remove_file(&checkpoint_path)
                    .map_err(|e| Error::io(&checkpoint_path, e))?;
            }
            Ok(summary)
        }
    }
}

fn load_checkpoint(path: &Path, fingerprint: &str) -> Result<Option<Checkpoint>> {
    if !path.exists() {
        return Ok(None);
    }
    let text = io::read_text(path)?;
    let c: Checkpoint = serde_json::from_str(&text).map_err(|e| {
        Error::input(
            path,
            e.line(),
            "checkpoint",
            format!("unreadable checkpoint ({e}); delete it to start afresh"),
        )
    })?;
    if let Err(e) = c.sim.check_restored() {
        return Err(Error::input(
            path,
            0,
            "checkpoint",
            format!("inconsistent checkpoint ({e}); delete it to start afresh"),
        ));
    }
    if c.fingerprint != fingerprint {
        return Err(Error::input(path, 0, "fingerprint", "this checkpoint was made with other inputs (scene, packing, friction or options) or another flumecal version; use another --out folder or delete the checkpoint"));
    }
    Ok(Some(c))
}

/// The frame (ids, centres, diameters) of the current state.
pub fn frame_of(sim: &Simulation) -> Frame {
    let p = &sim.particles;
    Frame {
        time: sim.time,
        ids: p.id.clone(),
        centres: p.position.clone(),
        diameters: p.radius.iter().map(|r| 2.0 * r).collect(),
    }
}
