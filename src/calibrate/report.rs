//! The calibration's report (report.json and its plots) and its human summary.

use super::*;

/// Which stage made an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Grid screening.
    Grid,
    /// Nelder-Mead refinement.
    NelderMead,
    /// Space-filling start of the Bayesian search.
    Design,
    /// Point chosen by the Bayesian search's acquisition.
    Acquisition,
    /// Repeat of the best on another packing seed.
    Repeat,
    /// Posterior refinement: where the likelihood is least certain (see [`super::refine`]).
    Posterior,
}

/// One evaluated friction set (all targets) on one packing seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Order of evaluation, from 1.
    pub index: usize,
    /// Stage.
    pub stage: Stage,
    /// (f_ss, f_sb, f_sw).
    pub friction: crate::contact::Friction,
    /// Packing seed.
    pub seed: u64,
    /// Objective: sum over targets of the mean square difference (a lower bound when
    /// stopped early; the failure penalty when failed).
    pub objective: f64,
    /// Objective per target (-): its A/A0 mean square plus its other observables' shares.
    pub per_target: Vec<f64>,
    /// Mean square of simulated minus measured per target and observable, each in its own
    /// unit squared: [area, profiles, tracers, front] (0 where absent).
    #[serde(default)]
    pub per_observable: Vec<[f64; 4]>,
    /// True when some run blew up.
    pub failed: bool,
    /// True when stopped early (objective is a lower bound).
    pub stopped_early: bool,
    /// True when every run was found in the store (not re-simulated).
    pub reused: bool,
    /// Wall time of its runs (s), as first simulated.
    pub wall_seconds: f64,
    /// Steps simulated by its runs.
    pub steps: u64,
    /// Failure messages.
    pub errors: Vec<String>,
}

/// The noise floor: the best friction set repeated on every packing seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseFloor {
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Objective on each seed.
    pub objectives: Vec<f64>,
    /// Mean objective.
    pub mean: f64,
    /// Sample standard deviation (0 with one seed).
    pub std: f64,
    /// Largest minus smallest: the noise floor used for identifiability.
    pub spread: f64,
}

/// Below this many evaluations within the noise floor of the best, the identifiability note
/// says that they are too few to tell which coefficients are determined.
pub const FEW_NEAR_BEST: usize = 5;

/// How well each coefficient is determined.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identifiability {
    /// Complete evaluations (on the common packing) within the noise floor of the best.
    pub within_noise: usize,
    /// Range [min, max] of f_ss, f_sb, f_sw among them.
    pub ranges: [[f64; 2]; 3],
    /// That range as a fraction of the search range (-).
    pub relative_ranges: [f64; 3],
    /// Names of coefficients whose range exceeds a third of the search range.
    pub poorly_determined: Vec<String>,
    /// How to read the ranges.
    pub note: String,
}

/// The friction a report answers with, and where it comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Headline {
    /// (f_ss, f_sb, f_sw): what `simulate --report` and the service run forward.
    pub friction: crate::contact::Friction,
    /// `"posterior median"` (each coefficient's 50 % quantile, inside every interval) or,
    /// without a posterior, `"best evaluation"` (the lowest objective on the common packing).
    pub source: String,
    /// The posterior's credible intervals at `level` (absent without a posterior).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intervals: Option<[[f64; 2]; 3]>,
    /// Their credible level.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<f64>,
}

impl Headline {
    /// The posterior median with its intervals where there is a posterior, else the best
    /// evaluation.
    pub fn of(best: &Best, posterior: Option<&posterior::Posterior>) -> Self {
        match posterior.and_then(|p| Some((p, p.median?))) {
            Some((p, median)) => Headline {
                friction: crate::contact::PerKind(median),
                source: "posterior median".into(),
                intervals: Some(p.intervals),
                level: Some(p.level),
            },
            None => Headline {
                friction: best.friction,
                source: "best evaluation".into(),
                intervals: None,
                level: None,
            },
        }
    }
}

/// The best evaluated friction set: the lowest objective among the runs on the common
/// packing (with a posterior, the report's answer is [`Report::headline`] instead).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Best {
    /// (f_ss, f_sb, f_sw).
    pub friction: crate::contact::Friction,
    /// Objective on the common packing.
    pub objective: f64,
    /// Its square root (-): the RMS difference of A/A0 when A(t) is the only observable.
    pub rms: f64,
    /// Objective per target.
    pub per_target: Vec<f64>,
    /// Each observable's share, per target.
    #[serde(default)]
    pub contributions: Vec<objective::Contribution>,
    /// Mean objective over all packing seeds.
    pub mean_over_seeds: f64,
}

/// A measured curve as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetRecord {
    /// Tilt (degrees).
    pub angle: f64,
    /// The A(t) data file (the first repeat's).
    pub data: PathBuf,
    /// SHA-256 of the file's bytes.
    pub sha256: String,
    /// Number of measured points.
    pub points: usize,
    /// Last measured time (s): the runs end there.
    pub end_time: f64,
    /// The files of the other observables and of the further repeats, in the config's order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub observations: Vec<ObservationRecord>,
}

/// A file of measurements beyond A(t) as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationRecord {
    /// Which observable.
    pub observable: Observable,
    /// The file.
    pub file: PathBuf,
    /// SHA-256 of its bytes.
    pub sha256: String,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// flumecal version.
    pub version: String,
    /// The measured curves.
    pub targets: Vec<TargetRecord>,
    /// The full configuration.
    pub config: CalibrationConfig,
    /// The friction the report answers with (absent in reports written before it was
    /// added: theirs is `best`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub headline: Option<Headline>,
    /// The best evaluated run (`best_evaluation` in report.json; `best` before 0.7).
    #[serde(rename = "best_evaluation", alias = "best")]
    pub best: Best,
    /// Noise floor.
    pub noise_floor: NoiseFloor,
    /// Identifiability.
    pub identifiability: Identifiability,
    /// Derived contact constants at the best friction.
    pub contact: crate::contact::ContactTable,
    /// Every evaluation, in order.
    pub evaluations: Vec<Evaluation>,
    /// Best objective after each evaluation.
    pub history: Vec<f64>,
    /// Evaluations stopped early.
    pub stopped_early: usize,
    /// Steps saved by early stopping over the whole calibration (runs reused from an earlier
    /// invocation included): those a full run would have taken minus those taken, estimated
    /// from complete runs of the same targets.
    pub steps_saved_by_early_stopping: u64,
    /// Evaluations reused from an earlier invocation.
    pub reused: usize,
    /// Wall time of this invocation (s).
    pub wall_seconds: f64,
    /// Evaluations in units of complete ones: an early-stopped run counts its share of the
    /// steps of a complete run (reused ones included: they are the calibration's cost).
    #[serde(default)]
    pub run_equivalents: f64,
    /// DEM runs behind the evaluations: evaluations x targets x `search.ensemble` (reused
    /// ones included).
    #[serde(default)]
    pub dem_runs: usize,
    /// The posterior of the friction (uniform prior on the bounds, likelihood of the
    /// residuals on a surrogate); absent when too few runs finished.
    #[serde(default)]
    pub posterior: Option<posterior::Posterior>,
    /// What the Bayesian search did, batch by batch (absent for grid-nm).
    #[serde(default)]
    pub search_log: Option<SearchLog>,
    /// The prediction of the held-out angle (absent without `validation.hold_out`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<crate::predict::Prediction>,
    /// What the posterior refinement did (absent when `posterior.evaluations` is 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refinement: Option<super::refine::Refinement>,
}

/// The Bayesian search's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SearchLog {
    /// Each acquisition batch.
    pub batches: Vec<strategy::bayes::BatchLog>,
    /// Why the search ended.
    pub stopped_by: String,
}

impl Report {
    /// The friction a forward run takes from this report, and where it comes from.
    pub fn forward_point(&self) -> (crate::contact::Friction, String) {
        match &self.headline {
            Some(h) => (h.friction, h.source.clone()),
            None => (self.best.friction, "best evaluation".into()),
        }
    }
}

impl Calibration<'_> {
    pub(super) fn report(
        &self,
        noise: NoiseFloor,
        search_log: Option<SearchLog>,
        refinement: Option<super::refine::Refinement>,
        wall_seconds: f64,
    ) -> Result<Report> {
        let cfg = &self.prepared.config;
        let best = self
            .best()
            .cloned()
            .expect("repeat_best checked there is a best");
        let bounds = cfg.bounds.as_array();
        // within the noise floor: complete evaluations, and stopped ones whose lower bound
        // does not rule them out
        let near: Vec<&Evaluation> = self
            .evaluations
            .iter()
            .filter(|e| {
                e.stage != Stage::Repeat
                    && !e.failed
                    && e.objective <= best.objective + noise.spread
            })
            .collect();
        let mut ranges = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
        for e in &near {
            for k in 0..3 {
                ranges[k][0] = ranges[k][0].min(e.friction.0[k]);
                ranges[k][1] = ranges[k][1].max(e.friction.0[k]);
            }
        }
        let relative = [0, 1, 2].map(|k| {
            let width = bounds[k][1] - bounds[k][0];
            if width > 0.0 {
                (ranges[k][1] - ranges[k][0]) / width
            } else {
                0.0
            }
        });
        let names = ["f_ss", "f_sb", "f_sw"];
        // with too few evaluations near the best, the ranges tell nothing (see the note)
        let poorly = (0..3)
            .filter(|&k| near.len() >= FEW_NEAR_BEST && relative[k] > 1.0 / 3.0)
            .map(|k| names[k].to_string())
            .collect();
        let note = if noise.seeds.len() < 2 {
            "one packing seed: no noise floor, so the ranges count exact ties only and understate the uncertainty; add packing seeds".to_string()
        } else if near.len() < FEW_NEAR_BEST {
            format!("only {} evaluations within the noise floor ({:.3e}) of the best: too few to tell which coefficients are determined, so none is called poorly determined and the ranges understate the uncertainty; a longer window or more evaluations sample more near the best", near.len(), noise.spread)
        } else {
            format!("evaluations within the noise floor ({:.3e}) of the best, stopped runs included when their lower bound is within it; the ranges show where the search sampled", noise.spread)
        };
        let mut history = Vec::new();
        let mut running = f64::INFINITY;
        for e in &self.evaluations {
            if e.stage != Stage::Repeat && !e.stopped_early && !e.failed {
                running = running.min(e.objective);
            }
            history.push(running);
        }
        let saved: u64 = self
            .evaluations
            .iter()
            .filter(|e| e.stopped_early)
            .map(|e| {
                self.steps_per_target
                    .iter()
                    .sum::<u64>()
                    .saturating_sub(e.steps)
            })
            .sum();
        let posterior = self.posterior(&best);
        let targets = cfg
            .targets
            .iter()
            .zip(&self.prepared.curves)
            .map(|(t, c)| {
                let hash = |f: &Path| -> Result<String> {
                    Ok(sha256_hex(&std::fs::read(f).map_err(|e| Error::io(f, e))?))
                };
                // every file but the first A(t) repeat, which `data` names
                let mut observations = Vec::new();
                for (kind, file) in t.all_files().into_iter().skip(1) {
                    observations.push(ObservationRecord {
                        observable: kind,
                        file: file.clone(),
                        sha256: hash(file)?,
                    });
                }
                Ok(TargetRecord {
                    angle: t.angle,
                    data: t.data.first().clone(),
                    sha256: hash(t.data.first())?,
                    points: c.times.len(),
                    end_time: c.end_time(),
                    observations,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let report = Report {
            version: env!("CARGO_PKG_VERSION").to_string(),
            targets,
            config: cfg.clone(),
            best: Best {
                friction: best.friction,
                objective: best.objective,
                rms: best.objective.sqrt(),
                per_target: best.per_target.clone(),
                contributions: (0..cfg.targets.len())
                    .flat_map(|t| {
                        let obs = &self.prepared.observations[t];
                        let points = [
                            self.prepared.curves[t].times.len(),
                            obs.measured(Observable::Profiles).len(),
                            obs.measured(Observable::Tracers).len(),
                            obs.measured(Observable::Front).len(),
                        ];
                        objective::contributions(
                            cfg.targets[t].angle,
                            points,
                            best.per_observable[t],
                            self.prepared.sigmas[t],
                        )
                    })
                    .collect(),
                mean_over_seeds: noise.mean,
            },
            identifiability: Identifiability {
                within_noise: near.len(),
                ranges,
                relative_ranges: relative,
                poorly_determined: poorly,
                note,
            },
            noise_floor: noise,
            contact: scene_for(cfg, cfg.targets[0].angle, best.friction).contact_table(),
            stopped_early: self.evaluations.iter().filter(|e| e.stopped_early).count(),
            steps_saved_by_early_stopping: saved,
            reused: self.evaluations.iter().filter(|e| e.reused).count(),
            evaluations: self.evaluations.clone(),
            history,
            wall_seconds,
            run_equivalents: self.run_equivalents(),
            dem_runs: self.evaluations.len() * cfg.targets.len() * cfg.search.ensemble,
            posterior: posterior.as_ref().map(|p| p.0.clone()),
            search_log,
            refinement,
            headline: None,
            validation: None,
        };
        let report = Report {
            headline: Some(Headline::of(&report.best, report.posterior.as_ref())),
            ..report
        };
        io::write_json(&self.out.join("report.json"), &report)?;
        self.plots(&report)?;
        if let (Some((p, sample)), Some(_)) = (&posterior, &report.posterior) {
            crate::plot::plot_corner(
                &self.out.join("posterior.svg"),
                &sample.resample(1500),
                bounds,
                p,
                best.friction.0,
            )?;
        }
        Ok(report)
    }

    /// Evaluations in units of complete ones (see [`Report::run_equivalents`]).
    pub(super) fn run_equivalents(&self) -> f64 {
        let full: u64 = self.steps_per_target.iter().sum();
        self.evaluations
            .iter()
            .map(|e| {
                if e.stopped_early && full > 0 {
                    (e.steps as f64 / full as f64).min(1.0)
                } else {
                    1.0
                }
            })
            .sum()
    }

    /// best.svg per target (best against measured, band over the seeds) and objective.svg.
    pub(super) fn plots(&self, report: &Report) -> Result<()> {
        let cfg = &self.prepared.config;
        for (t, (target, curve)) in cfg.targets.iter().zip(&self.prepared.curves).enumerate() {
            let curves: Vec<Vec<f64>> = (0..self.groups())
                .filter_map(|g| {
                    values_of(
                        &self.stored_group(report.best.friction.0, g, t)?,
                        Observable::Area,
                    )
                })
                .collect();
            let Some(first) = curves.first() else {
                continue;
            };
            let sim: Vec<(f64, f64)> = curve
                .times
                .iter()
                .copied()
                .zip(first.iter().copied())
                .collect();
            let band: Vec<(f64, f64, f64)> = (0..curve.times.len())
                .map(|i| {
                    let v = curves.iter().map(|c| c[i]);
                    (
                        curve.times[i],
                        v.clone().fold(f64::INFINITY, f64::min),
                        v.fold(f64::NEG_INFINITY, f64::max),
                    )
                })
                .collect();
            let name = if cfg.targets.len() == 1 {
                "best.svg".to_string()
            } else {
                format!("best_a{}.svg", target.angle)
            };
            crate::plot::plot_fit(
                &self.out.join(name),
                &sim,
                &curve.points(),
                &band,
                &format!(
                    "{} deg: best fit {} (band: {} packing seeds)",
                    target.angle,
                    label(report.best.friction.0),
                    curves.len()
                ),
            )?;
        }
        for t in 0..cfg.targets.len() {
            self.plot_observables(t, report.best.friction.0)?;
        }
        let points: Vec<crate::plot::ObjectivePoint> = report
            .evaluations
            .iter()
            .zip(&report.history)
            .map(|(e, &best_so_far)| crate::plot::ObjectivePoint {
                value: e.objective,
                candidate: e.stage != Stage::Repeat,
                best_so_far,
            })
            .collect();
        crate::plot::plot_objective(&self.out.join("objective.svg"), &points)
    }

    /// `profiles_a{angle}.svg` and `tracers_a{angle}.svg`: the best fit's simulated profiles
    /// and tracer paths (on the common packing) against the measured ones.
    pub(super) fn plot_observables(&self, t: usize, best: [f64; 3]) -> Result<()> {
        use crate::measure::{ProfileRow, TracerTrack};
        let obs = &self.prepared.observations[t];
        let angle = self.prepared.config.targets[t].angle;
        let Some(run) = self.stored_group(best, 0, t) else {
            return Ok(());
        };
        let title = |what: &str| format!("{angle} deg: {what} at the best fit {}", label(best));
        if !obs.profiles.is_empty() {
            let rows: Vec<ProfileRow> = obs
                .profiles
                .iter()
                .zip(&run.observed.profiles)
                .filter_map(|(p, u)| {
                    u.map(|u| ProfileRow {
                        t: p.t,
                        x: p.x,
                        y: p.y,
                        u_x: u,
                        u_y: 0.0,
                        area: 0.0,
                    })
                })
                .collect();
            crate::plot::plot_profiles(
                &self.out.join(format!("profiles_a{angle}.svg")),
                &rows,
                Some(&obs.profiles),
                &title("velocity profiles (lines simulated, points measured)"),
            )?;
        }
        if !obs.tracers.is_empty() {
            let mut values = run.observed.tracers.iter();
            let tracks: Vec<TracerTrack> = obs
                .tracers
                .iter()
                .map(|tr| {
                    let mut path = vec![(0.0, tr.start)];
                    for &(time, _) in &tr.path {
                        if let (Some(Some(x)), Some(Some(y))) = (values.next(), values.next()) {
                            path.push((time, [*x, *y]));
                        }
                    }
                    TracerTrack {
                        tracer: tr.id,
                        sphere_id: 0,
                        path,
                        errors: Vec::new(),
                        skipped: 0,
                    }
                })
                .collect();
            crate::plot::plot_trajectories(
                &self.out.join(format!("tracers_a{angle}.svg")),
                &tracks,
                Some(&obs.tracers),
                &title("tracer paths (lines simulated, points measured)"),
            )?;
        }
        Ok(())
    }
}

/// The sampled ranges within the noise floor, for a report without a posterior.
fn identifiability_text(id: &Identifiability) -> String {
    let names = ["f_ss", "f_sb", "f_sw"];
    let mut s = format!(
        "within the noise floor of the best: {} evaluations\n",
        id.within_noise
    );
    for k in 0..3 {
        let [lo, hi] = id.ranges[k];
        s += &format!(
            "  {}: {:.4} .. {:.4} ({:.0} % of the search range)\n",
            names[k],
            lo,
            hi,
            100.0 * id.relative_ranges[k]
        );
    }
    s += &format!("  ({})\n", id.note);
    if !id.poorly_determined.is_empty() {
        s += &format!("poorly determined: {}\n", id.poorly_determined.join(", "));
    }
    s
}

/// Hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A human summary of a report: with a posterior it leads with the posterior's answer.
pub fn summary_text(r: &Report) -> String {
    let names = ["f_ss", "f_sb", "f_sw"];
    let mut s = String::new();
    if let Some(Headline {
        friction,
        source,
        intervals: Some(intervals),
        level: Some(level),
    }) = &r.headline
    {
        s += &format!(
            "friction ({source}, {:.0} % credible intervals):\n",
            100.0 * level
        );
        for k in 0..3 {
            let [lo, hi] = intervals[k];
            s += &format!(
                "  {} = {:.4}  ({:.4} .. {:.4})\n",
                names[k], friction.0[k], lo, hi
            );
        }
    }
    let f = r.best.friction;
    s += &format!(
        "best evaluation: f_ss = {:.4}, f_sb = {:.4}, f_sw = {:.4}\nRMS of A/A0: {:.5} (objective {:.3e}); mean over {} packing seeds {:.3e}\nnoise floor (spread over seeds): {:.3e} (std {:.3e})\n",
        f.0[0], f.0[1], f.0[2], r.best.rms, r.best.objective, r.noise_floor.seeds.len(), r.noise_floor.mean, r.noise_floor.spread, r.noise_floor.std
    );
    if r.best
        .contributions
        .iter()
        .any(|c| c.observable != Observable::Area)
    {
        s += "contributions to the objective (RMS in the observable's unit, and over its sigma):\n";
        for c in &r.best.contributions {
            s += &format!(
                "  {} deg {:<8} {:>4} values  RMS {:.4} {:<3}  RMS/sigma {:.2}  objective {:.3e}\n",
                c.angle,
                c.observable.name(),
                c.points,
                c.rms,
                c.observable.unit(),
                c.normalised_rms,
                c.objective
            );
        }
    }
    if r.posterior.is_some() {
        // the posterior answers; the sampled ranges are a secondary reading
        let [a, b, c] = r.identifiability.relative_ranges.map(|w| 100.0 * w);
        s += &format!(
            "runs within the noise floor of the best evaluation: {} spanning {a:.0}/{b:.0}/{c:.0} % of the range (report.json identifiability)\n",
            r.identifiability.within_noise
        );
    } else {
        s += &identifiability_text(&r.identifiability);
    }
    if let Some(p) = &r.posterior {
        s += &format!(
            "posterior ({:.0} % credible intervals; uniform prior on the bounds):\n",
            100.0 * p.level
        );
        for k in 0..3 {
            let [lo, hi] = p.intervals[k];
            s += &format!(
                "  {}: {:.4} .. {:.4} ({:.0} % of the search range), mean {:.4}, MAP {:.4}\n",
                names[k],
                lo,
                hi,
                100.0 * p.relative_widths[k],
                p.mean[k],
                p.map[k]
            );
        }
        if !p.poorly_determined.is_empty() {
            s += &format!(
                "  poorly determined (interval over a third of the range): {}\n",
                p.poorly_determined.join(", ")
            );
        }
        if let Some(widths) = p.relative_widths_on_mean {
            let [a, b, c] = widths.map(|w| 100.0 * w);
            s += &format!(
                "  on the surrogate's mean, its uncertainty left out: {a:.0}/{b:.0}/{c:.0} % of the range\n"
            );
        }
        if surrogate_bound(p) {
            s += &format!("  ({})\n", unexplored_hint(r.refinement.is_some()));
        }
        if !p.noise.is_empty() {
            s += "  likelihood noise (measurement and packing sigma together; correlated \
                  residuals counted as fewer points):\n";
        }
        for n in &p.noise {
            s += &format!(
                "    {} deg {:<8} sigma {:.4} {:<3} (measurement {:.4}, packing {:.4})  {:.1} effective of {} points  best RMS/sigma {:.2}\n",
                n.angle,
                n.observable.name(),
                n.sigma,
                n.observable.unit(),
                n.measurement_sigma,
                n.packing_sigma,
                n.effective_points,
                n.points,
                n.best_rms / n.sigma
            );
            if let (Some(k), Some(lab)) = (n.lab_repeats, n.lab_sigma) {
                s += &format!(
                    "      (measurement: the scatter of the mean of {k} lab repeats, {lab:.4} each; packing: the simulated side only)\n"
                );
            }
            // capped: the effective points are the common-mode count, below the point count
            if let Some(c) = n
                .common_mode_points
                .filter(|&c| c <= n.effective_points && c < n.points as f64)
            {
                s += &format!(
                    "      (capped: the packings shift these points together, as {c:.1} independent ones)\n"
                );
            }
        }
    }
    if let Some(log) = &r.search_log {
        s += &format!("search ended: {}\n", log.stopped_by);
    }
    if let Some(refinement) = &r.refinement {
        let runs = r
            .evaluations
            .iter()
            .filter(|e| e.stage == Stage::Posterior)
            .count();
        s += &format!(
            "posterior refinement: {runs} runs where the likelihood was least certain, in {} batches; ended: {}\n",
            refinement.batches.len(),
            refinement.stopped_by
        );
    }
    if r.config.search.ensemble > 1 {
        s += &format!(
            "ensemble of {} packings per candidate: {} DEM runs\n",
            r.config.search.ensemble, r.dem_runs
        );
    }
    s += &format!(
        "{} evaluations, {:.1} run-equivalents ({} reused, {} stopped early saving about {} steps) in {:.1} s\n",
        r.evaluations.len(),
        r.run_equivalents,
        r.reused,
        r.stopped_early,
        r.steps_saved_by_early_stopping,
        r.wall_seconds
    );
    if let Some(v) = &r.validation {
        s += &format!(
            "validation on the held-out angle (held out of the calibration): {}",
            crate::predict::summary_text(v)
        );
    }
    s
}

/// True when the surrogate's uncertainty, not the likelihood, makes most of the posterior's
/// width: the integrated widths exceed those on the surrogate's mean by half or more.
pub fn surrogate_bound(p: &posterior::Posterior) -> bool {
    let sum = |w: [f64; 3]| w.iter().sum::<f64>();
    p.relative_widths_on_mean
        .is_some_and(|on_mean| sum(p.relative_widths) > 1.5 * sum(on_mean))
}

/// What to do when the intervals are wide mostly where no run has been made
/// ([`surrogate_bound`]), with or without a refinement already run.
pub fn unexplored_hint(refined: bool) -> &'static str {
    if refined {
        "the intervals are still wide mostly where no run has been made: more posterior.evaluations would narrow them"
    } else {
        "the intervals are wide mostly where no run has been made: posterior.evaluations (--posterior-evaluations) spends runs there"
    }
}
