//! Posterior refinement: after the search, runs where the posterior is least certain.
//!
//! The posterior ([`super::posterior`]) is evaluated on a surrogate of the misfit and, where
//! the surrogate does not know the misfit, integrates over its uncertainty: a region is not
//! ruled out before a run has been made there. A search aimed at the minimum leaves most of
//! the box sparsely sampled, so its intervals are wide because the surrogate is unsure, not
//! because the data allow it (measured: calib/bayes19_profiles at full size has 90 %
//! intervals of 97/94/81 % of the range integrated, 60/80/40 % on the surrogate's mean; 40
//! refinement runs bring them to 49/81/62 %, calib/bayes19_refined).
//!
//! `posterior.evaluations` runs of the budget are therefore held back from the search and
//! spent afterwards (with whatever the search left unspent), batch by batch, where the likelihood's variance under the surrogate is
//! largest (the MAXVAR rule of Järvenpää et al. 2019, see
//! [`super::posterior::log_likelihood_variance`]): where weight may lie that no run has yet
//! confirmed or ruled out. Every batch refits the surrogate on every finished run with the
//! noise model of the current best (whose repeats give the packing noise); the points of a
//! batch follow one another by a kriging believer, as the search's do. A refinement run that
//! becomes the best is repeated on the other packings at the end: the repeats' share of the
//! budget stays in reserve for that (and is left unspent when the best stays).
//! Deterministic given the runs, so a resumed calibration asks for the same points and the
//! store answers them.

use super::posterior::{free_axes, gauss_hermite, log_likelihood_variance, to_friction};
use super::strategy::bayes::maximise;
use super::{Calibration, Evaluator, Stage};
use crate::calibrate::gp::Gp;
use crate::error::Result;
use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// What the posterior refinement did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Refinement {
    /// Each batch.
    pub batches: Vec<RefinementBatch>,
    /// Why it ended.
    pub stopped_by: String,
}

/// One batch of the posterior refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefinementBatch {
    /// Evaluations before the batch (repeats included).
    pub evaluations: usize,
    /// Points chosen.
    pub points: Vec<[f64; 3]>,
    /// ln of the likelihood's variance at the first point (the likelihood is exp(-misfit)).
    pub log_variance: f64,
    /// Surrogate noise sd, in ln(1 + misfit).
    pub noise_sd: f64,
    /// Surrogate length scales of the free coefficients (share of the range).
    pub lengths: Vec<f64>,
}

/// A batch of `q` points of the unit cube where the likelihood under `gp` (a surrogate of
/// ln(1 + misfit)) is most uncertain, each told the surrogate's mean before the next is
/// chosen (kriging believer). Returns the points and the ln variance at the first.
pub fn propose_refinement(gp: &Gp, q: usize, candidates: usize, seed: u64) -> (Vec<Vec<f64>>, f64) {
    let nodes = gauss_hermite(12);
    let mut rng = SplitMix64::new(seed);
    let mut model = gp.clone();
    let mut points = Vec::with_capacity(q);
    let mut first = f64::NEG_INFINITY;
    for j in 0..q {
        let (x, v) = {
            let score = |u: &[f64]| {
                let (m, s) = model.predict(u);
                log_likelihood_variance(m, s, &nodes)
            };
            maximise(&model, &score, candidates, &mut rng)
        };
        if j == 0 {
            first = v;
        }
        let believed = model.predict(&x).0;
        model = model.with_point(x.clone(), believed);
        points.push(x);
    }
    (points, first)
}

impl Calibration<'_> {
    /// Spends what is left of the budget after the search and the repeats where the posterior
    /// is least certain (see the module's documentation).
    pub(super) fn refine_posterior(&mut self) -> Result<Option<Refinement>> {
        let cfg = &self.prepared.config;
        if cfg.refinement_evaluations() == 0 {
            return Ok(None);
        }
        let bounds = cfg.bounds.as_array();
        let free = free_axes(bounds);
        let seed = cfg.search.seed;
        let q = self.batch_size().max(1);
        let mut batches = Vec::new();
        let stopped_by = loop {
            // the repeats' share stays in reserve for a best the refinement may find, so
            // that max_evaluations holds whatever the last batch gives
            let left = self.evaluations_left();
            if left == 0 {
                break "max_evaluations reached (less the repeats of a new best, held in reserve)"
                    .to_string();
            }
            if free.is_empty() {
                break "every coefficient is fixed".to_string();
            }
            let Some(best) = self.best().cloned() else {
                break "no finished run".to_string();
            };
            let Some((gp, _)) = self.misfit_surrogate(&best) else {
                break "too few finished runs for a surrogate".to_string();
            };
            let batch_seed = seed
                ^ 0x0a11_ce5e_ed00_0001
                ^ (self.evaluations.len() as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
            let (points, log_variance) = propose_refinement(&gp, q.min(left), 1024, batch_seed);
            if !log_variance.is_finite() {
                break "the surrogate is certain everywhere: no point would teach it".to_string();
            }
            let common = self.prepared.config.packing_seeds[0];
            let frictions: Vec<[f64; 3]> = points
                .iter()
                .map(|u| to_friction(u, bounds, &free))
                .filter(|f| {
                    !self
                        .evaluations
                        .iter()
                        .any(|e| e.seed == common && e.friction.0 == *f)
                })
                .collect();
            if frictions.is_empty() {
                break "the acquisition proposed only points already evaluated".to_string();
            }
            batches.push(RefinementBatch {
                evaluations: self.evaluations.len(),
                points: frictions.clone(),
                log_variance,
                noise_sd: gp.noise_std(),
                lengths: gp.hyper().lengths.clone(),
            });
            self.evaluate_on(&frictions, 0, f64::INFINITY, Stage::Posterior)?;
        };
        Ok(Some(Refinement {
            batches,
            stopped_by,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refinement_goes_where_the_likelihood_is_unknown_and_plausible() {
        // ln(1 + M) known: high at both ends, a minimum (M = 0) around 0.3, nothing between.
        // The variance of exp(-M) is largest in the gaps beside the minimum, not where the
        // runs already tell (at the minimum or the sure bad ends).
        let xs: Vec<Vec<f64>> = [0.0, 0.05, 0.25, 0.3, 0.35, 0.9, 0.95, 1.0]
            .iter()
            .map(|&x| vec![x])
            .collect();
        let ys = [5.0, 5.1, 0.05, 0.0, 0.05, 5.0, 5.1, 5.0];
        let gp = Gp::fit(xs.clone(), &ys);
        let (points, v) = propose_refinement(&gp, 2, 256, 7);
        assert!(v.is_finite());
        for p in &points {
            assert!(p[0] > 0.07 && p[0] < 0.88, "{points:?}");
            assert!(xs.iter().all(|x| (x[0] - p[0]).abs() > 0.02), "{points:?}");
        }
        // the second point keeps apart from the first (kriging believer)
        assert!((points[0][0] - points[1][0]).abs() > 0.02, "{points:?}");
    }

    /// A Gaussian posterior in three coefficients, a few percent of the range wide: the
    /// misfit M = sum ((f - c) / s)^2 / 2 has, under the uniform prior, mean c and standard
    /// deviations s. Returns (mean, sd) of the posterior on the surrogate after `search`
    /// evaluations of the Bayesian search and `refine` of the refinement.
    fn gaussian_toy(search: usize, refine: usize) -> ([f64; 3], [f64; 3]) {
        use crate::calibrate::posterior::on_surrogate;
        use crate::calibrate::strategy::bayes::{surrogate_data, BayesianSearch};
        use crate::calibrate::strategy::{Evaluator, FunctionEvaluator, Strategy, Trial};
        let bounds = [[0.09, 0.5], [0.1, 0.5], [0.02, 0.3]];
        let misfit = |f: [f64; 3]| -> f64 {
            let (c, s) = ([0.25, 0.2, 0.1], [0.03, 0.04, 0.02]);
            (0..3).map(|k| ((f[k] - c[k]) / s[k]).powi(2)).sum::<f64>() / 2.0
        };
        let mut ev = FunctionEvaluator::new(&misfit, bounds, search, 2);
        BayesianSearch::default().run(&mut ev).unwrap();
        let mut trials: Vec<Trial> = ev.trials();
        // the search spent its whole budget (it did not stop on its EI tolerance)
        assert_eq!(trials.len(), search);
        for t in &mut trials {
            t.objective += 1.0; // the surrogate models ln(1 + M)
        }
        let free = free_axes(bounds);
        while trials.len() < search + refine {
            let (inputs, values) = surrogate_data(&trials, bounds);
            let (points, _) =
                propose_refinement(&Gp::fit(inputs, &values), 2, 1024, trials.len() as u64);
            for u in points {
                let f = to_friction(&u, bounds, &free);
                trials.push(Trial {
                    friction: f,
                    objective: 1.0 + misfit(f),
                    stopped_early: false,
                    failed: false,
                });
            }
        }
        let (inputs, values) = surrogate_data(&trials, bounds);
        let (p, _) = on_surrogate(&Gp::fit(inputs, &values), bounds, 1 << 13, 0.9);
        (p.mean, p.std)
    }

    #[test]
    fn refinement_brings_the_surrogate_posterior_to_the_closed_form() {
        let (c, s) = ([0.25, 0.2, 0.1], [0.03, 0.04, 0.02]);
        // 20 runs of search and 20 of refinement: mean within half a standard deviation,
        // standard deviation within 40 % (measured: 0.03, 0.13, 0.05 sd off; 34, 22, 26 % wide)
        let (mean, sd) = gaussian_toy(20, 20);
        for k in 0..3 {
            assert!(
                (mean[k] - c[k]).abs() < 0.5 * s[k],
                "mean {mean:?}, sd {sd:?}"
            );
            assert!((sd[k] / s[k] - 1.0).abs() < 0.4, "mean {mean:?}, sd {sd:?}");
        }
        // the same 40 runs spent on the search leave the posterior wider, where the
        // surrogate is unsure away from the minimum (measured: 2.6 to 3.2 times the sd)
        let (_, wide) = gaussian_toy(40, 0);
        let excess = |sd: [f64; 3]| (0..3).map(|k| sd[k] / s[k]).sum::<f64>();
        assert!(
            excess(wide) > 1.5 * excess(sd),
            "search only {wide:?}, refined {sd:?}"
        );
    }
}
