//! The objective a candidate is scored by, over every observable of every target.
//!
//! For each target (angle) with A(t) of n_A points and measurement sigma s_A, and other
//! observables k (profiles, tracers, front) of n_k values and sigma s_k:
//!
//! ```text
//! objective = sum over targets of  ms_A + s_A^2 * sum_k ms_k / s_k^2
//! ```
//!
//! with ms the mean square of simulated minus measured. Each observable enters as its mean
//! squared residual in units of its own sigma (so that A/A0, velocities in m/s and
//! positions in m add up, and an observable counts by what it measures, not by how densely
//! it is sampled), scaled by s_A^2 so that an A(t)-only objective is the mean square of A/A0
//! differences, as before. A run's running sum in A/A0 units is `sse_A + sum_k w_k sse_k`
//! with w_k = n_A s_A^2 / (n_k s_k^2) ([`weights`]): it only grows with simulated time,
//! which keeps early stopping exact. The posterior weighs each observable by its own noise
//! model (see `posterior`).

use crate::measure::observables::{Observable, Observations};
use serde::{Deserialize, Serialize};

/// All observables in the order of a target's `[area, profiles, tracers, front]` arrays.
pub const ALL: [Observable; 4] = [
    Observable::Area,
    Observable::Profiles,
    Observable::Tracers,
    Observable::Front,
];

/// The weights of the observables beyond A(t) (profiles, tracers, front) in a run's
/// running sum, for a target of `n_area` A(t) points and `sigmas` = [area, profiles,
/// tracers, front]; 0 for an absent observable.
pub fn weights(n_area: usize, sigmas: [f64; 4], obs: &Observations) -> [f64; 3] {
    let mut w = [0.0; 3];
    for (i, k) in Observable::EXTRA.into_iter().enumerate() {
        let n = obs.measured(k).len();
        if n > 0 {
            w[i] = n_area as f64 * sigmas[0].powi(2) / (n as f64 * sigmas[i + 1].powi(2));
        }
    }
    w
}

/// The share of one observable of one target in the best fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Contribution {
    /// Tilt (degrees).
    pub angle: f64,
    /// Which observable.
    pub observable: Observable,
    /// Measured values compared.
    pub points: usize,
    /// Measurement sigma used, in the observable's unit.
    pub sigma: f64,
    /// RMS of simulated minus measured, in the observable's unit.
    pub rms: f64,
    /// RMS over sigma (-): about 1 when the fit is as good as the measurement.
    pub normalised_rms: f64,
    /// Its part of the objective (A/A0 mean-square units).
    pub objective: f64,
}

/// The contributions of a target's observables for mean squares `ms` ([area, profiles,
/// tracers, front], own units squared) and `sigmas`; absent observables left out.
pub fn contributions(
    angle: f64,
    points: [usize; 4],
    ms: [f64; 4],
    sigmas: [f64; 4],
) -> Vec<Contribution> {
    (0..4)
        .filter(|&i| points[i] > 0)
        .map(|i| Contribution {
            angle,
            observable: ALL[i],
            points: points[i],
            sigma: sigmas[i],
            rms: ms[i].sqrt(),
            normalised_rms: ms[i].sqrt() / sigmas[i],
            objective: sigmas[0].powi(2) * ms[i] / sigmas[i].powi(2),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::front::FrontPoint;

    #[test]
    fn weighted_sum_is_the_objective_in_area_units() {
        // 10 A(t) points, sigma 0.01; 4 front points, sigma 0.002 m
        let obs = Observations {
            front: (1..=4)
                .map(|i| FrontPoint {
                    t: 0.1 * i as f64,
                    x_front: 0.3,
                    sigma: None,
                    line: 0,
                })
                .collect(),
            ..Observations::default()
        };
        let sigmas = [0.01, 0.05, 0.004, 0.002];
        let w = weights(10, sigmas, &obs);
        assert_eq!(w[0], 0.0);
        assert_eq!(w[1], 0.0);
        // front residuals of 0.002 m (one sigma) each: sse 4 * 4e-6
        let (sse_area, sse_front) = (10.0 * 1e-4, 4.0 * 4e-6);
        let objective = (sse_area + w[2] * sse_front) / 10.0;
        // ms_A = 1e-4 (one sigma), the front one sigma too: 1e-4 + 0.01^2 * 1
        assert!((objective - 2e-4).abs() < 1e-15, "{objective}");
        let c = contributions(19.0, [10, 0, 0, 4], [1e-4, 0.0, 0.0, 4e-6], sigmas);
        assert_eq!(c.len(), 2);
        assert!((c[1].normalised_rms - 1.0).abs() < 1e-12);
        assert!((c[0].objective + c[1].objective - objective).abs() < 1e-15);
    }
}
