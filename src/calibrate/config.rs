//! Calibration settings: targets (angle + measured curve), bounds, search settings, packing
//! seeds. Read from TOML (`--config`) or assembled from the command line, and validated
//! before any simulation starts.

use super::strategy::StrategyKind;
use crate::contact::{validate_friction, MAX_FRICTION};
use crate::error::{Error, Result};
use crate::flume::{parse_toml, validate_angle, Scene};
use crate::measure::curve::AreaCurve;
use crate::measure::observables::{Observable, Observations};
use crate::measure::repeats::{mean_curve, mean_front, mean_profiles, mean_tracers, LabScatter};
use crate::measure::velocity::WallFilter;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One measured file, or the files of repeated experiments (one per repeat, measured at
/// the same times and places): a string or a list of strings in TOML and JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct Files(pub Vec<PathBuf>);

impl Files {
    /// The first file (the only one without repeats): what messages about a point name.
    pub fn first(&self) -> &PathBuf {
        &self.0[0]
    }

    /// Every file, in order.
    pub fn iter(&self) -> std::slice::Iter<'_, PathBuf> {
        self.0.iter()
    }

    /// Parses a command-line value: files separated by commas.
    pub fn from_list(list: &str) -> Self {
        Files(list.split(',').map(|f| PathBuf::from(f.trim())).collect())
    }
}

impl From<PathBuf> for Files {
    fn from(p: PathBuf) -> Self {
        Files(vec![p])
    }
}

impl Serialize for Files {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self.0.as_slice() {
            [one] => one.serialize(s),
            many => many.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Files {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum OneOrMany {
            One(PathBuf),
            Many(Vec<PathBuf>),
        }
        match OneOrMany::deserialize(d) {
            Ok(OneOrMany::One(p)) => Ok(Files(vec![p])),
            Ok(OneOrMany::Many(v)) if v.is_empty() => Err(serde::de::Error::custom(
                "an empty list of files: give one file, or one per repeated experiment",
            )),
            Ok(OneOrMany::Many(v)) => Ok(Files(v)),
            Err(_) => Err(serde::de::Error::custom(
                "expected a file name or a list of file names (one per repeated experiment)",
            )),
        }
    }
}

/// The measurements at one tilt: the A(t) curve, and optionally PTV profiles, tracer paths
/// and the front; each observable one file, or one per repeated experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    /// Tilt (degrees).
    pub angle: f64,
    /// CSV `t,area_ratio[,sigma]` (relative to the config file's folder when read from TOML).
    pub data: Files,
    /// CSV `t,x,y,u[,sigma]` of measured velocity depth profiles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profiles: Option<Files>,
    /// CSV `id,t,x,y[,sigma]` of tracer paths (the t = 0 rows pick the spheres).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracers: Option<Files>,
    /// CSV `t,x_front[,sigma]` of the front position.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub front: Option<Files>,
}

impl Target {
    /// A target of the A(t) curve `data` alone.
    pub fn area(angle: f64, data: impl Into<PathBuf>) -> Self {
        Target {
            angle,
            data: Files(vec![data.into()]),
            profiles: None,
            tracers: None,
            front: None,
        }
    }

    /// The files of the observables beyond A(t) (profiles, tracers, front).
    pub fn extra_files(&self) -> [Option<&Files>; 3] {
        [
            self.profiles.as_ref(),
            self.tracers.as_ref(),
            self.front.as_ref(),
        ]
    }

    /// Every file of every observable with its observable, A(t) first.
    pub fn all_files(&self) -> Vec<(Observable, &PathBuf)> {
        let mut out: Vec<(Observable, &PathBuf)> =
            self.data.iter().map(|f| (Observable::Area, f)).collect();
        for (kind, files) in Observable::EXTRA.into_iter().zip(self.extra_files()) {
            out.extend(
                files
                    .into_iter()
                    .flat_map(|f| f.iter().map(move |p| (kind, p))),
            );
        }
        out
    }
}

/// Measurement standard deviations of the observables, used where a file has no `sigma`
/// column: they make A/A0, velocities and positions add up in the objective.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservableSettings {
    /// Of A/A0 (-): image segmentation, gate timing (0.005 unless given here or, as 0.4.0
    /// spelled it, under `[posterior]`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub area_sigma: Option<f64>,
    /// Of a PTV velocity (m/s): a sub-pixel displacement error over Delta_T = 2 ms.
    pub velocity_sigma: f64,
    /// Of a tracer or front position (m): a quarter of a sphere diameter.
    pub position_sigma: f64,
}

/// A/A0's measurement standard deviation when none is given.
pub const DEFAULT_AREA_SIGMA: f64 = 0.005;

impl Default for ObservableSettings {
    fn default() -> Self {
        ObservableSettings {
            area_sigma: None,
            velocity_sigma: 0.05,
            position_sigma: 0.004,
        }
    }
}

/// Deserializes an array of exactly `N` values: serde's own arrays take the first `N` of a
/// longer TOML array and ignore the rest.
fn exactly<'de, D, T, const N: usize>(d: D) -> std::result::Result<[T; N], D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    let values = Vec::<T>::deserialize(d)?;
    let n = values.len();
    values.try_into().map_err(|_| {
        serde::de::Error::invalid_length(n, &format!("an array of {N} values").as_str())
    })
}

/// Search bounds of (f_ss, f_sb, f_sw), each [low, high].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bounds {
    /// Sphere-sphere friction range.
    #[serde(deserialize_with = "exactly")]
    pub f_ss: [f64; 2],
    /// Sphere-base friction range.
    #[serde(deserialize_with = "exactly")]
    pub f_sb: [f64; 2],
    /// Sphere-wall friction range.
    #[serde(deserialize_with = "exactly")]
    pub f_sw: [f64; 2],
}

impl Default for Bounds {
    /// The literature ranges of PHYSICS.md: glass-glass 0.09-0.5, glass-aluminium 0.1-0.5,
    /// sphere-sidewall 0.05-0.17 (widened to 0.02-0.3).
    fn default() -> Self {
        Bounds {
            f_ss: [0.09, 0.5],
            f_sb: [0.1, 0.5],
            f_sw: [0.02, 0.3],
        }
    }
}

impl Bounds {
    /// The three ranges in order.
    pub fn as_array(&self) -> [[f64; 2]; 3] {
        [self.f_ss, self.f_sb, self.f_sw]
    }
}

/// How the optimiser searches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Search {
    /// `"grid-nm"` (grid screening then Nelder-Mead, the paper's method) or `"bayes"`
    /// (Gaussian-process surrogate, expected improvement, posterior).
    pub strategy: StrategyKind,
    /// Grid levels per coefficient in the screening (1 = the middle of the range).
    #[serde(deserialize_with = "exactly")]
    pub grid_levels: [usize; 3],
    /// Evaluations run at once (fixed, so that results do not depend on the machine; 0 = the
    /// runner's parallel slots).
    pub batch_size: usize,
    /// Worker threads of the local pool (0 = one per core).
    pub workers: usize,
    /// Nelder-Mead runs, each started from one of the best grid points.
    pub nelder_mead_starts: usize,
    /// Cap on Nelder-Mead iterations per start.
    pub nelder_mead_iterations: u64,
    /// Stop Nelder-Mead when the standard deviation of the simplex's costs falls below this.
    pub nelder_mead_tolerance: f64,
    /// Cap on the total number of evaluations (grid + refinement + repeats).
    pub max_evaluations: usize,
    /// Stop screening runs early once they are certainly worse than the best so far.
    pub early_stopping: bool,
    /// Objective given to a failed run (a large finite penalty).
    pub failure_penalty: f64,
    /// Use only measured points up to this time (s); `None` uses the whole curve.
    pub window_end: Option<f64>,
    /// Bayesian search: points of the Latin hypercube start (0 = 2 d + 2 for d free
    /// coefficients, rounded up to whole batches).
    pub initial_points: usize,
    /// Bayesian search: seed of the design and the acquisition's candidates.
    pub seed: u64,
    /// Bayesian search: stop when the best expected improvement is below this times the
    /// surrogate's noise standard deviation.
    pub ei_tolerance: f64,
    /// Packings per candidate: the mean of k runs on k packings is compared with the data
    /// (the packing noise of the simulated side falls by sqrt k, at k times the cost; no
    /// early stopping). `packing_seeds` then come in groups of k: the first group is every
    /// candidate's, the others repeat the best.
    pub ensemble: usize,
}

/// How the posterior is computed and summarised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PosteriorSettings {
    /// Credible level of the reported intervals.
    pub level: f64,
    /// Measurement standard deviation of A/A0: the spelling of 0.4.0, read as
    /// `observables.area_sigma`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub area_sigma: Option<f64>,
    /// Quasi-random samples per stage.
    pub samples: usize,
    /// Evaluations of `search.max_evaluations` held back from the search and spent after it
    /// where the posterior is least certain, with whatever the search left unspent (see
    /// `calibrate::refine`; 0: none). Unset: a third of the budget for `strategy = "bayes"`
    /// (without it the intervals stay wide where no run has been made), none for grid-nm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub evaluations: Option<usize>,
}

impl Default for PosteriorSettings {
    fn default() -> Self {
        PosteriorSettings {
            level: 0.9,
            area_sigma: None,
            samples: 16384,
            evaluations: None,
        }
    }
}

impl Default for Search {
    fn default() -> Self {
        Search {
            grid_levels: [3, 3, 3],
            batch_size: 2,
            workers: 0,
            nelder_mead_starts: 1,
            nelder_mead_iterations: 25,
            nelder_mead_tolerance: 1e-5,
            max_evaluations: 80,
            early_stopping: true,
            failure_penalty: 10.0,
            window_end: None,
            strategy: StrategyKind::GridNm,
            initial_points: 0,
            seed: 1,
            ei_tolerance: 0.05,
            ensemble: 1,
        }
    }
}

/// Everything a calibration needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Measured curves; several calibrate jointly (one friction set for all angles).
    pub targets: Vec<Target>,
    /// The scene (its angle is replaced by each target's).
    pub scene: Scene,
    /// Search bounds.
    pub bounds: Bounds,
    /// Search settings.
    pub search: Search,
    /// Packing seeds: the first gives the common packing of every candidate, the others repeat
    /// the optimum to measure the noise floor.
    pub packing_seeds: Vec<u64>,
    /// Folder of ready packings named `a{angle}_s{seed}.csv` (searched before filling anew).
    pub packing_dir: Option<PathBuf>,
    /// The posterior's settings.
    pub posterior: PosteriorSettings,
    /// Measurement standard deviations of the observables.
    pub observables: ObservableSettings,
    /// Where the runs execute (this machine, or a Slurm cluster).
    pub runner: super::slurm::SlurmSettings,
    /// Validation on a held-out angle.
    #[serde(skip_serializing_if = "Validation::is_off")]
    pub validation: Validation,
}

/// Validation on a held-out angle: the calibration leaves that target out, then predicts it
/// from its posterior (`flumecal predict`) and records how its measurements fall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Validation {
    /// The angle (degrees) of the target to hold out; it must be one of `targets`.
    pub hold_out: Option<f64>,
    /// Posterior draws of the prediction.
    pub samples: usize,
    /// Packings per draw.
    pub packings: usize,
}

impl Default for Validation {
    fn default() -> Self {
        Validation {
            hold_out: None,
            samples: 16,
            packings: 2,
        }
    }
}

impl Validation {
    /// True when nothing is held out and the settings are the defaults.
    pub fn is_off(&self) -> bool {
        *self == Validation::default()
    }
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            targets: Vec::new(),
            scene: Scene::default(),
            bounds: Bounds::default(),
            search: Search::default(),
            packing_seeds: vec![1, 2, 3],
            packing_dir: None,
            posterior: PosteriorSettings::default(),
            observables: ObservableSettings::default(),
            runner: super::slurm::SlurmSettings::default(),
            validation: Validation::default(),
        }
    }
}

/// A validated configuration with its measurements loaded.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The configuration.
    pub config: CalibrationConfig,
    /// Measured curve of each target.
    pub curves: Vec<AreaCurve>,
    /// The other observables of each target (empty ones for A(t) alone).
    pub observations: Vec<Arc<Observations>>,
    /// Measurement sigma of each target's observables: area, profiles, tracers, front (of
    /// the repeats' mean where there are repeats, else the file's `sigma` column, else the
    /// configured one).
    pub sigmas: Vec<[f64; 4]>,
    /// The lab's scatter between repeated experiments of each target's observables (area,
    /// profiles, tracers, front; `None` where one file was given).
    pub scatter: Vec<[Option<LabScatter>; 4]>,
}

impl CalibrationConfig {
    /// Reads a TOML configuration; relative paths are taken from the file's folder.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = crate::io::read_text(path)?;
        let mut c: CalibrationConfig = parse_toml(path, &text)?;
        let base = path.parent().unwrap_or(Path::new("."));
        for t in &mut c.targets {
            for files in [
                Some(&mut t.data),
                t.profiles.as_mut(),
                t.tracers.as_mut(),
                t.front.as_mut(),
            ]
            .into_iter()
            .flatten()
            {
                for f in &mut files.0 {
                    if f.is_relative() {
                        *f = base.join(&*f);
                    }
                }
            }
        }
        if let Some(d) = &mut c.packing_dir {
            if d.is_relative() {
                *d = base.join(&*d);
            }
        }
        c.validate()
            .map_err(|e| crate::flume::locate_in_toml(path, &text, e))?;
        Ok(c)
    }

    /// Checks every setting, then loads and checks every measured curve.
    pub fn prepare(self) -> Result<Prepared> {
        self.validate()?;
        let curves = self
            .targets
            .iter()
            .map(|t| mean_curve(&t.data.0))
            .collect::<Result<Vec<_>>>()?;
        self.prepare_with(curves)
    }

    /// [`Self::prepare`] with each target's A(t) curve (and its repeats' scatter) given,
    /// e.g. the sample times of a prediction without a measured curve; the settings are
    /// checked, the other observables loaded.
    pub fn prepare_with(self, curves: Vec<(AreaCurve, Option<LabScatter>)>) -> Result<Prepared> {
        self.validate()?;
        let (mut curves, area_scatter): (Vec<AreaCurve>, Vec<Option<LabScatter>>) =
            curves.into_iter().unzip();
        if let Some(end) = self.search.window_end {
            for c in &mut curves {
                let keep = c.times.partition_point(|&t| t <= end + 1e-12);
                c.times.truncate(keep);
                c.ratios.truncate(keep);
                if let Some(s) = c.sigmas.as_mut() {
                    s.truncate(keep);
                }
                if c.times.len() < crate::measure::curve::MIN_POINTS {
                    return Err(Error::config(
                        "search.window_end",
                        format!(
                            "{end} s leaves fewer than {} points of {}",
                            crate::measure::curve::MIN_POINTS,
                            c.file.display()
                        ),
                    ));
                }
            }
        }
        let mut observations = Vec::new();
        let mut sigmas = Vec::new();
        let mut scatter = Vec::new();
        for ((t, curve), area) in self.targets.iter().zip(&curves).zip(area_scatter) {
            let (obs, [p, tr, f]) = self.observations_of(t, curve.end_time())?;
            let o = &self.observables;
            let of_mean = |s: Option<LabScatter>| s.map(|s| s.sigma_of_mean());
            sigmas.push([
                of_mean(area)
                    .or(curve.measurement_sigma())
                    .unwrap_or(self.area_sigma()),
                of_mean(p)
                    .or(obs.file_sigma(Observable::Profiles))
                    .unwrap_or(o.velocity_sigma),
                of_mean(tr)
                    .or(obs.file_sigma(Observable::Tracers))
                    .unwrap_or(o.position_sigma),
                of_mean(f)
                    .or(obs.file_sigma(Observable::Front))
                    .unwrap_or(o.position_sigma),
            ]);
            scatter.push([area, p, tr, f]);
            observations.push(Arc::new(obs));
        }
        Ok(Prepared {
            config: self,
            curves,
            observations,
            sigmas,
            scatter,
        })
    }

    /// The configuration that calibrates: the targets less the held-out one, which is
    /// returned beside it (see [`Validation`]).
    pub fn split_hold_out(&self) -> Result<(CalibrationConfig, Option<Target>)> {
        let Some(angle) = self.validation.hold_out else {
            return Ok((self.clone(), None));
        };
        let Some(k) = self.targets.iter().position(|t| t.angle == angle) else {
            let list: Vec<String> = self.targets.iter().map(|t| t.angle.to_string()).collect();
            return Err(Error::config(
                "validation.hold_out",
                format!(
                    "{angle} is not one of the targets' angles ({}): hold out a measured angle",
                    list.join(", ")
                ),
            ));
        };
        if self.targets.len() < 2 {
            return Err(Error::config(
                "validation.hold_out",
                "holds out the only target: give the angles to calibrate on as well",
            ));
        }
        let mut c = self.clone();
        let held = c.targets.remove(k);
        Ok((c, Some(held)))
    }

    /// Evaluations held back for the posterior refinement: `posterior.evaluations`, else
    /// for the Bayesian strategy a third of `max_evaluations` (no more than leaves the
    /// search 5 runs besides the repeats), else none.
    pub fn refinement_evaluations(&self) -> usize {
        let s = &self.search;
        match (self.posterior.evaluations, s.strategy) {
            (Some(n), _) => n,
            (None, StrategyKind::Bayes) => {
                let repeats = (self.packing_seeds.len() / s.ensemble.max(1)).saturating_sub(1);
                (s.max_evaluations / 3).min(s.max_evaluations.saturating_sub(repeats + 5))
            }
            (None, StrategyKind::GridNm) => 0,
        }
    }

    /// The measurement sigma of A/A0 (`observables.area_sigma`, or 0.4.0's
    /// `posterior.area_sigma`, else [`DEFAULT_AREA_SIGMA`]).
    pub fn area_sigma(&self) -> f64 {
        self.observables
            .area_sigma
            .or(self.posterior.area_sigma)
            .unwrap_or(DEFAULT_AREA_SIGMA)
    }

    /// Loads and checks the observables beyond A(t) of target `t` (the repeats' mean, with
    /// the repeats' scatter of profiles, tracers and front), whose run ends at `run_end` (s,
    /// the last A(t) time kept); with a window, later points are left out.
    fn observations_of(
        &self,
        t: &Target,
        run_end: f64,
    ) -> Result<(Observations, [Option<LabScatter>; 3])> {
        let scene = &self.scene;
        let mut scatter = [None; 3];
        let mut obs = Observations {
            files: t.extra_files().map(|f| f.map(|f| f.first().clone())),
            diameter: scene.spheres.diameter,
            wall: WallFilter {
                wall_z: 0.0,
                max_distance: scene.spheres.diameter,
            },
            gate_x: scene.reservoir.length,
            ..Observations::default()
        };
        let windowed = self.search.window_end.is_some();
        let h = 0.5 * obs.ptv_interval;
        // a point past the run's end: left out under a window, else an error naming it
        let past = |file: &Path, line: usize, what: &str, time: f64| -> Result<bool> {
            if time <= run_end + 1e-9 {
                Ok(false)
            } else if windowed {
                Ok(true)
            } else {
                Err(Error::input(
                    file,
                    line,
                    "t",
                    format!(
                        "{what} at {time} s is past the run's end: the runs stop at the A(t) curve's last time, {run_end} s; measure A(t) as long, or set search.window_end to leave later points out"
                    ),
                ))
            }
        };
        if let Some(files) = &t.profiles {
            let f = files.first();
            let (points, s) = mean_profiles(&files.0)?;
            scatter[0] = s;
            for p in points {
                if !(p.x > 0.0 && p.x <= obs.gate_x) {
                    return Err(Error::input(
                        f,
                        p.line,
                        "x",
                        format!(
                            "profile station x = {} m is outside the reservoir (0 to {} m from its back wall): PTV profiles are measured in the reservoir",
                            p.x, obs.gate_x
                        ),
                    ));
                }
                if p.t < h {
                    return Err(Error::input(
                        f,
                        p.line,
                        "t",
                        format!("profile time {} s is before Delta_T/2 = {h} s: its PTV pair would start before the gate opened", p.t),
                    ));
                }
                if p.y < 0.0 {
                    return Err(Error::input(
                        f,
                        p.line,
                        "y",
                        format!("height {} m is below the base", p.y),
                    ));
                }
                if !past(f, p.line, "the profile's PTV pair", p.t + h)? {
                    obs.profiles.push(p);
                }
            }
        }
        if let Some(files) = &t.tracers {
            let f = files.first();
            let (tracers, s) = mean_tracers(&files.0)?;
            scatter[1] = s;
            for mut tr in tracers {
                let mut keep = Vec::new();
                for (&(time, q), &line) in tr.path.iter().zip(&tr.lines) {
                    if !past(f, line, &format!("tracer {}'s point", tr.id), time)? {
                        keep.push(((time, q), line));
                    }
                }
                tr.path = keep.iter().map(|k| k.0).collect();
                tr.lines = keep.iter().map(|k| k.1).collect();
                obs.tracers.push(tr);
            }
            if obs.tracers.iter().all(|tr| tr.path.is_empty()) {
                return Err(Error::input(
                    f,
                    0,
                    "t",
                    "no tracer has a measured point after t = 0 within the run: nothing to compare",
                ));
            }
        }
        if let Some(files) = &t.front {
            let f = files.first();
            let (front, s) = mean_front(&files.0)?;
            scatter[2] = s;
            for p in front {
                if !past(f, p.line, "the front", p.t)? {
                    obs.front.push(p);
                }
            }
        }
        Ok((obs, scatter))
    }

    /// Checks the settings (not the data files).
    pub fn validate(&self) -> Result<()> {
        if self.targets.is_empty() {
            return Err(Error::config(
                "targets",
                "no measured curve: give --angle A --data FILE (or [[targets]] in the config)",
            ));
        }
        for (k, t) in self.targets.iter().enumerate() {
            validate_angle(&format!("targets[{k}].angle"), t.angle)?;
            if self.targets[..k].iter().any(|u| u.angle == t.angle) {
                return Err(Error::config(
                    format!("targets[{k}].angle"),
                    format!("angle {} appears twice", t.angle),
                ));
            }
        }
        self.scene.validate()?;
        for (name, [lo, hi]) in ["bounds.f_ss", "bounds.f_sb", "bounds.f_sw"]
            .iter()
            .zip(self.bounds.as_array())
        {
            validate_friction(name, lo)?;
            validate_friction(name, hi)?;
            if lo > hi {
                return Err(Error::config(
                    *name,
                    format!("low {lo} is above high {hi} (maximum {MAX_FRICTION})"),
                ));
            }
        }
        let s = &self.search;
        if s.grid_levels.iter().any(|&l| l == 0 || l > 10) {
            return Err(Error::config(
                "search.grid_levels",
                "each level count must be 1 to 10",
            ));
        }
        if s.batch_size > 256 {
            return Err(Error::config(
                "search.batch_size",
                "must be 0 (the runner's slots) to 256",
            ));
        }
        if !(s.ei_tolerance.is_finite() && s.ei_tolerance >= 0.0) {
            return Err(Error::config(
                "search.ei_tolerance",
                "must be a finite number >= 0",
            ));
        }
        if s.initial_points > 1000 {
            return Err(Error::config("search.initial_points", "must be 0 to 1000"));
        }
        let p = &self.posterior;
        if !(p.level > 0.0 && p.level < 1.0) {
            return Err(Error::config(
                "posterior.level",
                "must lie between 0 and 1 (e.g. 0.9)",
            ));
        }
        for (name, v) in [
            ("posterior.area_sigma", p.area_sigma),
            ("observables.area_sigma", self.observables.area_sigma),
        ] {
            if v.is_some_and(|v| !(v.is_finite() && (0.0..=1.0).contains(&v))) {
                return Err(Error::config(
                    name,
                    "must be a standard deviation of A/A0 in [0, 1]",
                ));
            }
        }
        if p.area_sigma.is_some() && self.observables.area_sigma.is_some() {
            return Err(Error::config(
                "posterior.area_sigma",
                "is given twice: keep observables.area_sigma only",
            ));
        }
        let o = &self.observables;
        for (name, v, unit) in [
            ("observables.velocity_sigma", o.velocity_sigma, "m/s"),
            ("observables.position_sigma", o.position_sigma, "m"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(
                    name,
                    format!("{v} {unit} must be a standard deviation > 0"),
                ));
            }
        }
        let v = &self.validation;
        if v.samples == 0 || v.samples > 1024 {
            return Err(Error::config("validation.samples", "must be 1 to 1024"));
        }
        if v.packings == 0 || v.packings > 64 {
            return Err(Error::config("validation.packings", "must be 1 to 64"));
        }
        if !(256..=1 << 20).contains(&p.samples) {
            return Err(Error::config("posterior.samples", "must be 256 to 1048576"));
        }
        let r = &self.runner;
        if r.cpus_per_task == 0 {
            return Err(Error::config("runner.cpus_per_task", "must be at least 1"));
        }
        if !(r.poll_seconds.is_finite() && r.poll_seconds >= 0.05 && r.poll_seconds <= 600.0) {
            return Err(Error::config(
                "runner.poll_seconds",
                "must be 0.05 to 600 seconds",
            ));
        }
        if r.max_retries > 100 {
            return Err(Error::config("runner.max_retries", "must be 0 to 100"));
        }
        if !(s.nelder_mead_tolerance.is_finite() && s.nelder_mead_tolerance > 0.0) {
            return Err(Error::config(
                "search.nelder_mead_tolerance",
                "must be positive",
            ));
        }
        if s.max_evaluations == 0 {
            return Err(Error::config(
                "search.max_evaluations",
                "must be at least 1",
            ));
        }
        if !(s.failure_penalty.is_finite() && s.failure_penalty > 1.0) {
            return Err(Error::config(
                "search.failure_penalty",
                "must be finite and above 1 (the worst possible mean square of A/A0 is about 1)",
            ));
        }
        if let Some(end) = s.window_end {
            if !(end.is_finite() && end > 0.0) {
                return Err(Error::config(
                    "search.window_end",
                    "must be a positive time in seconds",
                ));
            }
        }
        if !(1..=64).contains(&s.ensemble) {
            return Err(Error::config("search.ensemble", "must be 1 to 64 packings"));
        }
        if self.packing_seeds.len() % s.ensemble != 0 {
            return Err(Error::config(
                "packing_seeds",
                format!(
                    "{} seeds do not make whole groups of search.ensemble = {}: give a multiple of {} (the first group is every candidate's, the others repeat the best)",
                    self.packing_seeds.len(),
                    s.ensemble,
                    s.ensemble
                ),
            ));
        }
        if s.max_evaluations < self.packing_seeds.len() / s.ensemble {
            return Err(Error::config(
                "search.max_evaluations",
                "must leave room for the repeats on every packing seed",
            ));
        }
        let repeats = (self.packing_seeds.len() / s.ensemble).saturating_sub(1);
        // the refinement's surrogate needs d + 2 finished runs, 5 for three coefficients
        if let Some(n) = p.evaluations.filter(|&n| n > 0) {
            if n.saturating_add(repeats + 5) > s.max_evaluations {
                return Err(Error::config(
                    "posterior.evaluations",
                    format!(
                        "{n} of search.max_evaluations = {} leaves the search fewer than 5 runs besides the {repeats} repeats: lower it or raise max_evaluations",
                        s.max_evaluations
                    ),
                ));
            }
        }
        if self.packing_seeds.is_empty() {
            return Err(Error::config("packing_seeds", "needs at least one seed"));
        }
        for (k, s) in self.packing_seeds.iter().enumerate() {
            if self.packing_seeds[..k].contains(s) {
                return Err(Error::config(
                    "packing_seeds",
                    format!("seed {s} appears twice"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bayesian_strategy_refines_a_third_of_its_budget_unless_told() {
        let mut c = CalibrationConfig::default();
        c.search.strategy = StrategyKind::Bayes;
        c.search.max_evaluations = 40;
        assert_eq!(c.refinement_evaluations(), 13);
        // a small budget leaves the search 5 runs besides the 2 repeats
        c.search.max_evaluations = 9;
        assert_eq!(c.refinement_evaluations(), 2);
        c.posterior.evaluations = Some(0);
        assert_eq!(c.refinement_evaluations(), 0);
        c.posterior.evaluations = None;
        c.search.strategy = StrategyKind::GridNm;
        assert_eq!(c.refinement_evaluations(), 0);
    }

    #[test]
    fn a_target_takes_one_file_or_a_list_of_repeats() {
        let one: Target = toml::from_str("angle = 19.0\ndata = \"a.csv\"").unwrap();
        assert_eq!(one.data.0, vec![PathBuf::from("a.csv")]);
        let three: Target =
            toml::from_str("angle = 19.0\ndata = [\"a.csv\", \"b.csv\", \"c.csv\"]\nprofiles = [\"p1.csv\", \"p2.csv\"]")
                .unwrap();
        assert_eq!(three.data.0.len(), 3);
        assert_eq!(three.profiles.as_ref().unwrap().0.len(), 2);
        // one file serialises as a string (reports keep their form), several as a list
        let json = serde_json::to_value(&one).unwrap();
        assert_eq!(json["data"], "a.csv");
        assert_eq!(serde_json::to_value(&three).unwrap()["data"][2], "c.csv");
        let e = toml::from_str::<Target>("angle = 19.0\ndata = []").unwrap_err();
        assert!(e.to_string().contains("empty list"), "{e}");
        assert_eq!(Files::from_list("a.csv, b.csv").0.len(), 2);
    }
}
