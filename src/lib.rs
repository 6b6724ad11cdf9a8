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
//! - [`engine`]: the soft-sphere DEM engine (neighbour lists, contact forces, integration);
//! - [`io`]: atomic writes, strict CSV tables, locks, the Ctrl-C flag;
//! - [`calibrate`]: the calibration (strategies, surrogate, posterior, local and Slurm runners);
//! - [`serve`]: the HTTP service and its dashboard.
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
pub mod progress;
pub mod rng;
pub mod serve;
pub mod simulate;
pub mod vtk;

pub use error::{Error, Result};
