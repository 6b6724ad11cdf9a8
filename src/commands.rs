//! The work behind each subcommand, so that `main.rs` only parses arguments.

use crate::contact::{ContactTable, Friction, PairKind};
use crate::error::{Error, Result};
use crate::flume::Scene;
use crate::measure::{curve, profiles, trajectories};
use crate::packing;
use crate::simulate::{self, ForwardOptions, StopReason, Summary};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Loads the scene file, or the paper's scene, and applies an angle override.
pub fn load_scene(path: Option<&Path>, angle: Option<f64>) -> Result<Scene> {
    let mut scene = match path {
        Some(p) => Scene::from_file(p)?,
        None => Scene::default(),
    };
    if let Some(a) = angle {
        crate::flume::validate_angle("--angle", a)?;
        scene.angle = a;
    }
    scene.validate()?;
    Ok(scene)
}

/// Runs this process's simulations on `threads` threads (0 = one per core; more than the
/// machine's cores is an error). Call before anything else uses rayon.
pub fn use_threads(threads: usize) -> Result<()> {
    crate::engine::team::threads_for("--threads", threads)?;
    // 0 lets rayon choose: RAYON_NUM_THREADS, else one per core
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(|e| Error::config("--threads", e.to_string()))
}

/// Parses `f_ss,f_sb,f_sw` (see [`Friction`]'s `FromStr`).
pub fn parse_friction(text: &str) -> Result<Friction> {
    text.parse()
}

/// One row of `flumecal contact`.
#[derive(Debug, Clone, Serialize)]
pub struct ContactRow {
    /// Pair kind.
    pub kind: PairKind,
    /// k_n (N/m).
    pub normal_stiffness: f64,
    /// c_n (N s/m).
    pub normal_damping: f64,
    /// zeta (-).
    pub damping_ratio: f64,
    /// Contact duration (s).
    pub contact_time: f64,
    /// Restitution (-).
    pub restitution: f64,
    /// Friction (-).
    pub friction: f64,
    /// k_t at F_n = m g (N/m).
    pub tangential_stiffness_at_weight: f64,
    /// Largest stable time step (s).
    pub max_time_step: f64,
}

/// The derived constants per pair kind, and the scene's time step.
pub fn contact_rows(scene: &Scene) -> (Vec<ContactRow>, f64) {
    let table: ContactTable = scene.contact_table();
    let weight = scene.sphere_mass() * crate::flume::GRAVITY;
    let rows = table
        .kinds
        .values()
        .map(|p| ContactRow {
            kind: p.kind,
            normal_stiffness: p.normal_stiffness,
            normal_damping: p.normal_damping,
            damping_ratio: p.damping_ratio,
            contact_time: p.contact_time,
            restitution: p.restitution,
            friction: p.friction,
            tangential_stiffness_at_weight: p.tangential_stiffness(weight),
            max_time_step: p.max_stable_time_step(),
        })
        .collect();
    (rows, scene.time_step())
}

/// Text table of [`contact_rows`].
pub fn contact_text(scene: &Scene) -> String {
    let (rows, dt) = contact_rows(scene);
    let mut s = format!(
        "{:<14} {:>11} {:>10} {:>8} {:>10} {:>6} {:>6} {:>13} {:>11}\n",
        "pair",
        "k_n [N/m]",
        "c_n [Ns/m]",
        "zeta",
        "tau [s]",
        "e",
        "f",
        "k_t(mg) [N/m]",
        "dt_max [s]"
    );
    for r in rows {
        s += &format!(
            "{:<14} {:>11.4e} {:>10.4} {:>8.5} {:>10.4e} {:>6.3} {:>6.3} {:>13.4e} {:>11.3e}\n",
            r.kind.name(),
            r.normal_stiffness,
            r.normal_damping,
            r.damping_ratio,
            r.contact_time,
            r.restitution,
            r.friction,
            r.tangential_stiffness_at_weight,
            r.max_time_step
        );
    }
    let rule = match scene.time_step {
        Some(_) => "the scene's time_step".to_string(),
        None => format!(
            "shortest contact duration / {}",
            crate::flume::STEPS_PER_CONTACT
        ),
    };
    s += &format!("time step: {dt:.4e} s ({rule})\n");
    s
}

/// `flumecal fill`: pours, settles and writes a packing (CSV + JSON record).
pub fn fill(scene: &Scene, seed: u64, out: &Path, quiet: bool) -> Result<packing::PackingRecord> {
    crate::io::check_writable(out)?;
    let (p, record) = packing::fill(scene, seed, quiet)?;
    packing::write(out, &p, Some(&record))?;
    Ok(record)
}

/// `flumecal import-lammps`: converts a LAMMPS data file into a packing CSV.
pub fn import_lammps(input: &Path, out: &Path, scene: &Scene) -> Result<usize> {
    let p = packing::import_lammps(input)?;
    p.validate(input, scene)?;
    packing::write(out, &p, None)?;
    Ok(p.len())
}

/// A warning when the packing at `packing_path` was settled (by `fill`, per its JSON
/// record) at another angle than `scene`'s: the run then starts from a packing that is not at
/// rest under its gravity. None without a readable record.
pub fn packing_angle_warning(packing_path: &Path, scene: &Scene) -> Option<String> {
    let record = packing::read_record(packing_path).ok().flatten()?;
    let (settled, run) = (record.scene.angle, scene.angle);
    ((settled - run).abs() > 1e-9).then(|| {
        format!(
            "{} was settled at {settled} degrees and this run tilts it to {run}; a packing \
             settled at {run} (`flumecal fill --angle {run}`) starts at rest",
            packing_path.display()
        )
    })
}

/// What `flumecal simulate` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct SimulateRequest<'a> {
    /// The scene, friction included.
    pub scene: &'a Scene,
    /// The packing file.
    pub packing_path: &'a Path,
    /// Where the friction came from, in words (printed and recorded in summary.json).
    pub friction_source: &'a str,
    /// Times, intervals, what to write.
    pub options: &'a ForwardOptions,
    /// The run folder.
    pub out: &'a Path,
    /// A measured curve to plot against.
    pub data: Option<&'a Path>,
    /// No progress bar.
    pub quiet: bool,
    /// Clear a run folder that holds another run.
    pub force: bool,
}

/// `flumecal simulate`: a forward run into `out`, with an A(t)/A0 plot (against `data` if given).
pub fn simulate(request: &SimulateRequest) -> Result<Summary> {
    let SimulateRequest {
        scene,
        packing_path,
        friction_source,
        options,
        out,
        data,
        quiet,
        force,
    } = *request;
    // every refusal before the run folder is touched: a refused run writes nothing
    options.validate()?;
    let measured = data.map(curve::read_area_curve).transpose()?;
    let packing = packing::read(packing_path, scene)?;
    packing.check_count(packing_path, scene)?;
    simulate::check_run_folder(out, scene, packing_path, options, force)?;
    let inputs = simulate::RunInputs {
        scene,
        packing: &packing,
        packing_path,
        friction_source,
    };
    let result = simulate::run_forward(&inputs, options, out, quiet);
    // the plot is drawn from what was written, also after a failure
    let area = read_area_samples(&out.join("area.csv"))?;
    let measured_points = measured.as_ref().map(|c| c.points());
    crate::plot::plot_area(
        &out.join("area.svg"),
        &area,
        measured_points.as_deref(),
        None,
        &format!("A(t)/A0, {} degrees", scene.angle),
    )?;
    result
}

/// (t, area_ratio) of an `area.csv` written by `simulate`.
pub fn read_area_samples(path: &Path) -> Result<Vec<(f64, f64)>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let t = crate::io::read_table(
        path,
        &["t", "area_ratio"],
        &["in_reservoir", "count_ratio", "x_front"],
    )?;
    let (ct, ca) = (
        t.column("t").unwrap_or(0),
        t.column("area_ratio").unwrap_or(1),
    );
    Ok(t.rows.iter().map(|(_, r)| (r[ct], r[ca])).collect())
}

/// `flumecal profiles`: depth profiles from a run's frames, optionally against measurements.
pub fn profiles(
    run: &Path,
    settings: &profiles::ProfileSettings,
    data: Option<&Path>,
    out: &Path,
) -> Result<Vec<PathBuf>> {
    let measured = data.map(profiles::read_measured_profiles).transpose()?;
    let settings = match &measured {
        Some(m) => settings.clone().including(m),
        None => settings.clone(),
    };
    if let Some(summary) = run_summary(run)? {
        let end = summary.scene.flume_end();
        if let Some(x) = settings.xs.iter().find(|x| !(0.0..=end).contains(*x)) {
            return Err(Error::config(
                "--x",
                format!(
                    "station x = {x} m (from --x or the measured profiles) lies outside the \
                     run's flume, which spans 0 to {end} m"
                ),
            ));
        }
    }
    let rows = profiles::simulated_profiles(run, &settings)?;
    let comparison = measured
        .as_ref()
        .map(|m| profiles::compare_profiles(&rows, m));
    let mut files = profiles::write_profiles_csv(out, &rows, comparison.as_deref())?;
    let svg = out.join("profiles.svg");
    crate::plot::plot_profiles(
        &svg,
        &rows,
        measured.as_deref(),
        "bulk velocity depth profiles",
    )?;
    files.push(svg);
    Ok(files)
}

/// The `summary.json` of a forward run in folder `run` (None without one).
fn run_summary(run: &Path) -> Result<Option<Summary>> {
    let path = run.join("summary.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = crate::io::read_text(&path)?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| Error::input(&path, e.line(), "summary", e.to_string()))
}

/// `flumecal trajectories`: follows tracers through a run's frames.
/// Returns the files written, and a warning when the run's frames end before
/// `settings.until` (saying why, from the run's summary.json, and what to rerun).
pub fn trajectories(
    run: &Path,
    tracers: &Path,
    settings: &trajectories::TrajectorySettings,
    out: &Path,
) -> Result<(Vec<PathBuf>, Option<String>)> {
    let tracers = trajectories::read_tracers(tracers)?;
    let frames = run.join("frames");
    let tracks = trajectories::follow_tracers(&frames, &tracers, settings)?;
    let last_frame = crate::measure::frames::list_frames(&frames)?
        .last()
        .map_or(0.0, |(t, _)| *t);
    let mut files = trajectories::write_trajectories_csv(out, &tracks)?;
    let svg = out.join("trajectories.svg");
    crate::plot::plot_trajectories(&svg, &tracks, Some(&tracers), "tracer trajectories")?;
    files.push(svg);
    let until = settings.until;
    if last_frame + settings.frame_tolerance >= until {
        return Ok((files, None));
    }
    let summary = run_summary(run)?;
    let stop = summary.as_ref().map(|s| s.stop);
    let reached = summary.map_or(last_frame, |s| s.simulated_time);
    let why = match stop {
        Some(stop @ (StopReason::ReservoirEmpty | StopReason::AtRest)) => format!(
            "the run stopped early ({stop}); rerun simulate with --no-early-stop --until \
             {until}"
        ),
        _ if reached + settings.frame_tolerance < until => {
            format!("the run ended at {reached:.4} s; rerun simulate with --until {until}")
        }
        _ => "the run's --frame-interval puts no later frame before its end".to_string(),
    };
    let warning = format!(
        "the run's frames end at {last_frame} s, before --until {until} s, and the \
         trajectories with them: {why}"
    );
    Ok((files, Some(warning)))
}

/// The scene of a forward run and where its friction comes from: from `--scene` (or the
/// default scene) with `--angle` and `--friction`; with a calibration report, the report's
/// own scene (or `--scene`) with its headline friction (the posterior median where it has a
/// posterior, else its best evaluation), at the report's calibrated angle (`--angle` when it
/// has several).
pub fn forward_scene(
    scene: Option<&Path>,
    angle: Option<f64>,
    friction: Option<Friction>,
    report: Option<&Path>,
) -> Result<(Scene, String)> {
    let Some(report) = report else {
        let scene = load_scene(scene, angle)?;
        return match friction {
            Some(f) => Ok((scene.with_friction(f)?, "--friction".into())),
            None => Ok((
                scene,
                "the scene's defaults: give --friction or --report to choose".into(),
            )),
        };
    };
    let parsed = read_report(report)?;
    let (point, source) = match (parsed.headline, parsed.best) {
        (Some(h), _) => (h.friction, h.source),
        (None, Some(b)) => (b.friction, "best evaluation".to_string()),
        (None, None) => {
            return Err(Error::input(
                report,
                0,
                "best_evaluation.friction",
                "missing: is this a flumecal calibration report.json?",
            ))
        }
    };
    let angle = report_angle(report, &parsed.config, angle)?;
    let scene = match scene {
        Some(path) => load_scene(Some(path), angle)?,
        None => scene_of_report(report, parsed.config, angle)?,
    };
    Ok((
        scene.with_friction(point)?,
        format!("the {source} of {}", report.display()),
    ))
}

/// The parts of a calibration report.json that a forward run reads, typed (a report's other
/// fields are ignored, so any version's report with these fields is read).
#[derive(Debug, serde::Deserialize)]
struct ForwardReport {
    /// The friction the report answers with (reports since 0.7).
    headline: Option<ForwardHeadline>,
    /// The best evaluated run (`best` before 0.7).
    #[serde(alias = "best_evaluation")]
    best: Option<ForwardBest>,
    /// The configuration it was calibrated with.
    config: Option<ForwardConfig>,
}

/// `headline` of a report: its friction and where it comes from.
#[derive(Debug, serde::Deserialize)]
struct ForwardHeadline {
    friction: Friction,
    source: String,
}

/// `best` of a report: its friction, three numbers f_ss, f_sb, f_sw.
#[derive(Debug, serde::Deserialize)]
struct ForwardBest {
    friction: Friction,
}

/// `config` of a report: the calibrated angles and the scene.
#[derive(Debug, serde::Deserialize)]
struct ForwardConfig {
    #[serde(default)]
    targets: Vec<ForwardTarget>,
    /// Read as a [`Scene`] when it is needed, so that its errors name `config.scene`.
    scene: Option<serde_json::Value>,
}

/// One target of a report's config: its angle (degrees).
#[derive(Debug, serde::Deserialize)]
struct ForwardTarget {
    angle: f64,
}

/// A calibration report.json, parsed as far as a forward run needs it.
fn read_report(path: &Path) -> Result<ForwardReport> {
    let text = crate::io::read_text(path)?;
    serde_json::from_str(&text).map_err(|e| Error::input(path, e.line(), "report", e.to_string()))
}

/// The angle of a forward run from report `path`: `--angle` if given, else the report's one
/// calibrated angle (None when it lists none); several without `--angle` are an error.
fn report_angle(
    path: &Path,
    config: &Option<ForwardConfig>,
    angle: Option<f64>,
) -> Result<Option<f64>> {
    let angles: Vec<f64> = config
        .iter()
        .flat_map(|c| c.targets.iter().map(|t| t.angle))
        .collect();
    match (angle, angles.as_slice()) {
        (Some(a), _) => Ok(Some(a)),
        (None, []) => Ok(None),
        (None, [a]) => Ok(Some(*a)),
        (None, _) => {
            let list: Vec<String> = angles.iter().map(|a| a.to_string()).collect();
            Err(Error::config(
                "--angle",
                format!(
                    "{} calibrated the angles {}: choose one with --angle",
                    path.display(),
                    list.join(", ")
                ),
            ))
        }
    }
}

/// The scene a calibration report.json was calibrated on, at `angle` (or its own).
fn scene_of_report(
    path: &Path,
    config: Option<ForwardConfig>,
    angle: Option<f64>,
) -> Result<Scene> {
    let scene = config.and_then(|c| c.scene).ok_or_else(|| {
        Error::input(
            path,
            0,
            "config.scene",
            "missing: is this a flumecal calibration report.json? (or give --scene)",
        )
    })?;
    let mut scene: Scene = serde_json::from_value(scene)
        .map_err(|e| Error::input(path, 0, "config.scene", e.to_string()))?;
    if let Some(a) = angle {
        crate::flume::validate_angle("--angle", a)?;
        scene.angle = a;
    }
    scene.validate()?;
    Ok(scene)
}

/// Command-line settings that override a calibration config's (`calibrate`'s flags).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CalibrateOverrides {
    /// Measured velocity profiles CSV `t,x,y,u[,sigma]`, one per --angle in order (or none); repeated
    /// experiments as a comma-separated list.
    #[arg(long)]
    pub profiles: Vec<String>,
    /// Measured tracer paths CSV `id,t,x,y[,sigma]`, one per --angle in order (or none); repeated
    /// experiments as a comma-separated list.
    #[arg(long)]
    pub tracers: Vec<String>,
    /// Measured front positions CSV `t,x_front[,sigma]`, one per --angle in order (or none); repeated
    /// experiments as a comma-separated list.
    #[arg(long)]
    pub front: Vec<String>,
    /// Worker threads (0 = one per core; at most the number of cores), overriding the config.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Folder of ready packings `a{angle}_s{seed}.csv` (e.g. data/packings), overriding the config.
    #[arg(long)]
    pub packing_dir: Option<PathBuf>,
    /// Search strategy, overriding the config: grid-nm (the paper's grid + Nelder-Mead) or
    /// bayes (Gaussian-process surrogate with a posterior).
    #[arg(long, value_enum)]
    pub strategy: Option<crate::calibrate::strategy::StrategyKind>,
    /// Evaluation budget (search, repeats and posterior refinement), overriding the config.
    #[arg(long)]
    pub max_evaluations: Option<usize>,
    /// Evaluations of the budget held back for after the search, spent (with whatever the
    /// search left) where the posterior is least certain (`posterior.evaluations`),
    /// overriding the config.
    #[arg(long)]
    pub posterior_evaluations: Option<usize>,
    /// Where the runs execute: local (this machine's cores) or slurm (one job array per
    /// batch; the output folder and this binary must be on a filesystem the nodes share).
    #[arg(long, value_enum)]
    pub runner: Option<crate::calibrate::slurm::RunnerKind>,
    /// Slurm partition of the tasks.
    #[arg(long)]
    pub slurm_partition: Option<String>,
    /// Further sbatch arguments, e.g. "--time=00:30:00 --mem=1G".
    #[arg(long, allow_hyphen_values = true)]
    pub slurm_args: Option<String>,
    /// Calibrate into an --out folder that holds a calibration of other settings (its
    /// stored runs are reused where they match; its report is replaced).
    #[arg(long)]
    pub force: bool,
    /// Hold this target's angle out of the calibration and predict it from the posterior
    /// (`validation.hold_out`): the report records how its measurements fall in the band.
    #[arg(long, allow_negative_numbers = true)]
    pub hold_out: Option<f64>,
}

/// `flumecal calibrate`: assembles and validates the configuration, then calibrates.
pub fn calibrate(
    angles: &[f64],
    data: &[String],
    config: Option<&Path>,
    out: &Path,
    overrides: CalibrateOverrides,
    quiet: bool,
) -> Result<crate::calibrate::Report> {
    let CalibrateOverrides {
        profiles,
        tracers,
        front,
        workers,
        packing_dir,
        strategy,
        max_evaluations,
        posterior_evaluations,
        runner,
        slurm_partition,
        slurm_args,
        force,
        hold_out,
    } = overrides;
    use crate::calibrate::config::{CalibrationConfig, Files, Target};
    let mut cfg = match config {
        Some(p) => CalibrationConfig::from_file(p)?,
        None => CalibrationConfig::default(),
    };
    if angles.len() != data.len() {
        return Err(Error::config(
            "--angle/--data",
            format!(
                "{} angles but {} data files: give one --data after each --angle",
                angles.len(),
                data.len()
            ),
        ));
    }
    for (flag, files) in [
        ("--profiles", &profiles),
        ("--tracers", &tracers),
        ("--front", &front),
    ] {
        if !files.is_empty() && files.len() != angles.len() {
            return Err(Error::config(
                flag,
                format!(
                    "{} files for {} --angle: give one after each --angle, in the same order, or none",
                    files.len(),
                    angles.len()
                ),
            ));
        }
    }
    if !angles.is_empty() {
        cfg.targets = angles
            .iter()
            .zip(data)
            .enumerate()
            .map(|(k, (&angle, d))| Target {
                angle,
                data: Files::from_list(d),
                profiles: profiles.get(k).map(|f| Files::from_list(f)),
                tracers: tracers.get(k).map(|f| Files::from_list(f)),
                front: front.get(k).map(|f| Files::from_list(f)),
            })
            .collect();
    }
    if let Some(w) = workers {
        cfg.search.workers = w;
    }
    if packing_dir.is_some() {
        cfg.packing_dir = packing_dir;
    }
    if let Some(s) = strategy {
        cfg.search.strategy = s;
    }
    if let Some(n) = max_evaluations {
        cfg.search.max_evaluations = n;
    }
    if let Some(n) = posterior_evaluations {
        cfg.posterior.evaluations = Some(n);
    }
    if hold_out.is_some() {
        cfg.validation.hold_out = hold_out;
    }
    // the command line's values are checked as the config's are
    cfg.validate()?;
    use crate::calibrate::Silent;
    if let Some(kind) = runner {
        cfg.runner.kind = kind;
    }
    if slurm_partition.is_some() {
        cfg.runner.partition = slurm_partition;
    }
    if let Some(a) = slurm_args {
        cfg.runner.args = a;
    }
    let runner = runner_of(&cfg.runner, cfg.search.workers, out)?;
    crate::calibrate::calibrate_with(cfg, out, runner.as_ref(), quiet, &Silent, force)
}

/// The runner that `settings` ask for, with `out` the folder its jobs go to.
fn runner_of(
    settings: &crate::calibrate::slurm::SlurmSettings,
    workers: usize,
    out: &Path,
) -> Result<Box<dyn crate::calibrate::runner::Runner>> {
    use crate::calibrate::slurm::{RunnerKind, SlurmRunner};
    Ok(match settings.kind {
        RunnerKind::Local => Box::new(crate::calibrate::runner::LocalPool::new(workers)?),
        RunnerKind::Slurm => {
            // the tasks run this very binary: it must be where the nodes see it
            let binary =
                std::env::current_exe().map_err(|e| Error::io(Path::new("flumecal"), e))?;
            Box::new(SlurmRunner::new(out, &binary, settings.clone())?)
        }
    })
}

/// `predict`'s flags beyond the report, angle, draws and A(t).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PredictOptions {
    /// Measured velocity profiles CSV `t,x,y,u[,sigma]` (repeats comma-separated): predicted
    /// at their points.
    #[arg(long)]
    pub profiles: Option<String>,
    /// Measured tracer paths CSV `id,t,x,y[,sigma]` (repeats comma-separated).
    #[arg(long)]
    pub tracers: Option<String>,
    /// Measured front positions CSV `t,x_front[,sigma]` (repeats comma-separated).
    #[arg(long)]
    pub front: Option<String>,
    /// Where the runs execute (default: the calibration's runner).
    #[arg(long, value_enum)]
    pub runner: Option<crate::calibrate::slurm::RunnerKind>,
}

impl PredictOptions {
    /// The request these flags make with the others (`(samples, packings)`).
    pub fn request(
        &self,
        report: PathBuf,
        angle: f64,
        out: PathBuf,
        (samples, packings): (usize, usize),
        data: Option<String>,
        until: Option<f64>,
    ) -> crate::predict::PredictRequest {
        use crate::calibrate::config::Files;
        let files = |f: &Option<String>| f.as_deref().map(Files::from_list);
        crate::predict::PredictRequest {
            report,
            angle,
            out,
            samples,
            packings,
            data: files(&data),
            profiles: files(&self.profiles),
            tracers: files(&self.tracers),
            front: files(&self.front),
            until,
        }
    }
}

/// `flumecal predict`: forward runs at posterior draws with their bands, on the report's
/// runner unless `runner` says otherwise.
pub fn predict(
    request: &crate::predict::PredictRequest,
    runner: Option<crate::calibrate::slurm::RunnerKind>,
    quiet: bool,
) -> Result<crate::predict::Prediction> {
    let report = crate::predict::read_report(&request.report)?;
    let mut settings = report.config.runner.clone();
    if let Some(kind) = runner {
        settings.kind = kind;
    }
    let runner = runner_of(&settings, report.config.search.workers, &request.out)?;
    crate::predict::predict(request, runner.as_ref(), quiet)
}

/// `flumecal evaluate --job FILE`: one evaluation of a cluster task.
pub fn evaluate(job: &Path) -> Result<crate::calibrate::runner::RunResult> {
    crate::calibrate::slurm::evaluate_job_file(job)
}
