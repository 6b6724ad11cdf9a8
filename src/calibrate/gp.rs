//! A Gaussian-process surrogate: Matérn 5/2 kernel with one length scale per input, a fitted
//! noise term, hyper-parameters by maximum marginal likelihood.
//!
//! Inputs live in the unit cube (the free friction coefficients scaled onto their bounds);
//! outputs are standardised (zero mean, unit variance) before the fit and restored in
//! predictions. Formulas: Rasmussen & Williams, *Gaussian Processes for Machine Learning*
//! (2006): the Matérn 5/2 kernel eq. 4.17, the prediction eqs. 2.25-2.26 and the log marginal
//! likelihood eq. 2.30 with the Cholesky factor of Algorithm 2.1.
//!
//! Why our own and not `egobox-gp`: that crate takes about 12 minutes to build on 2 cores and
//! fixes the nugget, while the DEM objective carries real noise (chaos, packing) that the fit
//! must estimate. The whole model is about 200 lines over nalgebra's Cholesky, and the
//! marginal likelihood is maximised with argmin's Nelder-Mead.

use argmin::core::{CostFunction, Error as ArgminError, Executor, State};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

/// Smallest and largest length scale, in units of the search range.
pub const LENGTH_RANGE: [f64; 2] = [0.03, 20.0];
/// Smallest and largest signal variance of the standardised outputs.
pub const SIGNAL_RANGE: [f64; 2] = [0.05, 20.0];
/// Smallest and largest noise variance of the standardised outputs: the lower end lets the
/// model interpolate noiseless data, the upper end says "all noise".
pub const NOISE_RANGE: [f64; 2] = [1e-8, 2.0];

/// Hyper-parameters of the kernel, in standardised output units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hyper {
    /// Length scale per input (unit-cube units).
    pub lengths: Vec<f64>,
    /// Signal variance.
    pub signal_variance: f64,
    /// Noise variance.
    pub noise_variance: f64,
}

/// Matérn 5/2 correlation at scaled distance `r` (R&W eq. 4.17).
pub fn matern52(r: f64) -> f64 {
    let s = 5f64.sqrt() * r;
    (1.0 + s + s * s / 3.0) * (-s).exp()
}

fn scaled_distance(a: &[f64], b: &[f64], lengths: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .zip(lengths)
        .map(|((x, y), l)| ((x - y) / l).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// A fitted Gaussian process.
#[derive(Debug, Clone)]
pub struct Gp {
    inputs: Vec<Vec<f64>>,
    /// Output mean and standard deviation used for the standardisation.
    y_mean: f64,
    y_scale: f64,
    hyper: Hyper,
    chol: Cholesky<f64, Dyn>,
    alpha: DVector<f64>,
    /// Standardised outputs.
    y: DVector<f64>,
}

/// Cholesky factor of K + noise I, or `None` when it is not positive definite.
fn factor(inputs: &[Vec<f64>], h: &Hyper) -> Option<Cholesky<f64, Dyn>> {
    let n = inputs.len();
    let mut k = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in 0..=i {
            let v =
                h.signal_variance * matern52(scaled_distance(&inputs[i], &inputs[j], &h.lengths));
            k[(i, j)] = v;
            k[(j, i)] = v;
        }
        // a tiny jitter on top of the fitted noise keeps the factor stable
        k[(i, i)] += h.noise_variance + 1e-10 * h.signal_variance;
    }
    Cholesky::new(k)
}

/// Negative log marginal likelihood of standardised `y` (R&W eq. 2.30); +inf when the factor
/// fails.
fn negative_log_likelihood(inputs: &[Vec<f64>], y: &DVector<f64>, h: &Hyper) -> f64 {
    let Some(chol) = factor(inputs, h) else {
        return f64::INFINITY;
    };
    let alpha = chol.solve(y);
    let log_det: f64 = chol
        .l_dirty()
        .diagonal()
        .iter()
        .map(|d| d.ln())
        .sum::<f64>()
        * 2.0;
    let n = y.len() as f64;
    0.5 * y.dot(&alpha) + 0.5 * log_det + 0.5 * n * (2.0 * std::f64::consts::PI).ln()
}

/// Maps an unconstrained value onto [lo, hi] in log space (logistic).
fn log_bounded(u: f64, [lo, hi]: [f64; 2]) -> f64 {
    let (a, b) = (lo.ln(), hi.ln());
    (a + (b - a) / (1.0 + (-u).exp())).exp()
}

/// Inverse of [`log_bounded`] (clamped inside the range).
fn log_unbounded(x: f64, [lo, hi]: [f64; 2]) -> f64 {
    let (a, b) = (lo.ln(), hi.ln());
    let f = ((x.ln() - a) / (b - a)).clamp(1e-6, 1.0 - 1e-6);
    (f / (1.0 - f)).ln()
}

fn hyper_from(u: &[f64], d: usize) -> Hyper {
    Hyper {
        lengths: (0..d).map(|k| log_bounded(u[k], LENGTH_RANGE)).collect(),
        signal_variance: log_bounded(u[d], SIGNAL_RANGE),
        noise_variance: log_bounded(u[d + 1], NOISE_RANGE),
    }
}

struct Likelihood<'a> {
    inputs: &'a [Vec<f64>],
    y: &'a DVector<f64>,
}

impl CostFunction for Likelihood<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, u: &Vec<f64>) -> Result<f64, ArgminError> {
        let v = negative_log_likelihood(self.inputs, self.y, &hyper_from(u, u.len() - 2));
        // Nelder-Mead needs finite values: a failed factor is a very bad point
        Ok(if v.is_finite() { v } else { 1e300 })
    }
}

impl Gp {
    /// Fits the hyper-parameters by maximum marginal likelihood (several deterministic starts
    /// of Nelder-Mead in transformed coordinates) and conditions on the data. `inputs` are
    /// points of the unit cube, all of one dimension; needs at least 2 points.
    pub fn fit(inputs: Vec<Vec<f64>>, outputs: &[f64]) -> Gp {
        let d = inputs.first().map_or(0, Vec::len);
        let (y_mean, y_scale, y) = standardise(outputs);
        let mut best: Option<(f64, Hyper)> = None;
        // starts: short, medium and long length scales; little and some noise
        for (length, noise) in [(0.2, 1e-4), (0.5, 1e-2), (1.5, 0.1), (0.3, 0.3)] {
            let start = Hyper {
                lengths: vec![length; d],
                signal_variance: 1.0,
                noise_variance: noise,
            };
            let h = optimise(&inputs, &y, start);
            let v = negative_log_likelihood(&inputs, &y, &h);
            if best.as_ref().is_none_or(|(b, _)| v < *b) {
                best = Some((v, h));
            }
        }
        let hyper = best.map(|b| b.1).expect("at least one start");
        Gp::with_hyper(inputs, outputs, hyper, (y_mean, y_scale))
    }

    /// Conditions on data with given hyper-parameters and standardisation (mean, scale).
    pub fn with_hyper(
        inputs: Vec<Vec<f64>>,
        outputs: &[f64],
        hyper: Hyper,
        (y_mean, y_scale): (f64, f64),
    ) -> Gp {
        let y = DVector::from_iterator(
            outputs.len(),
            outputs.iter().map(|v| (v - y_mean) / y_scale),
        );
        // the optimiser only returns hyper-parameters whose factor exists; more noise is the
        // fallback for data conditioned later (kriging believer points)
        let mut h = hyper;
        let chol = loop {
            if let Some(c) = factor(&inputs, &h) {
                break c;
            }
            h.noise_variance = (h.noise_variance * 10.0).max(1e-8);
        };
        let alpha = chol.solve(&y);
        Gp {
            inputs,
            y_mean,
            y_scale,
            hyper: h,
            chol,
            alpha,
            y,
        }
    }

    /// The same model with one more observation (hyper-parameters and standardisation kept):
    /// the kriging believer's step.
    pub fn with_point(&self, x: Vec<f64>, y: f64) -> Gp {
        let mut inputs = self.inputs.clone();
        inputs.push(x);
        let mut outputs: Vec<f64> = self
            .y
            .iter()
            .map(|v| v * self.y_scale + self.y_mean)
            .collect();
        outputs.push(y);
        Gp::with_hyper(
            inputs,
            &outputs,
            self.hyper.clone(),
            (self.y_mean, self.y_scale),
        )
    }

    /// The fitted hyper-parameters (standardised output units).
    pub fn hyper(&self) -> &Hyper {
        &self.hyper
    }

    /// Noise standard deviation in output units.
    pub fn noise_std(&self) -> f64 {
        self.hyper.noise_variance.sqrt() * self.y_scale
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.inputs.len()
    }

    /// True without observations (never, for a fitted model).
    pub fn is_empty(&self) -> bool {
        self.inputs.is_empty()
    }

    /// The observation inputs.
    pub fn inputs(&self) -> &[Vec<f64>] {
        &self.inputs
    }

    /// Predictive mean and standard deviation of the latent function (noise excluded) at `x`
    /// (R&W eqs. 2.25-2.26), in output units.
    pub fn predict(&self, x: &[f64]) -> (f64, f64) {
        let h = &self.hyper;
        let k = DVector::from_iterator(
            self.inputs.len(),
            self.inputs
                .iter()
                .map(|xi| h.signal_variance * matern52(scaled_distance(x, xi, &h.lengths))),
        );
        let mean = k.dot(&self.alpha);
        let v = self
            .chol
            .l_dirty()
            .solve_lower_triangular(&k)
            .unwrap_or_else(|| DVector::zeros(k.len()));
        let var = (h.signal_variance - v.dot(&v)).max(0.0);
        (mean * self.y_scale + self.y_mean, var.sqrt() * self.y_scale)
    }
}

/// (mean, scale, standardised values); the scale is 1 for constant data.
fn standardise(outputs: &[f64]) -> (f64, f64, DVector<f64>) {
    let n = outputs.len().max(1) as f64;
    let mean = outputs.iter().sum::<f64>() / n;
    let var = outputs.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let scale = if var > 0.0 { var.sqrt() } else { 1.0 };
    let y = DVector::from_iterator(outputs.len(), outputs.iter().map(|v| (v - mean) / scale));
    (mean, scale, y)
}

fn optimise(inputs: &[Vec<f64>], y: &DVector<f64>, start: Hyper) -> Hyper {
    let d = start.lengths.len();
    let mut u0: Vec<f64> = start
        .lengths
        .iter()
        .map(|&l| log_unbounded(l, LENGTH_RANGE))
        .collect();
    u0.push(log_unbounded(start.signal_variance, SIGNAL_RANGE));
    u0.push(log_unbounded(start.noise_variance, NOISE_RANGE));
    let mut simplex = vec![u0.clone()];
    for k in 0..u0.len() {
        let mut v = u0.clone();
        v[k] += 1.0;
        simplex.push(v);
    }
    let problem = Likelihood { inputs, y };
    let solver = match NelderMead::new(simplex).with_sd_tolerance(1e-7) {
        Ok(s) => s,
        Err(_) => return start,
    };
    match Executor::new(problem, solver)
        .configure(|s| s.max_iters(400))
        .run()
    {
        Ok(r) => r
            .state()
            .get_best_param()
            .map_or(start, |u| hyper_from(u, d)),
        Err(_) => start,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn f(x: &[f64]) -> f64 {
        (3.0 * x[0]).sin() + (x[1] - 0.3).powi(2) * 2.0
    }

    #[test]
    fn interpolates_noiseless_data() {
        let mut r = SplitMix64::new(5);
        let xs: Vec<Vec<f64>> = (0..25).map(|_| vec![r.uniform(), r.uniform()]).collect();
        let ys: Vec<f64> = xs.iter().map(|x| f(x)).collect();
        let gp = Gp::fit(xs.clone(), &ys);
        // at the data: the data, to 1e-3 of the output range
        for (x, y) in xs.iter().zip(&ys) {
            let (m, s) = gp.predict(x);
            assert!((m - y).abs() < 1e-3, "{m} vs {y}");
            assert!(s < 1e-2, "sd {s} at a data point");
        }
        // fitted noise near its lower bound: under 1e-3 of the output spread
        assert!(gp.noise_std() < 1e-3, "noise {}", gp.noise_std());
        // and between the data, a smooth function is predicted to 5 % of its range
        for x in [[0.5, 0.5], [0.25, 0.75], [0.7, 0.2]] {
            let (m, _) = gp.predict(&x);
            assert!((m - f(&x)).abs() < 0.1, "{m} vs {}", f(&x));
        }
    }

    #[test]
    fn recovers_a_known_noise_level() {
        // 80 points with Gaussian noise of sd 0.1 (Box-Muller from the seeded stream)
        let mut r = SplitMix64::new(11);
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        for _ in 0..80 {
            let x = vec![r.uniform(), r.uniform()];
            let (u1, u2) = (r.uniform().max(1e-12), r.uniform());
            let e = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
            ys.push(f(&x) + 0.1 * e);
            xs.push(x);
        }
        let gp = Gp::fit(xs, &ys);
        let s = gp.noise_std();
        assert!((s - 0.1).abs() < 0.03, "fitted noise sd {s}, true 0.1");
    }

    #[test]
    fn believer_point_pins_the_mean_and_shrinks_the_spread() {
        let xs: Vec<Vec<f64>> = (0..6).map(|i| vec![i as f64 / 5.0]).collect();
        let ys: Vec<f64> = xs.iter().map(|x| (4.0 * x[0]).cos()).collect();
        let gp = Gp::fit(xs, &ys);
        let x = vec![0.55];
        let (m, s) = gp.predict(&x);
        let g2 = gp.with_point(x.clone(), m);
        let (m2, s2) = g2.predict(&x);
        assert!((m2 - m).abs() < 1e-6 && s2 < s, "{m} {s} -> {m2} {s2}");
    }

    #[test]
    fn matern_kernel_values() {
        assert_eq!(matern52(0.0), 1.0);
        // (1 + sqrt5 + 5/3) e^-sqrt5 at r = 1
        let v = (1.0 + 5f64.sqrt() + 5.0 / 3.0) * (-(5f64.sqrt())).exp();
        assert!((matern52(1.0) - v).abs() < 1e-15);
    }
}
