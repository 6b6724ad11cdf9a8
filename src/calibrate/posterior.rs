//! The posterior of the friction coefficients, sampled on a surrogate of the likelihood.
//!
//! Prior: uniform on the search bounds. Likelihood of target t (one measured curve):
//! `-ln L_t = n_eff,t * ms_t(f) / (2 sigma_t^2)`, where `ms_t` is the mean square difference
//! of simulated and measured A/A0 over its `n_t` points, `sigma_t^2` the variance of one
//! residual (measurement plus packing ensemble, see [`NoiseModel`]) and `n_eff,t` the
//! number of independent residuals: consecutive residuals of an A(t) curve are strongly
//! correlated (a curve that is late stays late), so `n_eff = n (1 - rho) / (1 + rho)` with
//! `rho` the lag-1 autocorrelation of the best fit's residuals (the AR(1) effective sample
//! size, e.g. Wilks, *Statistical Methods in the Atmospheric Sciences*, eq. 5.12). Treating
//! them as independent would make the intervals several times too narrow.
//!
//! The misfit `M(f) = -ln L` is only known at the evaluated friction sets, so a Gaussian
//! process is fitted to `g = ln(1 + M)` (the logarithm tames the decades between the
//! optimum and the far corners; the 1 keeps the bottom of the bowl smooth, where `ln M` has a
//! narrow well) and the posterior weight at f integrates over the surrogate's uncertainty:
//! `w(f) = E[exp(1 - exp(g))]`, `g ~ N(mu(f), s(f)^2)`, by Gauss-Hermite quadrature (the
//! constant factor e drops out). Where the surrogate does not know, the weight stays up: unexplored regions
//! are not ruled out. The weights are computed on a Halton sequence over the bounds, then on
//! a second one over the box that holds all non-negligible weight (deterministic, no seed).

use super::design::halton;
use super::gp::Gp;
use crate::measure::observables::Observable;
use serde::{Deserialize, Serialize};

/// Names of the coefficients, in order.
pub const NAMES: [&str; 3] = ["f_ss", "f_sb", "f_sw"];

/// Nodes and weights of n-point Gauss-Hermite quadrature (weight e^{-x^2}), by the
/// Golub-Welsch eigenvalue method.
pub fn gauss_hermite(n: usize) -> Vec<(f64, f64)> {
    let mut j = nalgebra::DMatrix::<f64>::zeros(n, n);
    for k in 1..n {
        let b = (k as f64 / 2.0).sqrt();
        j[(k, k - 1)] = b;
        j[(k - 1, k)] = b;
    }
    let eig = j.symmetric_eigen();
    let mut nodes: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let v0 = eig.eigenvectors[(0, i)];
            (eig.eigenvalues[i], std::f64::consts::PI.sqrt() * v0 * v0)
        })
        .collect();
    nodes.sort_by(|a, b| a.0.total_cmp(&b.0));
    nodes
}

/// A weighted sample of the posterior.
#[derive(Debug, Clone)]
pub struct WeightedSample {
    /// Points (all three coefficients; fixed ones at their value).
    pub points: Vec<[f64; 3]>,
    /// Log weights (unnormalised).
    pub log_weights: Vec<f64>,
}

impl WeightedSample {
    /// Normalised weights.
    pub fn weights(&self) -> Vec<f64> {
        let m = self
            .log_weights
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let w: Vec<f64> = self.log_weights.iter().map(|l| (l - m).exp()).collect();
        let s: f64 = w.iter().sum();
        w.into_iter().map(|v| v / s).collect()
    }

    /// Kish's effective sample size of the weights.
    pub fn effective_size(&self) -> f64 {
        let w = self.weights();
        1.0 / w.iter().map(|v| v * v).sum::<f64>()
    }

    /// `n` points drawn by systematic resampling (deterministic), e.g. for scatter plots.
    pub fn resample(&self, n: usize) -> Vec<[f64; 3]> {
        let w = self.weights();
        let mut out = Vec::with_capacity(n);
        let mut cum = 0.0;
        let mut i = 0;
        for k in 0..n {
            let u = (k as f64 + 0.5) / n as f64;
            while i + 1 < w.len() && cum + w[i] < u {
                cum += w[i];
                i += 1;
            }
            out.push(self.points[i]);
        }
        out
    }
}

/// The free coefficients (low < high).
pub fn free_axes(bounds: [[f64; 2]; 3]) -> Vec<usize> {
    (0..3).filter(|&k| bounds[k][1] > bounds[k][0]).collect()
}

/// Maps a point of the unit cube over the free axes into friction coefficients.
pub fn to_friction(u: &[f64], bounds: [[f64; 2]; 3], free: &[usize]) -> [f64; 3] {
    let mut f = [0, 1, 2].map(|k| bounds[k][0]);
    for (i, &k) in free.iter().enumerate() {
        f[k] = bounds[k][0] + u[i] * (bounds[k][1] - bounds[k][0]);
    }
    f
}

/// Maps friction coefficients onto the unit cube over the free axes.
pub fn to_unit(f: [f64; 3], bounds: [[f64; 2]; 3], free: &[usize]) -> Vec<f64> {
    free.iter()
        .map(|&k| (f[k] - bounds[k][0]) / (bounds[k][1] - bounds[k][0]))
        .collect()
}

/// Weights of `n` Halton points over the bounds, then of `n` more over the box holding every
/// point whose weight is above e^-12 of the largest (widened by two point spacings), when
/// that box is under half the volume. `log_weight` is the log posterior up to a constant.
pub fn sample(
    bounds: [[f64; 2]; 3],
    n: usize,
    log_weight: &dyn Fn([f64; 3]) -> f64,
) -> WeightedSample {
    let free = free_axes(bounds);
    let d = free.len();
    if d == 0 {
        let f = [0, 1, 2].map(|k| bounds[k][0]);
        return WeightedSample {
            points: vec![f],
            log_weights: vec![0.0],
        };
    }
    let draw = |lo: &[f64], hi: &[f64]| -> WeightedSample {
        let mut points = Vec::with_capacity(n);
        let mut log_weights = Vec::with_capacity(n);
        for i in 1..=n as u64 {
            let h = halton(i, d, &[]);
            let u: Vec<f64> = (0..d).map(|k| lo[k] + h[k] * (hi[k] - lo[k])).collect();
            let f = to_friction(&u, bounds, &free);
            points.push(f);
            log_weights.push(log_weight(f));
        }
        WeightedSample {
            points,
            log_weights,
        }
    };
    let first = draw(&vec![0.0; d], &vec![1.0; d]);
    let top = first
        .log_weights
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let spacing = 2.0 * (n as f64).powf(-1.0 / d as f64);
    let mut lo = vec![1.0f64; d];
    let mut hi = vec![0.0f64; d];
    for (p, &lw) in first.points.iter().zip(&first.log_weights) {
        if lw > top - 12.0 {
            let u = to_unit(*p, bounds, &free);
            for k in 0..d {
                lo[k] = lo[k].min(u[k]);
                hi[k] = hi[k].max(u[k]);
            }
        }
    }
    for k in 0..d {
        lo[k] = (lo[k] - spacing).max(0.0);
        hi[k] = (hi[k] + spacing).min(1.0);
    }
    let volume: f64 = (0..d).map(|k| hi[k] - lo[k]).product();
    if volume < 0.5 {
        draw(&lo, &hi)
    } else {
        first
    }
}

/// Summary of the posterior as the report gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Posterior {
    /// Credible level of the intervals (e.g. 0.9).
    pub level: f64,
    /// Equal-tailed credible interval [lo, hi] per coefficient (f_ss, f_sb, f_sw); a fixed
    /// coefficient has lo = hi.
    pub intervals: [[f64; 2]; 3],
    /// Interval width as a share of the search range (0 for fixed coefficients).
    pub relative_widths: [f64; 3],
    /// The same widths with the surrogate taken at its mean, its uncertainty left out: what
    /// the runs made so far tell. Far below `relative_widths`, the intervals are wide because
    /// the box is unexplored (`posterior.evaluations` spends runs there), not because the data
    /// allow it. (Absent in reports written before it was added.)
    #[serde(default)]
    pub relative_widths_on_mean: Option<[f64; 3]>,
    /// Posterior median of each coefficient (its 50 % quantile): the report's headline
    /// point, inside every equal-tailed interval by construction. (Absent in reports written
    /// before it was added.)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub median: Option<[f64; 3]>,
    /// Posterior mean.
    pub mean: [f64; 3],
    /// Posterior standard deviation.
    pub std: [f64; 3],
    /// Maximum a posteriori point among the samples.
    pub map: [f64; 3],
    /// Correlation matrix (1 on the diagonal; 0 for fixed coefficients).
    pub correlation: [[f64; 3]; 3],
    /// Coefficients whose interval spans more than a third of the search range.
    pub poorly_determined: Vec<String>,
    /// Number of quasi-random samples.
    pub samples: usize,
    /// Kish's effective sample size of the weights.
    pub effective_samples: f64,
    /// The likelihood's noise model, per target.
    pub noise: Vec<NoiseModel>,
    /// Evaluations the surrogate was fitted on.
    pub surrogate_points: usize,
    /// Fitted surrogate length scales (share of the search range) of the free coefficients.
    pub surrogate_lengths: Vec<f64>,
    /// Noise standard deviation of the surrogate, in ln(misfit).
    pub surrogate_noise: f64,
    /// How to read it.
    pub note: String,
    /// Draws from the posterior (systematic resampling of the weighted sample, in sample
    /// order): what `flumecal predict` runs forward. (Absent in reports written before it
    /// was added; `predict` then recomputes the posterior from the evaluations.)
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub draws: Vec<[f64; 3]>,
}

/// Posterior draws a report keeps for predictions.
pub const STORED_DRAWS: usize = 256;

/// The noise of one observable's residuals at one target, as the likelihood uses it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseModel {
    /// Tilt (degrees).
    pub angle: f64,
    /// Which observable (A/A0 unless said; sigmas below in its unit).
    #[serde(default = "area")]
    pub observable: Observable,
    /// Measured points.
    pub points: usize,
    /// Measurement standard deviation of A/A0 (configured or from the curve).
    pub measurement_sigma: f64,
    /// Standard deviation of simulated A/A0 between packings at the same friction, pooled
    /// over the friction sets run on several packings (0 when none was).
    pub packing_sigma: f64,
    /// Friction sets that estimated `packing_sigma`.
    pub packing_repeats: usize,
    /// sqrt(measurement^2 + (1 + 1/k) packing^2): the measured curve is one realisation and
    /// the simulation, the mean of an ensemble of k packings, another.
    pub predicted_sigma: f64,
    /// RMS of the best fit's residuals.
    pub best_rms: f64,
    /// The sigma used: the larger of the predicted sigma and the best RMS (when the best fit
    /// misses by more than the noise explains, the errors are scaled up, as with a Birge ratio).
    pub sigma: f64,
    /// Lag-1 autocorrelation of the best fit's residuals.
    pub autocorrelation: f64,
    /// Effective number of independent residuals: from the lag-1 autocorrelation, and at
    /// most `common_mode_points`.
    pub effective_points: f64,
    /// Independent points the packing noise leaves, from the differences d between repeats
    /// on two packings: sum of mean(d^2) over sum of mean(d)^2, about n when the packings
    /// scatter the points independently and 1 when they shift every point alike. Neighbours
    /// in the file order (what the autocorrelation sees) are not the only correlated points:
    /// a packing that flows faster is faster at every station and time. `None` without
    /// repeats (and in reports written before it was added). Conservative on two counts: it
    /// caps the whole sigma, measurement part included (which is right for synthetic data,
    /// whose residuals are all packing noise, and too cautious where a lab's measurement
    /// noise is large and independent), and with few repeats it is a noisy estimate of
    /// which the cap takes the low side.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub common_mode_points: Option<f64>,
    /// Repeated lab experiments whose mean is compared (absent for one file). Their scatter
    /// holds the lab's measurement noise and its packing variation alike, so then
    /// `measurement_sigma` is the scatter of their mean, `lab_sigma / sqrt(lab_repeats)`,
    /// and `predicted_sigma = sqrt(measurement^2 + packing^2 / k)`: the simulated packing
    /// variance enters for the simulated side only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lab_repeats: Option<usize>,
    /// Standard deviation of one lab repeat about the repeats' mean, pooled over the points.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lab_sigma: Option<f64>,
}

impl NoiseModel {
    /// The model of a target with `points` measured values, measurement sigma, packing sigma
    /// (with the number of repeats that estimated it), the ensemble size k of a simulated
    /// value, and the best fit's residuals.
    pub fn new(
        angle: f64,
        measurement_sigma: f64,
        (packing_sigma, packing_repeats): (f64, usize),
        ensemble: usize,
        best_residuals: &[f64],
    ) -> Self {
        let n = best_residuals.len();
        let share = 1.0 + 1.0 / ensemble.max(1) as f64;
        let predicted = (measurement_sigma.powi(2) + share * packing_sigma.powi(2)).sqrt();
        let ss: f64 = best_residuals.iter().map(|r| r * r).sum();
        let best_rms = (ss / n.max(1) as f64).sqrt();
        let lag: f64 = best_residuals.windows(2).map(|w| w[0] * w[1]).sum();
        let rho = if ss > 0.0 {
            (lag / ss).clamp(0.0, 0.99)
        } else {
            0.0
        };
        let effective = (n as f64 * (1.0 - rho) / (1.0 + rho)).clamp(1.0, n.max(1) as f64);
        let sigma = predicted.max(best_rms).max(1e-6);
        NoiseModel {
            angle,
            observable: Observable::Area,
            points: n,
            measurement_sigma,
            packing_sigma,
            packing_repeats,
            predicted_sigma: predicted,
            best_rms,
            sigma,
            autocorrelation: rho,
            effective_points: effective,
            common_mode_points: None,
            lab_repeats: None,
            lab_sigma: None,
        }
    }

    /// The model of a measurement that is the mean of repeated lab experiments with
    /// `scatter` (see [`Self::lab_repeats`]), the simulated side the mean of `ensemble`
    /// packings; unchanged for `None`.
    pub fn with_lab_scatter(
        mut self,
        scatter: Option<crate::measure::repeats::LabScatter>,
        ensemble: usize,
    ) -> Self {
        if let Some(s) = scatter {
            self.measurement_sigma = s.sigma_of_mean();
            self.predicted_sigma = (self.measurement_sigma.powi(2)
                + self.packing_sigma.powi(2) / ensemble.max(1) as f64)
                .sqrt();
            self.sigma = self.predicted_sigma.max(self.best_rms).max(1e-6);
            self.lab_repeats = Some(s.repeats);
            self.lab_sigma = Some(s.sigma);
        }
        self
    }

    /// The model with its effective points capped by the common mode of the packing noise,
    /// `points` from [`common_mode_points`] (see the field).
    pub fn with_common_mode(mut self, points: Option<f64>) -> Self {
        if let Some(p) = points {
            self.effective_points = self.effective_points.min(p);
            self.common_mode_points = Some(p);
        }
        self
    }

    /// -ln L of a mean square difference `ms`.
    pub fn misfit(&self, ms: f64) -> f64 {
        self.effective_points * ms / (2.0 * self.sigma * self.sigma)
    }
}

/// Independent points left by the packing noise, from the differences between runs of one
/// friction set on different packings (`pairs`, each the values of two runs at the same
/// points): sum over the pairs of mean(d^2) over sum of mean(d)^2, clamped to [1, n]. For
/// independent scatter mean(d)^2 is about mean(d^2) / n, so the ratio is about n; a shift
/// common to every point makes it 1. `None` without a pair or with identical runs.
pub fn common_mode_points(pairs: &[(&[f64], &[f64])]) -> Option<f64> {
    let (mut squares, mut means, mut n) = (0.0, 0.0, 0usize);
    for (a, b) in pairs {
        let d: Vec<f64> = a.iter().zip(*b).map(|(x, y)| x - y).collect();
        if d.is_empty() {
            continue;
        }
        let len = d.len() as f64;
        squares += d.iter().map(|x| x * x).sum::<f64>() / len;
        means += (d.iter().sum::<f64>() / len).powi(2);
        n = n.max(d.len());
    }
    (squares > 0.0).then(|| (squares / means.max(1e-300)).clamp(1.0, n as f64))
}

fn area() -> Observable {
    Observable::Area
}

/// Weighted quantile of values `v` with normalised weights `w`.
fn quantile(v: &[f64], w: &[f64], q: f64) -> f64 {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut cum = 0.0;
    for &i in &idx {
        cum += w[i];
        if cum >= q {
            return v[i];
        }
    }
    idx.last().map_or(f64::NAN, |&i| v[i])
}

/// Summarises a weighted sample: intervals at `level`, mean, std, MAP, correlation.
pub fn summarise(s: &WeightedSample, bounds: [[f64; 2]; 3], level: f64) -> Posterior {
    let w = s.weights();
    let tail = 0.5 * (1.0 - level);
    let mut intervals = [[0.0; 2]; 3];
    let mut median = [0.0; 3];
    let mut mean = [0.0; 3];
    let mut std = [0.0; 3];
    for k in 0..3 {
        let v: Vec<f64> = s.points.iter().map(|p| p[k]).collect();
        intervals[k] = [quantile(&v, &w, tail), quantile(&v, &w, 1.0 - tail)];
        median[k] = quantile(&v, &w, 0.5);
        mean[k] = v.iter().zip(&w).map(|(x, w)| x * w).sum();
        std[k] = v
            .iter()
            .zip(&w)
            .map(|(x, w)| w * (x - mean[k]).powi(2))
            .sum::<f64>()
            .sqrt();
    }
    let mut correlation = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            correlation[a][b] = if a == b {
                1.0
            } else if std[a] > 0.0 && std[b] > 0.0 {
                s.points
                    .iter()
                    .zip(&w)
                    .map(|(p, w)| w * (p[a] - mean[a]) * (p[b] - mean[b]))
                    .sum::<f64>()
                    / (std[a] * std[b])
            } else {
                0.0
            };
        }
    }
    let map = s
        .points
        .iter()
        .zip(&s.log_weights)
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or([0.0; 3], |p| *p.0);
    let relative_widths = [0, 1, 2].map(|k| {
        let range = bounds[k][1] - bounds[k][0];
        if range > 0.0 {
            (intervals[k][1] - intervals[k][0]) / range
        } else {
            0.0
        }
    });
    let poorly_determined = (0..3)
        .filter(|&k| relative_widths[k] > 1.0 / 3.0)
        .map(|k| NAMES[k].to_string())
        .collect();
    Posterior {
        level,
        intervals,
        relative_widths,
        relative_widths_on_mean: Some(relative_widths),
        median: Some(median),
        mean,
        std,
        map,
        correlation,
        poorly_determined,
        samples: s.points.len(),
        effective_samples: s.effective_size(),
        noise: Vec::new(),
        surrogate_points: 0,
        surrogate_lengths: Vec::new(),
        surrogate_noise: 0.0,
        note: String::new(),
        draws: s.resample(STORED_DRAWS),
    }
}

/// ln E[exp(-exp(g))] for g ~ N(mean, sd^2), by Gauss-Hermite quadrature (`nodes` from
/// [`gauss_hermite`]).
pub fn log_expected_likelihood(mean: f64, sd: f64, nodes: &[(f64, f64)]) -> f64 {
    log_expected_power(mean, sd, 1.0, nodes)
}

/// ln E[exp(-p exp(g))] for g ~ N(mean, sd^2): the p-th moment of the likelihood, by
/// Gauss-Hermite quadrature.
fn log_expected_power(mean: f64, sd: f64, p: f64, nodes: &[(f64, f64)]) -> f64 {
    let terms: Vec<f64> = nodes
        .iter()
        .map(|&(x, w)| {
            let g = mean + std::f64::consts::SQRT_2 * sd * x;
            (w / std::f64::consts::PI.sqrt()).ln() - p * g.exp()
        })
        .collect();
    let m = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    m + terms.iter().map(|t| (t - m).exp()).sum::<f64>().ln()
}

/// ln Var[exp(-exp(g))] for g ~ N(mean, sd^2): how little the surrogate knows the
/// likelihood there, the quantity the posterior refinement maximises (the MAXVAR rule of
/// Järvenpää, Gutmann, Pleska, Vehtari & Marttinen 2019, "Efficient acquisition rules for
/// model-based approximate Bayesian computation", Bayesian Analysis 14(2)).
/// Minus infinity where the surrogate is certain.
pub fn log_likelihood_variance(mean: f64, sd: f64, nodes: &[(f64, f64)]) -> f64 {
    if sd.is_nan() || sd <= 1e-12 {
        // certain (the surrogate clamps its variance at 0): no round-off variance
        return f64::NEG_INFINITY;
    }
    let first = log_expected_power(mean, sd, 1.0, nodes);
    let second = log_expected_power(mean, sd, 2.0, nodes);
    // Var = E[L^2] - E[L]^2 = E[L^2] (1 - E[L]^2 / E[L^2]), in logs
    let ratio = 2.0 * first - second;
    if ratio >= 0.0 || !ratio.is_finite() {
        return f64::NEG_INFINITY;
    }
    second + (-ratio.exp_m1()).ln()
}

/// The posterior of a misfit surrogate: `gp` models ln(1 + M(f)) over the unit cube of the
/// free axes. `n` quasi-random samples per stage.
pub fn on_surrogate(
    gp: &Gp,
    bounds: [[f64; 2]; 3],
    n: usize,
    level: f64,
) -> (Posterior, WeightedSample) {
    let free = free_axes(bounds);
    let nodes = gauss_hermite(12);
    let log_weight = |f: [f64; 3]| {
        let (m, s) = gp.predict(&to_unit(f, bounds, &free));
        log_expected_likelihood(m, s, &nodes)
    };
    let sample = sample(bounds, n, &log_weight);
    let mut p = summarise(&sample, bounds, level);
    let on_mean = |f: [f64; 3]| {
        let (m, _) = gp.predict(&to_unit(f, bounds, &free));
        log_expected_likelihood(m, 0.0, &nodes)
    };
    p.relative_widths_on_mean =
        Some(summarise(&self::sample(bounds, n, &on_mean), bounds, level).relative_widths);
    p.surrogate_points = gp.len();
    p.surrogate_lengths = gp.hyper().lengths.clone();
    p.surrogate_noise = gp.noise_std();
    (p, sample)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_hermite_integrates_polynomials_exactly() {
        let nodes = gauss_hermite(8);
        let pi = std::f64::consts::PI;
        // int e^{-x^2} x^k dx: sqrt(pi), 0, sqrt(pi)/2, 0, 3 sqrt(pi)/4
        let moments = [pi.sqrt(), 0.0, pi.sqrt() / 2.0, 0.0, 0.75 * pi.sqrt()];
        for (k, m) in moments.iter().enumerate() {
            let v: f64 = nodes.iter().map(|(x, w)| w * x.powi(k as i32)).sum();
            assert!((v - m).abs() < 1e-12, "moment {k}: {v} vs {m}");
        }
    }

    #[test]
    fn expected_likelihood_without_uncertainty_is_the_likelihood() {
        let nodes = gauss_hermite(12);
        let v = log_expected_likelihood(1.5f64.ln(), 0.0, &nodes);
        assert!((v + 1.5).abs() < 1e-12);
        // with uncertainty the weight lies between the likelihoods of the spread's ends
        let u = log_expected_likelihood(1.5f64.ln(), 0.5, &nodes);
        assert!(u > -1.5 * 1.65 && u < -1.5 / 1.65, "{u}");
    }

    /// Linear-Gaussian toy problem: data y_i = a + b x_i + noise (sd sigma), uniform prior on
    /// a box far wider than the posterior. The posterior is Gaussian with mean the least
    /// squares fit and covariance sigma^2 (X^T X)^-1.
    fn toy() -> (Vec<f64>, Vec<f64>, f64) {
        let xs: Vec<f64> = (0..20).map(|i| i as f64 / 19.0).collect();
        // fixed "noise" values so the test needs no generator
        let e = [
            0.3, -0.5, 0.1, 0.8, -0.2, -0.9, 0.4, 0.0, 0.6, -0.3, 0.2, -0.7, 0.5, -0.1, 0.9, -0.4,
            0.1, 0.3, -0.6, 0.2,
        ];
        let sigma = 0.05;
        let ys = xs
            .iter()
            .zip(e)
            .map(|(x, e)| 0.3 + 0.15 * x + sigma * e)
            .collect();
        (xs, ys, sigma)
    }

    fn closed_form(xs: &[f64], ys: &[f64], sigma: f64) -> ([f64; 2], [f64; 2], f64) {
        let n = xs.len() as f64;
        let (sx, sy) = (xs.iter().sum::<f64>(), ys.iter().sum::<f64>());
        let sxx: f64 = xs.iter().map(|x| x * x).sum();
        let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| x * y).sum();
        let det = n * sxx - sx * sx;
        let b = (n * sxy - sx * sy) / det;
        let a = (sy - b * sx) / n;
        let (var_a, var_b, cov) = (
            sigma * sigma * sxx / det,
            sigma * sigma * n / det,
            -sigma * sigma * sx / det,
        );
        (
            [a, b],
            [var_a.sqrt(), var_b.sqrt()],
            cov / (var_a * var_b).sqrt(),
        )
    }

    #[test]
    fn posterior_of_a_linear_gaussian_toy_matches_its_closed_form() {
        let (xs, ys, sigma) = toy();
        let (mean, sd, corr) = closed_form(&xs, &ys, sigma);
        // a = f_ss, b = f_sb, f_sw fixed
        let bounds = [[0.0, 0.6], [-0.1, 0.4], [0.1, 0.1]];
        let sse = |f: [f64; 3]| -> f64 {
            xs.iter()
                .zip(&ys)
                .map(|(x, y)| (y - f[0] - f[1] * x).powi(2))
                .sum()
        };
        let s = sample(bounds, 1 << 14, &|f| -sse(f) / (2.0 * sigma * sigma));
        let p = summarise(&s, bounds, 0.9);
        let z90 = 1.6448536269514722;
        for k in 0..2 {
            // mean within 2 % of a standard deviation, sd within 2 %, 90 % interval ends
            // within 3 % of a standard deviation of mean -+ 1.645 sd
            assert!(
                (p.mean[k] - mean[k]).abs() < 0.02 * sd[k],
                "mean {k}: {} vs {}",
                p.mean[k],
                mean[k]
            );
            assert!(
                (p.std[k] / sd[k] - 1.0).abs() < 0.02,
                "sd {k}: {} vs {}",
                p.std[k],
                sd[k]
            );
            for (end, sign) in [(0, -1.0), (1, 1.0)] {
                let want = mean[k] + sign * z90 * sd[k];
                assert!(
                    (p.intervals[k][end] - want).abs() < 0.03 * sd[k],
                    "interval {k}: {:?} vs {want}",
                    p.intervals[k]
                );
            }
        }
        assert!(
            (p.correlation[0][1] - corr).abs() < 0.02,
            "{} vs {corr}",
            p.correlation[0][1]
        );
        assert_eq!(p.intervals[2], [0.1, 0.1]);
        // a Gaussian's median is its mean; the stored draws have its mean and sd (256 draws:
        // standard error 0.06 sd, 4.4 % on the sd)
        let median = p.median.unwrap();
        assert_eq!(p.draws.len(), STORED_DRAWS);
        for k in 0..2 {
            assert!((median[k] - mean[k]).abs() < 0.03 * sd[k], "median {k}");
            let d: Vec<f64> = p.draws.iter().map(|f| f[k]).collect();
            let m = d.iter().sum::<f64>() / d.len() as f64;
            let v = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (d.len() - 1) as f64;
            assert!((m - mean[k]).abs() < 0.25 * sd[k], "draws' mean {k}: {m}");
            assert!(
                (v.sqrt() / sd[k] - 1.0).abs() < 0.15,
                "draws' sd {k}: {}",
                v.sqrt()
            );
        }
        // the second stage zoomed in: most samples carry weight
        assert!(p.effective_samples > 500.0, "{}", p.effective_samples);
    }

    #[test]
    fn posterior_on_a_surrogate_of_the_toy_misfit_matches_its_closed_form() {
        // the calibration's route: the Bayesian search spends 30 evaluations of the misfit M,
        // a GP of ln M is fitted to them and the weight integrated over its uncertainty
        use crate::calibrate::strategy::{
            bayes::BayesianSearch, Evaluator, FunctionEvaluator, Strategy,
        };
        let (xs, ys, _) = toy();
        let sigma = 0.15; // a posterior about a tenth of the search range wide
        let (mean, sd, _) = closed_form(&xs, &ys, sigma);
        let bounds = [[0.0, 0.6], [-0.1, 0.4], [0.1, 0.1]];
        let misfit = |f: [f64; 3]| -> f64 {
            xs.iter()
                .zip(&ys)
                .map(|(x, y)| (y - f[0] - f[1] * x).powi(2))
                .sum::<f64>()
                / (2.0 * sigma * sigma)
        };
        let mut ev = FunctionEvaluator::new(&misfit, bounds, 30, 2);
        BayesianSearch::default().run(&mut ev).unwrap();
        // ln(1 + M): smooth at the bottom of the bowl, where ln M has a narrow well
        let shifted: Vec<_> = ev
            .trials()
            .into_iter()
            .map(|mut t| {
                t.objective += 1.0;
                t
            })
            .collect();
        let (inputs, values) = crate::calibrate::strategy::bayes::surrogate_data(&shifted, bounds);
        let gp = Gp::fit(inputs, &values);
        let (p, _) = on_surrogate(&gp, bounds, 1 << 13, 0.9);
        // mean within a fifth of a standard deviation, sd within 20 %
        for k in 0..2 {
            assert!(
                (p.mean[k] - mean[k]).abs() < 0.2 * sd[k],
                "mean {k}: {} vs {} (sd {})",
                p.mean[k],
                mean[k],
                sd[k]
            );
            assert!(
                (p.std[k] / sd[k] - 1.0).abs() < 0.2,
                "sd {k}: {} vs {}",
                p.std[k],
                sd[k]
            );
        }
    }

    #[test]
    fn noise_model_counts_correlated_residuals_as_fewer() {
        let white = [0.01, -0.01, 0.01, -0.01, 0.01, -0.01];
        let m = NoiseModel::new(19.0, 0.0, (0.0, 0), 1, &white);
        assert_eq!(m.effective_points, 6.0);
        let late: Vec<f64> = (0..50).map(|i| 0.01 * (i as f64 / 50.0)).collect();
        let m = NoiseModel::new(19.0, 0.0, (0.0, 0), 1, &late);
        assert!(m.autocorrelation > 0.9 && m.effective_points < 3.0, "{m:?}");
        // sigma never below the best fit's RMS
        assert!(m.sigma >= m.best_rms);
    }

    #[test]
    fn a_shift_common_to_every_point_counts_as_one_point() {
        // alternating scatter: the mean of the differences vanishes, every point counts
        let a: Vec<f64> = (0..40)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let zero = vec![0.0; 40];
        assert_eq!(common_mode_points(&[(&a, &zero)]), Some(40.0));
        // one packing faster everywhere: one point
        let shifted: Vec<f64> = (0..40).map(|i| 2.0 + 0.01 * (i % 3) as f64).collect();
        let p = common_mode_points(&[(&shifted, &zero)]).unwrap();
        assert!(p < 1.001, "{p}");
        // half shift, half scatter: mean(d^2) = 1 + 1 = 2 over mean(d)^2 = 1 gives 2
        let half: Vec<f64> = a.iter().map(|x| x + 1.0).collect();
        assert!((common_mode_points(&[(&half, &zero)]).unwrap() - 2.0).abs() < 1e-12);
        // the cap on the effective points: white residuals count 40, the common mode 2
        let m = NoiseModel::new(19.0, 0.0, (0.0, 0), 1, &a).with_common_mode(Some(2.0));
        assert_eq!((m.effective_points, m.common_mode_points), (2.0, Some(2.0)));
        let m = NoiseModel::new(19.0, 0.0, (0.0, 0), 1, &a).with_common_mode(Some(80.0));
        assert_eq!(m.effective_points, 40.0);
        assert_eq!(common_mode_points(&[]), None);
    }

    #[test]
    fn lab_repeats_replace_the_datas_packing_noise_by_their_own_scatter() {
        // three repeats scattering by 0.006 each: their mean by 0.006 / sqrt 3; the simulated
        // packing noise 0.004 enters once, for the simulated side: sqrt(12 + 16) x 1e-3
        let scatter = crate::measure::repeats::LabScatter {
            repeats: 3,
            sigma: 0.006,
        };
        let m = NoiseModel::new(19.0, 0.001, (0.004, 1), 1, &[0.0; 4])
            .with_lab_scatter(Some(scatter), 1);
        assert!((m.measurement_sigma - 0.006 / 3f64.sqrt()).abs() < 1e-15);
        assert!((m.predicted_sigma - 28f64.sqrt() * 1e-3).abs() < 1e-15);
        assert_eq!((m.lab_repeats, m.lab_sigma), (Some(3), Some(0.006)));
        // with an ensemble of 4 the simulated part is divided by 4
        let m4 = NoiseModel::new(19.0, 0.001, (0.004, 1), 4, &[0.0; 4])
            .with_lab_scatter(Some(scatter), 4);
        assert!((m4.predicted_sigma - 16f64.sqrt() * 1e-3).abs() < 1e-15);
        // no repeats: unchanged
        let one = NoiseModel::new(19.0, 0.001, (0.004, 1), 1, &[0.0; 4]);
        assert_eq!(one.clone().with_lab_scatter(None, 1), one);
    }

    #[test]
    fn an_ensemble_keeps_the_datas_packing_noise_and_divides_its_own() {
        // measurement 0.003, packing 0.004: one packing sqrt(9 + 2 * 16) = sqrt(41) (x 1e-3),
        // the mean of 4 packings sqrt(9 + 1.25 * 16) = sqrt(29)
        let r = [0.0; 4];
        let one = NoiseModel::new(19.0, 0.003, (0.004, 1), 1, &r);
        let four = NoiseModel::new(19.0, 0.003, (0.004, 1), 4, &r);
        assert!((one.predicted_sigma - 41f64.sqrt() * 1e-3).abs() < 1e-15);
        assert!((four.predicted_sigma - 29f64.sqrt() * 1e-3).abs() < 1e-15);
    }
}
