//! The engine's settings and its per-pass clocks.

use serde::{Deserialize, Serialize};

/// Settings of the integrator and the safety checks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EngineSettings {
    /// Time step (s).
    pub time_step: f64,
    /// Gravity vector (m/s^2).
    pub gravity: [f64; 3],
    /// Verlet skin as a fraction of the largest diameter (-); the default 0.05 was chosen by
    /// timing the full flume (benches/PERFORMANCE.md, "Measurements behind the constants").
    pub skin_fraction: f64,
    /// Spheres whose centre leaves this box [min, max] (m) are removed; `None` keeps all.
    pub keep_region: Option<[[f64; 3]; 2]>,
    /// Largest overlap allowed, as a fraction of the diameter, before the run is stopped (-).
    pub max_overlap_fraction: f64,
    /// Steps between health checks (NaN, overlap, escaped spheres, energy).
    pub check_every: u64,
}

impl Default for EngineSettings {
    fn default() -> Self {
        EngineSettings {
            time_step: 2e-6,
            gravity: [0.0, -9.81, 0.0],
            skin_fraction: 0.05,
            keep_region: None,
            max_overlap_fraction: 0.05,
            check_every: 200,
        }
    }
}

/// Wall-clock seconds spent in each pass of the step loop since the simulation was made (or
/// restored), for profiling; not part of the state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PassTimes {
    /// Half kick and drift, where a step does it on its own (s; within `run_steps` and
    /// `run_until` it is mostly done in the gather pass and counted there).
    pub drift: f64,
    /// Neighbour-list rebuilds, removal and spatial sort (s).
    pub rebuild: f64,
    /// Sphere-sphere pair pass (s).
    pub pairs: f64,
    /// Cross lists, walls, second half kick and the next step's drift where fused (s).
    pub gather: f64,
    /// Sphere slots that a thread gathered only after waiting for the earlier threads' pairs,
    /// which reach into them (summed over passes; see `fused_pass`).
    pub handed_over: u64,
    /// Sphere slots that a thread gathered for another that had not got to them yet (summed
    /// over passes; see `fused_pass`).
    pub stolen: u64,
}

impl PassTimes {
    /// The time spent since `earlier` was read.
    pub fn since(&self, earlier: &PassTimes) -> PassTimes {
        PassTimes {
            drift: self.drift - earlier.drift,
            rebuild: self.rebuild - earlier.rebuild,
            pairs: self.pairs - earlier.pairs,
            gather: self.gather - earlier.gather,
            handed_over: self.handed_over - earlier.handed_over,
            stolen: self.stolen - earlier.stolen,
        }
    }
}

impl std::fmt::Display for PassTimes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "seconds per pass: drift {:.2}, rebuild {:.2}, pairs {:.2}, gather {:.2}",
            self.drift, self.rebuild, self.pairs, self.gather
        )
    }
}
