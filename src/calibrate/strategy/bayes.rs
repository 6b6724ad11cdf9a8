//! Bayesian search: a Gaussian-process surrogate of the objective, a space-filling start and
//! batches chosen by expected improvement with a kriging believer.
//!
//! 1. **Design**: a seeded maximin Latin hypercube over the free coefficients (fixed ones,
//!    low = high, drop out), `initial_points` of them (default 2 d + 2, rounded up to whole
//!    batches).
//! 2. **Surrogate**: [`Gp`] on ln(objective) (the objective spans decades, and its packing
//!    noise is closer to multiplicative than additive), Matérn 5/2 with one length per
//!    coefficient and a fitted noise term. A failed run enters as a penalty point: the worst
//!    finished value plus 2 in ln (e^2 times worse), never NaN.
//! 3. **Batch**: q points (q = the batch size, by default 2; `batch_size = 0` takes the
//!    runner's parallel slots), each maximising the expected improvement (Jones, Schonlau &
//!    Welch 1998, eq. 15) over the incumbent (the lowest surrogate mean at the data: with
//!    noise, the lowest observation is biased low); after each choice the surrogate is told
//!    its own mean there (kriging believer, Ginsbourger, Le Riche & Carraro 2010), so the next
//!    point goes elsewhere. The maximum is sought over Halton and local candidates, then
//!    polished by argmin's Nelder-Mead.
//! 4. **Stop** when the budget is spent, or when the best expected improvement falls below
//!    `ei_tolerance` times the surrogate's noise standard deviation (improvements smaller than
//!    the noise cannot be told apart from it).
//!
//! Runs are never stopped early in this strategy: the surrogate and the posterior need the
//! objective everywhere, not a lower bound (a censored likelihood would make the GP
//! non-Gaussian). Every step is deterministic given the seed and the objectives, so a resumed
//! calibration asks for the same points and the store answers them.

use super::{Evaluator, Strategy, Trial};
use crate::calibrate::design::{halton, latin_hypercube};
use crate::calibrate::gp::Gp;
use crate::calibrate::posterior::{free_axes, to_friction, to_unit};
use crate::calibrate::Stage;
use crate::error::Result;
use crate::rng::SplitMix64;
use argmin::core::{CostFunction, Error as ArgminError, Executor, State};
use argmin::solver::neldermead::NelderMead;
use serde::{Deserialize, Serialize};

/// Settings of the Bayesian search.
#[derive(Debug, Clone, PartialEq)]
pub struct BayesianSearch {
    /// Points of the Latin hypercube start (0: 2 d + 2, rounded up to whole batches).
    pub initial_points: usize,
    /// Seed of the design and of the candidate sets.
    pub seed: u64,
    /// Stop when the best expected improvement is below this times the noise sd.
    pub ei_tolerance: f64,
    /// Quasi-random candidates per choice of a point.
    pub candidates: usize,
    /// What each batch found (filled by [`Strategy::run`]).
    pub log: Vec<BatchLog>,
    /// Why the search ended.
    pub stopped_by: String,
}

impl Default for BayesianSearch {
    fn default() -> Self {
        BayesianSearch {
            initial_points: 0,
            seed: 1,
            ei_tolerance: 0.05,
            candidates: 1024,
            log: Vec::new(),
            stopped_by: String::new(),
        }
    }
}

/// One acquisition batch, as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchLog {
    /// Trials on the common packing before the batch.
    pub trials: usize,
    /// Points chosen.
    pub points: Vec<[f64; 3]>,
    /// Expected improvement of the first point (ln objective).
    pub expected_improvement: f64,
    /// Surrogate noise sd (ln objective).
    pub noise_sd: f64,
    /// Surrogate length scales of the free coefficients (share of the range).
    pub lengths: Vec<f64>,
}

/// Standard normal cumulative distribution, from the complementary error function
/// (Numerical Recipes' `erfcc`, fractional error below 1.2e-7).
pub fn normal_cdf(z: f64) -> f64 {
    let x = -z / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * x.abs());
    let poly = -x * x - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * poly.exp();
    0.5 * if x >= 0.0 { erfc } else { 2.0 - erfc }
}

/// Expected improvement below `incumbent` of a normal prediction (mean, sd), minimising
/// (Jones, Schonlau & Welch 1998, eq. 15).
pub fn expected_improvement(mean: f64, sd: f64, incumbent: f64) -> f64 {
    let gain = incumbent - mean;
    if sd <= 1e-300 {
        return gain.max(0.0);
    }
    let z = gain / sd;
    let pdf = (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
    (gain * normal_cdf(z) + sd * pdf).max(0.0)
}

/// Values the surrogate models: ln of the objectives when all finished ones are positive
/// (else the objectives), failed runs at the worst finished value plus 2. Stopped-early
/// trials are left out (they are lower bounds; this strategy makes none).
pub fn surrogate_data(trials: &[Trial], bounds: [[f64; 2]; 3]) -> (Vec<Vec<f64>>, Vec<f64>) {
    let free = free_axes(bounds);
    let finished: Vec<&Trial> = trials.iter().filter(|t| !t.stopped_early).collect();
    let log = finished
        .iter()
        .filter(|t| !t.failed)
        .all(|t| t.objective > 0.0);
    let value = |t: &Trial| if log { t.objective.ln() } else { t.objective };
    let worst = finished
        .iter()
        .filter(|t| !t.failed)
        .map(|t| value(t))
        .fold(f64::NEG_INFINITY, f64::max);
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for t in finished {
        let y = if t.failed {
            if worst.is_finite() {
                (worst + 2.0).min(value(t))
            } else {
                value(t)
            }
        } else {
            value(t)
        };
        xs.push(to_unit(t.friction, bounds, &free));
        ys.push(y);
    }
    (xs, ys)
}

/// An acquisition to maximise over the unit cube, as argmin minimises it.
struct Negated<'a>(&'a dyn Fn(&[f64]) -> f64);

impl CostFunction for Negated<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, u: &Vec<f64>) -> std::result::Result<f64, ArgminError> {
        let inside: Vec<f64> = u.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        Ok(-(self.0)(&inside))
    }
}

/// The point of the unit cube with the largest expected improvement: the best of `n`
/// shifted Halton points and of Gaussian steps around the lowest data points, polished by
/// Nelder-Mead from the three best. Returns (point, its EI).
pub fn maximise_ei(gp: &Gp, incumbent: f64, n: usize, rng: &mut SplitMix64) -> (Vec<f64>, f64) {
    let ei = |u: &[f64]| {
        let (m, s) = gp.predict(u);
        expected_improvement(m, s, incumbent)
    };
    maximise(gp, &ei, n, rng)
}

/// The point of the unit cube where `score` is largest: the best of `n` shifted Halton
/// points and of Gaussian steps around the three data points of lowest surrogate mean,
/// polished by Nelder-Mead from the three best. Returns (point, its score).
pub fn maximise(
    gp: &Gp,
    score: &dyn Fn(&[f64]) -> f64,
    n: usize,
    rng: &mut SplitMix64,
) -> (Vec<f64>, f64) {
    let d = gp.inputs().first().map_or(0, Vec::len);
    let shift: Vec<f64> = (0..d).map(|_| rng.uniform()).collect();
    let mut candidates: Vec<Vec<f64>> = (1..=n as u64).map(|i| halton(i, d, &shift)).collect();
    // local steps around the data points of lowest mean
    let mut order: Vec<(f64, usize)> = gp
        .inputs()
        .iter()
        .enumerate()
        .map(|(i, x)| (gp.predict(x).0, i))
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for &(_, i) in order.iter().take(3) {
        for _ in 0..64 {
            let x: Vec<f64> = gp.inputs()[i]
                .iter()
                .map(|&v| (v + 0.05 * gaussian(rng)).clamp(0.0, 1.0))
                .collect();
            candidates.push(x);
        }
    }
    let mut scored: Vec<(f64, Vec<f64>)> = candidates.into_iter().map(|x| (score(&x), x)).collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut best = scored[0].clone();
    for (_, start) in scored.into_iter().take(3) {
        let mut simplex = vec![start.clone()];
        for k in 0..d {
            let mut v = start.clone();
            v[k] += if v[k] > 0.5 { -0.05 } else { 0.05 };
            simplex.push(v);
        }
        let Ok(solver) = NelderMead::new(simplex).with_sd_tolerance(1e-12) else {
            continue;
        };
        if let Ok(r) = Executor::new(Negated(score), solver)
            .configure(|s| s.max_iters(80))
            .run()
        {
            if let Some(u) = r.state().get_best_param() {
                let u: Vec<f64> = u.iter().map(|v| v.clamp(0.0, 1.0)).collect();
                let v = score(&u);
                if v > best.0 {
                    best = (v, u);
                }
            }
        }
    }
    (best.1, best.0)
}

/// A standard normal variate (Box-Muller).
fn gaussian(rng: &mut SplitMix64) -> f64 {
    let u1 = rng.uniform().max(1e-300);
    let u2 = rng.uniform();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A batch of `q` points of the unit cube by expected improvement with a kriging believer.
/// Returns the points and the EI of the first.
pub fn propose_batch(gp: &Gp, q: usize, candidates: usize, seed: u64) -> (Vec<Vec<f64>>, f64) {
    let mut incumbent = gp
        .inputs()
        .iter()
        .map(|x| gp.predict(x).0)
        .fold(f64::INFINITY, f64::min);
    let mut rng = SplitMix64::new(seed);
    let mut model = gp.clone();
    let mut points = Vec::with_capacity(q);
    let mut first_ei = 0.0;
    for j in 0..q {
        let (x, ei) = maximise_ei(&model, incumbent, candidates, &mut rng);
        if j == 0 {
            first_ei = ei;
        }
        let believed = model.predict(&x).0;
        // the believed value may be the new best: the next EI is taken below it
        incumbent = incumbent.min(believed);
        model = model.with_point(x.clone(), believed);
        points.push(x);
    }
    (points, first_ei)
}

impl BayesianSearch {
    /// The Latin hypercube start: `n` friction sets over the free coefficients.
    pub fn design(&self, bounds: [[f64; 2]; 3], n: usize) -> Vec<[f64; 3]> {
        let free = free_axes(bounds);
        latin_hypercube(n, free.len(), self.seed, 200)
            .iter()
            .map(|u| to_friction(u, bounds, &free))
            .collect()
    }

    /// The number of start points for `d` free coefficients and batches of `q`.
    pub fn initial_count(&self, d: usize, q: usize) -> usize {
        let n = if self.initial_points > 0 {
            self.initial_points
        } else {
            2 * d + 2
        };
        n.div_ceil(q) * q
    }
}

impl Strategy for BayesianSearch {
    fn run(&mut self, ev: &mut dyn Evaluator) -> Result<()> {
        let bounds = ev.bounds();
        let free = free_axes(bounds);
        let q = ev.batch_size().max(1);
        if free.is_empty() {
            // nothing to search: the one point
            ev.evaluate(
                &[[0, 1, 2].map(|k| bounds[k][0])],
                Stage::Design,
                f64::INFINITY,
            )?;
            self.stopped_by = "every coefficient is fixed".into();
            return Ok(());
        }
        let design = self.design(bounds, self.initial_count(free.len(), q));
        for chunk in design.chunks(q) {
            let n = chunk.len().min(ev.budget_left());
            if n == 0 {
                self.stopped_by = "budget spent in the design".into();
                return Ok(());
            }
            ev.evaluate(&chunk[..n], Stage::Design, f64::INFINITY)?;
        }
        loop {
            let left = ev.budget_left();
            if left == 0 {
                self.stopped_by = "max_evaluations reached".into();
                return Ok(());
            }
            let trials = ev.trials();
            let (xs, ys) = surrogate_data(&trials, bounds);
            if xs.len() < 2 {
                self.stopped_by = "fewer than 2 finished runs: no surrogate".into();
                return Ok(());
            }
            let gp = Gp::fit(xs, &ys);
            let seed = self.seed ^ (trials.len() as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
            let (points, ei) = propose_batch(&gp, q.min(left), self.candidates, seed);
            let noise = gp.noise_std();
            if !self.log.is_empty() && ei < self.ei_tolerance * noise {
                self.stopped_by = format!(
                    "expected improvement {ei:.2e} below {} x the noise sd {noise:.2e} (ln objective)",
                    self.ei_tolerance
                );
                return Ok(());
            }
            // a point already evaluated (the optimum of EI can sit on a bound it sat on
            // before) teaches nothing: left out, and a batch of only such points ends the search
            let frictions: Vec<[f64; 3]> = points
                .iter()
                .map(|u| to_friction(u, bounds, &free))
                .filter(|f| !trials.iter().any(|t| t.friction == *f))
                .collect();
            if frictions.is_empty() {
                self.stopped_by = "the acquisition proposed only points already evaluated".into();
                return Ok(());
            }
            self.log.push(BatchLog {
                trials: trials.len(),
                points: frictions.clone(),
                expected_improvement: ei,
                noise_sd: noise,
                lengths: gp.hyper().lengths.clone(),
            });
            let before = trials.len();
            ev.evaluate(&frictions, Stage::Acquisition, f64::INFINITY)?;
            if ev.trials().len() == before {
                // the evaluator answered from its records without a new trial
                self.stopped_by = "no new evaluation was made".into();
                return Ok(());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::FunctionEvaluator;
    use super::*;

    #[test]
    fn normal_cdf_and_expected_improvement_values() {
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_cdf(1.959_963_985) - 0.975).abs() < 1e-7);
        assert!((normal_cdf(-1.0) - 0.158_655_254).abs() < 1e-7);
        // EI of N(0, 1) below 0: 1/sqrt(2 pi)
        let ei = expected_improvement(0.0, 1.0, 0.0);
        assert!((ei - 0.398_942_28).abs() < 1e-7, "{ei}");
        // no uncertainty: the plain gain
        assert_eq!(expected_improvement(1.0, 0.0, 3.0), 2.0);
        assert_eq!(expected_improvement(4.0, 0.0, 3.0), 0.0);
    }

    #[test]
    fn design_drops_fixed_coefficients_and_is_seeded() {
        let s = BayesianSearch::default();
        let bounds = [[0.1, 0.5], [0.2, 0.2], [0.0, 0.3]];
        let d = s.design(bounds, s.initial_count(2, 4));
        assert_eq!(d.len(), 8); // 2 d + 2 = 6, rounded up to two batches of 4
        assert!(d.iter().all(|f| f[1] == 0.2 && (0.1..=0.5).contains(&f[0])));
        assert_eq!(d, s.design(bounds, 8));
    }

    #[test]
    fn failed_runs_are_penalty_points_and_stopped_runs_are_left_out() {
        let t = |o: f64, stopped_early: bool, failed: bool| Trial {
            friction: [0.2, 0.2, 0.2],
            objective: o,
            stopped_early,
            failed,
        };
        let (xs, ys) = surrogate_data(
            &[
                t(1e-3, false, false),
                t(1e-2, false, false),
                t(10.0, false, true),
                t(5e-4, true, false),
            ],
            [[0.1, 0.5]; 3],
        );
        assert_eq!(xs.len(), 3);
        assert!((ys[2] - (1e-2f64.ln() + 2.0)).abs() < 1e-12);
        assert!(ys.iter().all(|y| y.is_finite()));
    }

    #[test]
    fn batch_points_are_distinct() {
        let xs: Vec<Vec<f64>> = (0..8)
            .map(|i| vec![i as f64 / 7.0, (i * 3 % 8) as f64 / 7.0])
            .collect();
        let ys: Vec<f64> = xs
            .iter()
            .map(|x| (x[0] - 0.4).powi(2) + (x[1] - 0.6).powi(2))
            .collect();
        let gp = Gp::fit(xs, &ys);
        let (p, ei) = propose_batch(&gp, 4, 512, 3);
        assert!(ei > 0.0);
        for i in 0..4 {
            for j in 0..i {
                let d: f64 = p[i]
                    .iter()
                    .zip(&p[j])
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(d > 1e-3, "{:?} and {:?}", p[i], p[j]);
            }
        }
    }

    /// Branin on [-5, 10] x [0, 15]: minimum 0.397887 at (-pi, 12.275), (pi, 2.275),
    /// (9.42478, 2.475).
    fn branin(f: [f64; 3]) -> f64 {
        let (x, y) = (f[0], f[1]);
        let pi = std::f64::consts::PI;
        let b = 5.1 / (4.0 * pi * pi);
        let c = 5.0 / pi;
        (y - b * x * x + c * x - 6.0).powi(2) + 10.0 * (1.0 - 1.0 / (8.0 * pi)) * x.cos() + 10.0
    }

    #[test]
    fn finds_the_minimum_of_branin_within_40_evaluations() {
        let mut ev =
            FunctionEvaluator::new(&branin, [[-5.0, 10.0], [0.0, 15.0], [0.0, 0.0]], 40, 2);
        let mut s = BayesianSearch::default();
        s.run(&mut ev).unwrap();
        let best = ev.best().unwrap();
        // within 0.05 of the published minimum 0.397887 (the range of Branin is about 300)
        assert!(
            best.objective - 0.397_887 < 0.05,
            "best {best:?} after {}",
            ev.record.len()
        );
        assert!(ev.record.iter().all(|r| r.1.friction[2] == 0.0));
    }

    /// Hartmann-3 on [0, 1]^3: minimum -3.86278 at (0.114614, 0.555649, 0.852547).
    fn hartmann3(f: [f64; 3]) -> f64 {
        let a = [
            [3.0, 10.0, 30.0],
            [0.1, 10.0, 35.0],
            [3.0, 10.0, 30.0],
            [0.1, 10.0, 35.0],
        ];
        let c = [1.0, 1.2, 3.0, 3.2];
        let p = [
            [0.3689, 0.1170, 0.2673],
            [0.4699, 0.4387, 0.7470],
            [0.1091, 0.8732, 0.5547],
            [0.0381, 0.5743, 0.8828],
        ];
        -(0..4)
            .map(|i| {
                let e: f64 = (0..3).map(|j| a[i][j] * (f[j] - p[i][j]).powi(2)).sum();
                c[i] * (-e).exp()
            })
            .sum::<f64>()
    }

    #[test]
    fn finds_the_minimum_of_hartmann3_within_50_evaluations() {
        let mut ev = FunctionEvaluator::new(&hartmann3, [[0.0, 1.0]; 3], 50, 2);
        let mut s = BayesianSearch::default();
        s.run(&mut ev).unwrap();
        let best = ev.best().unwrap();
        assert!(
            best.objective < -3.86278 + 0.05,
            "best {best:?} after {}",
            ev.record.len()
        );
        let x = [0.114614, 0.555649, 0.852547];
        for k in 0..3 {
            assert!((best.friction[k] - x[k]).abs() < 0.05, "{best:?}");
        }
    }

    #[test]
    fn the_search_is_deterministic() {
        let run = || {
            let mut ev = FunctionEvaluator::new(&hartmann3, [[0.0, 1.0]; 3], 16, 2);
            BayesianSearch::default().run(&mut ev).unwrap();
            ev.trials()
        };
        assert_eq!(run(), run());
    }
}
