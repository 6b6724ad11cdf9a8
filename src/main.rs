//! The `flumecal` command line: parses arguments and calls the library.

use clap::{Parser, Subcommand};
use flumecal::commands;
use flumecal::contact::Friction;
use flumecal::error::exit_code;
use flumecal::measure::{profiles::ProfileSettings, trajectories::TrajectorySettings};
use flumecal::simulate::ForwardOptions;
use std::path::PathBuf;
use std::process::ExitCode;

/// Calibrate DEM contact friction against a laboratory granular avalanche, then run it forward.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the derived contact constants per pair kind.
    Contact {
        /// Scene TOML file (default: the paper's flume and spheres).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Pour, settle and level a packing in the closed reservoir.
    Fill {
        /// Tilt (degrees), overriding the scene's.
        #[arg(long, allow_negative_numbers = true)]
        angle: Option<f64>,
        /// Random seed of the pour.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output packing CSV (a JSON record is written beside it).
        #[arg(long)]
        out: PathBuf,
        /// Scene TOML file.
        #[arg(long)]
        scene: Option<PathBuf>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Convert a LAMMPS data file (atom style sphere) into a packing CSV in the flume frame.
    ImportLammps {
        /// LAMMPS data file.
        input: PathBuf,
        /// Output packing CSV.
        #[arg(long)]
        out: PathBuf,
        /// Scene TOML file (its reservoir is checked).
        #[arg(long)]
        scene: Option<PathBuf>,
    },
    /// Run the avalanche forward from a packing.
    Simulate {
        /// Tilt (degrees), overriding the scene's.
        #[arg(long, allow_negative_numbers = true)]
        angle: Option<f64>,
        /// Packing CSV (from `fill` or `import-lammps`).
        #[arg(long)]
        packing: PathBuf,
        /// Friction f_ss,f_sb,f_sw, each in [0, 2].
        #[arg(long, conflicts_with = "report", value_parser = commands::parse_friction)]
        friction: Option<Friction>,
        /// Take the scene and friction from a calibration report.json (`--scene` overrides
        /// its scene; `--angle` chooses among its angles).
        #[arg(long)]
        report: Option<PathBuf>,
        /// End time (s after the gate opens).
        #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
        until: f64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Scene TOML file.
        #[arg(long)]
        scene: Option<PathBuf>,
        /// A(t)/A0 sampling interval (s).
        #[arg(long, default_value_t = 0.005)]
        sample_interval: f64,
        /// Times (s) of PTV frame pairs, comma-separated.
        #[arg(long, default_value = "0.1,0.2,0.3", value_delimiter = ',')]
        ptv_times: Vec<f64>,
        /// PTV interval Delta_T (s).
        #[arg(long, default_value_t = 0.002)]
        ptv_interval: f64,
        /// Interval of frames for trajectories (s); 0 writes none.
        #[arg(long, default_value_t = 0.01)]
        frame_interval: f64,
        /// Interval of VTK (.vtp) snapshots for ParaView (s); 0 writes none.
        #[arg(long, default_value_t = 0.0)]
        vtk_interval: f64,
        /// Measured A(t)/A0 curve to plot against.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Write no frames at all (no PTV pairs, no trajectory frames): A(t) only.
        #[arg(long)]
        no_frames: bool,
        /// Run to --until even when the reservoir is empty or nothing moves.
        #[arg(long)]
        no_early_stop: bool,
        /// Clear an --out folder that holds another run (only the files simulate writes).
        #[arg(long)]
        force: bool,
        /// Threads of the run (0 = one per core); 1 is faster when other work keeps the
        /// cores busy.
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Find (f_ss, f_sb, f_sw) that reproduce measured A(t)/A0 curves.
    Calibrate {
        /// Tilt (degrees) of a measured curve; repeat with --data for a joint calibration.
        #[arg(long, allow_negative_numbers = true)]
        angle: Vec<f64>,
        /// Measured curve CSV `t,area_ratio[,sigma]`, one per --angle, in the same order;
        /// repeated experiments at one angle as a comma-separated list (`r1.csv,r2.csv,r3.csv`).
        #[arg(long)]
        data: Vec<String>,
        /// Calibration TOML (scene, bounds, search, packing seeds, targets).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Output folder: evaluations, packings, report.json, plots. Rerun to resume.
        #[arg(long)]
        out: PathBuf,
        /// Settings that override the config's.
        #[command(flatten)]
        overrides: commands::CalibrateOverrides,
        /// No progress bars.
        #[arg(long)]
        quiet: bool,
    },
    /// Predict an experiment from a calibration's posterior: forward runs at posterior draws
    /// on several packings, the median and 5-95 % band of every observable, and, with
    /// measured files, how many measured points fall inside.
    Predict {
        /// The calibration's report.json.
        #[arg(long)]
        report: PathBuf,
        /// Tilt (degrees) to predict: a calibrated angle or another one (e.g. held out).
        #[arg(long, allow_negative_numbers = true)]
        angle: f64,
        /// Output folder: runs (resumable), band CSVs and SVGs, prediction.json.
        #[arg(long)]
        out: PathBuf,
        /// Posterior draws (1: the report's headline point alone).
        #[arg(long, default_value_t = 16)]
        samples: usize,
        /// Packings per draw.
        #[arg(long, default_value_t = 2)]
        packings: usize,
        /// Measured A(t)/A0 CSV (repeats as a comma-separated list); without it A(t) is
        /// predicted every 0.01 s to --until.
        #[arg(long)]
        data: Option<String>,
        /// End time (s) without --data (default: the calibration's first curve's end).
        #[arg(long)]
        until: Option<f64>,
        /// Measurements beyond A(t) and the runner.
        #[command(flatten)]
        options: commands::PredictOptions,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Serve calibrations over HTTP: an API and a browser dashboard.
    Serve {
        /// Address to listen on; anything but loopback needs --token.
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: std::net::SocketAddr,
        /// State folder: one subfolder per calibration.
        #[arg(long)]
        dir: PathBuf,
        /// Secret the API requires as `Authorization: Bearer <token>`.
        #[arg(long)]
        token: Option<String>,
        /// Calibrations run at once; the rest wait in the queue.
        #[arg(long, default_value_t = 1)]
        max_running: usize,
    },
    /// Run one evaluation of a cluster task (written by `calibrate --runner slurm`).
    Evaluate {
        /// Job file `<out>/jobs/<key>.json`.
        #[arg(long)]
        job: PathBuf,
    },
    /// Bulk velocity depth profiles from a run's frames.
    Profiles {
        /// Run folder written by `simulate`.
        #[arg(long)]
        run: PathBuf,
        /// Stations x (m).
        #[arg(long, default_value = "0.08,0.16,0.24", value_delimiter = ',')]
        x: Vec<f64>,
        /// Times t (s).
        #[arg(long, default_value = "0.1,0.2,0.3", value_delimiter = ',')]
        t: Vec<f64>,
        /// Measured profiles CSV `t,x,y,u`.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Follow measured tracers through a run.
    Trajectories {
        /// Run folder written by `simulate`.
        #[arg(long)]
        run: PathBuf,
        /// Tracers CSV `id,t,x,y`.
        #[arg(long)]
        tracers: PathBuf,
        /// End of the window (s).
        #[arg(long, default_value_t = 0.45)]
        until: f64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
}

fn run(cli: Cli) -> anyhow::Result<()> {
    flumecal::io::install_interrupt_handler();
    match cli.command {
        Command::Contact { config, json } => {
            let scene = commands::load_scene(config.as_deref(), None)?;
            if json {
                let (rows, dt) = commands::contact_rows(&scene);
                println!(
                    "{}",
                    serde_json::to_string_pretty(
                        &serde_json::json!({ "pairs": rows, "time_step": dt })
                    )?
                );
            } else {
                print!("{}", commands::contact_text(&scene));
            }
        }
        Command::Fill {
            angle,
            seed,
            out,
            scene,
            quiet,
        } => {
            let scene = commands::load_scene(scene.as_deref(), angle)?;
            let record = commands::fill(&scene, seed, &out, quiet)?;
            println!(
                "wrote {} ({} spheres, settled {:.3} s, surface {:.3} m above the base)",
                out.display(),
                scene.sphere_count(),
                record.settle_time,
                record.surface_height
            );
        }
        Command::ImportLammps { input, out, scene } => {
            let scene = commands::load_scene(scene.as_deref(), None)?;
            let n = commands::import_lammps(&input, &out, &scene)?;
            println!("wrote {} ({n} spheres)", out.display());
        }
        Command::Simulate {
            angle,
            packing,
            friction,
            report,
            until,
            out,
            scene,
            sample_interval,
            ptv_times,
            ptv_interval,
            frame_interval,
            vtk_interval,
            data,
            no_frames,
            no_early_stop,
            force,
            threads,
            quiet,
        } => {
            commands::use_threads(threads)?;
            let (scene, source) =
                commands::forward_scene(scene.as_deref(), angle, friction, report.as_deref())?;
            let options = ForwardOptions {
                until,
                sample_interval,
                ptv_times: if no_frames { Vec::new() } else { ptv_times },
                ptv_interval,
                frame_interval: (frame_interval > 0.0 && !no_frames).then_some(frame_interval),
                vtk_interval: (vtk_interval > 0.0).then_some(vtk_interval),
                stop_early: !no_early_stop,
                ..Default::default()
            };
            let f = scene.pairs.friction();
            eprintln!("friction: {f} ({source})");
            if let Some(w) = commands::packing_angle_warning(&packing, &scene) {
                eprintln!("warning: {w}");
            }
            let s = commands::simulate(&commands::SimulateRequest {
                scene: &scene,
                packing_path: &packing,
                friction_source: &source,
                options: &options,
                out: &out,
                data: data.as_deref(),
                quiet,
                force,
            })?;
            println!(
                "{}: t = {:.3} s, {} steps, {:.1} s wall, {:.3e} particle-steps/s, A/A0 = {:.4}, stopped: {}",
                out.display(),
                s.simulated_time,
                s.steps,
                s.wall_seconds,
                s.particle_steps_per_second,
                s.final_area_ratio.unwrap_or(f64::NAN),
                s.stop
            );
        }
        Command::Calibrate {
            angle,
            data,
            config,
            out,
            overrides,
            quiet,
        } => {
            let report =
                commands::calibrate(&angle, &data, config.as_deref(), &out, overrides, quiet)?;
            print!("{}", flumecal::calibrate::summary_text(&report));
            println!("report: {}", out.join("report.json").display());
        }
        Command::Predict {
            report,
            angle,
            out,
            samples,
            packings,
            data,
            until,
            options,
            quiet,
        } => {
            let request = options.request(report, angle, out, (samples, packings), data, until);
            let p = commands::predict(&request, options.runner, quiet)?;
            print!("{}", flumecal::predict::summary_text(&p));
            println!(
                "prediction: {}",
                request.out.join("prediction.json").display()
            );
        }
        Command::Serve {
            addr,
            dir,
            token,
            max_running,
        } => flumecal::serve::serve(flumecal::serve::ServeOptions {
            addr,
            dir,
            token,
            max_running,
        })?,
        Command::Evaluate { job } => {
            let r = commands::evaluate(&job)?;
            println!(
                "{}: {} in {:.1} s ({} steps){}",
                r.key,
                if r.complete {
                    "complete"
                } else if r.stopped_early {
                    "stopped early"
                } else {
                    "failed"
                },
                r.wall_seconds,
                r.steps,
                r.failed.map(|m| format!(": {m}")).unwrap_or_default()
            );
        }
        Command::Profiles {
            run,
            x,
            t,
            data,
            out,
        } => {
            let settings = ProfileSettings {
                xs: x,
                times: t,
                ..Default::default()
            };
            for f in commands::profiles(&run, &settings, data.as_deref(), &out)? {
                println!("wrote {}", f.display());
            }
        }
        Command::Trajectories {
            run,
            tracers,
            until,
            out,
        } => {
            let settings = TrajectorySettings {
                until,
                ..Default::default()
            };
            let (files, warning) = commands::trajectories(&run, &tracers, &settings, &out)?;
            for f in files {
                println!("wrote {}", f.display());
            }
            if let Some(w) = warning {
                eprintln!("warning: {w}");
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::from(exit_code::OK),
        Err(e) => {
            // flumecal errors carry their whole story (file, line, field, remedy)
            eprintln!("error: {e}");
            let code = e
                .chain()
                .find_map(|c| c.downcast_ref::<flumecal::Error>())
                .map_or(1, |fe| fe.exit_code());
            ExitCode::from(code)
        }
    }
}
