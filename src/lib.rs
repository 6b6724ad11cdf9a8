//! # flumecal
//!
//! Finds the contact friction coefficients (sphere-sphere, sphere-base, sphere-wall) with
//! which a discrete-element simulation reproduces a laboratory granular avalanche down a
//! tilted flume, then runs the calibrated simulation forward and measures it the way the
//! lab does (Yang, Chen, Chang & Hsieh, "Choice of Discrete Element Simulation Contact Model
//! Parameter to Reproduce Laboratory Surface Avalanche").
//!
//! The modules follow the mission:
//! - [`contact`]: linear spring-dashpot constants from material data (Hertz time, restitution,
//!   Mindlin), per pair kind;
//! - [`flume`]: the scene (reservoir, gate, flume, materials; TOML), its walls and gravity;
//! - [`packing`]: filling the reservoir (pour, settle, level), packing CSV, LAMMPS import;
//! - [`engine`]: the soft-sphere DEM engine (neighbour lists, contact forces, integration);
//! - [`simulate`]: forward runs with their probes, frames, checkpoints and summary;
//! - [`measure`]: what the lab measures (projected area, PTV profiles, tracers, the front),
//!   on frames and in memory;
//! - [`predict`]: forward runs at posterior draws, bands and their check against measurements;
//! - [`calibrate`]: the calibration (strategies, surrogate, posterior, local and Slurm runners,
//!   the report);
//! - [`serve`]: the HTTP service and its dashboard;
//! - [`commands`]: the work behind each CLI subcommand (`main.rs` only parses arguments);
//! - [`plot`]: SVG plots; [`vtk`]: frames for ParaView; [`progress`]: progress bars;
//! - [`io`]: atomic writes, strict CSV tables, locks, the Ctrl-C flag; [`rng`]: the seeded
//!   generator; [`error`]: the library's error type.
#![warn(missing_docs)]
// Every unsafe operation sits in an unsafe block with a SAFETY comment, also in unsafe fns.
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]
// Loops over the three friction coefficients or the three axes read best with an index.
#![allow(clippy::needless_range_loop)]

pub mod calibrate;
pub mod commands;
pub mod contact;
pub mod engine;
pub mod error;
pub mod flume;
pub mod io;
pub mod measure;
pub mod packing;
pub mod plot;
pub mod predict;
pub mod progress;
pub mod rng;
pub mod serve;
pub mod simulate;
pub mod vtk;

pub use error::{Error, Result};
