//! A Gaussian likelihood whose covariance sees the correlated packing noise: low rank plus
//! diagonal, estimated from the repeats' difference vectors.
//!
//! The packing noise of an avalanche is correlated across the points of an observable: a
//! packing that flows faster is ahead at every time and at every station. The residual
//! r = s - v of an observable (simulated minus measured, its n values) then has a covariance
//! C far from sigma^2 I, and its likelihood is `-ln L = (r^T C^-1 r + ln det C) / 2`
//! (+ n ln(2 pi) / 2). C is estimated from samples of the noise:
//!
//! - **simulated packings**: runs of one friction set on two packings differ by d = s_a - s_b,
//!   of covariance 2 C_pack;
//! - **lab repeats**: R repeated experiments scatter about their mean by e_r = v_r - v_mean,
//!   sum_r e_r e_r^T / (R - 1) estimating C_lab, the covariance of one repeat (its
//!   measurement noise and its packing variation together).
//!
//! The residual of a simulated ensemble mean of k packings against the lab's mean of R
//! repeats has C = C_pack / k + C_lab / R; against a single measured file, which is itself one
//! realisation of the packing noise, C = (1 + 1/k) C_pack + sigma_m^2 I with sigma_m the
//! measurement sigma.
//!
//! A handful of samples estimate an n x n covariance badly (rank m << n, and the inverse of a
//! sample covariance is biased high: far too narrow a posterior), so each group's sample
//! covariance S is replaced by its probabilistic-PCA estimate (Tipping & Bishop 1999,
//! *J. R. Stat. Soc. B* 61, 611, eqs. 7-8): the q leading principal components,
//! `W W^T` with W = U_q (Lambda_q - delta I)^(1/2), plus `delta I`, delta the mean of the
//! discarded eigenvalues (the trace is kept). q counts the eigenvalues above the largest
//! that white noise of variance delta gives with m samples of n values, the
//! Marchenko-Pastur edge delta (1 + sqrt(n/m))^2 (Marchenko & Pastur 1967) with a margin
//! for its fluctuation, so a component is kept only when the samples see it beyond chance. C stays low rank plus diagonal, and
//! `r^T C^-1 r` and `ln det C` follow from the Woodbury identity and the matrix determinant
//! lemma in O(n m^2) (Golub & Van Loan, *Matrix Computations*, 4th ed., 2.1.4).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// A covariance `diagonal I + sum_j u_j u_j^T` over n values.
#[derive(Debug, Clone)]
pub struct LowRank {
    /// The diagonal part (variance, the observable's unit squared).
    pub diagonal: f64,
    /// The factors u_j (each of n values).
    pub factors: Vec<Vec<f64>>,
    /// Cholesky factor of `diagonal I_m + U^T U` (m x m).
    inner: Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>,
}

/// How an observable's covariance was estimated, as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CovarianceSummary {
    /// Difference vectors of simulated packings (pairs of runs at one friction).
    pub packing_pairs: usize,
    /// Lab repeats whose deviations from their mean entered (0 for one measured file).
    pub lab_repeats: usize,
    /// Rank of the low-rank part.
    pub rank: usize,
    /// Principal components kept: of the simulated packings, of the lab repeats.
    pub components: [usize; 2],
    /// The diagonal part's standard deviation (unit of the observable).
    pub diagonal_sigma: f64,
    /// sqrt(tr C / n): the covariance's mean standard deviation per value.
    pub mean_sigma: f64,
    /// ln det C of the scaled covariance (constant in the friction, so it cancels in the
    /// posterior; recorded for comparisons between noise models).
    pub log_det: f64,
    /// r^T C^-1 r of the best fit before scaling.
    pub best_chi2: f64,
    /// Factor applied to C: max(1, best_chi2 / n), raised when the best fit misses by more
    /// than the estimated noise explains (as the scalar model raises sigma to the best RMS).
    pub scale: f64,
}

impl LowRank {
    /// The covariance from its parts; factors of another length than the first are an
    /// error of the caller (debug assertion).
    pub fn new(diagonal: f64, factors: Vec<Vec<f64>>) -> Self {
        let n = factors.first().map_or(0, Vec::len);
        debug_assert!(factors.iter().all(|u| u.len() == n));
        let m = factors.len();
        let mut inner = DMatrix::<f64>::zeros(m, m);
        for a in 0..m {
            for b in 0..=a {
                let g = dot(&factors[a], &factors[b]);
                inner[(a, b)] = g;
                inner[(b, a)] = g;
            }
            inner[(a, a)] += diagonal;
        }
        let inner = (m > 0).then(|| inner.cholesky()).flatten();
        LowRank {
            diagonal,
            factors,
            inner,
        }
    }

    /// The covariance times `s`.
    pub fn scaled(&self, s: f64) -> Self {
        let r = s.sqrt();
        LowRank::new(
            self.diagonal * s,
            self.factors
                .iter()
                .map(|u| u.iter().map(|x| x * r).collect())
                .collect(),
        )
    }

    /// r^T C^-1 r, by Woodbury: (r^T r - z^T (d I + U^T U)^-1 z) / d with z = U^T r.
    pub fn quadratic(&self, r: &[f64]) -> f64 {
        let rr = dot(r, r);
        let Some(inner) = &self.inner else {
            return rr / self.diagonal;
        };
        let z = DVector::from_iterator(self.factors.len(), self.factors.iter().map(|u| dot(u, r)));
        let solved = inner.solve(&z);
        (rr - z.dot(&solved)) / self.diagonal
    }

    /// ln det C for n values: (n - m) ln d + ln det(d I_m + U^T U).
    pub fn log_det(&self, n: usize) -> f64 {
        let m = self.factors.len();
        let inner = self.inner.as_ref().map_or(0.0, |c| {
            2.0 * c.l().diagonal().iter().map(|x| x.ln()).sum::<f64>()
        });
        (n - m.min(n)) as f64 * self.diagonal.ln() + inner
    }

    /// tr C / n over n values.
    pub fn mean_variance(&self, n: usize) -> f64 {
        self.diagonal + self.factors.iter().map(|u| dot(u, u)).sum::<f64>() / n.max(1) as f64
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The probabilistic-PCA estimate of the covariance S = (1/m) sum x_k x_k^T of m zero-mean
/// samples x_k of n values (see the module doc): (delta, the factors W's columns).
pub fn ppca(samples: &[Vec<f64>]) -> (f64, Vec<Vec<f64>>) {
    let m = samples.len();
    let n = samples.first().map_or(0, Vec::len);
    if m == 0 || n == 0 {
        return (0.0, Vec::new());
    }
    let mf = m as f64;
    // the nonzero eigenvalues of S are those of the Gram matrix G / m (m x m), with
    // eigenvectors v = X w / sqrt(m lambda)
    let gram = DMatrix::from_fn(m, m, |a, b| dot(&samples[a], &samples[b]) / mf);
    let eigen = gram.symmetric_eigen();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let values: Vec<f64> = order
        .iter()
        .map(|&k| eigen.eigenvalues[k].max(0.0))
        .collect();
    let trace: f64 = values.iter().sum();
    // the Marchenko-Pastur edge, with a margin of about two Tracy-Widom scales (relative
    // m^(-2/3)) for the largest noise eigenvalue's fluctuation with few samples
    let edge = (1.0 + (n as f64 / mf).sqrt()).powi(2) * (1.0 + 2.0 * mf.powf(-2.0 / 3.0));
    let mut q = 0;
    let mut delta = trace / n as f64;
    for _ in 0..m {
        let kept = values
            .iter()
            .take_while(|&&v| v > edge * delta)
            .count()
            .min(m.min(n - 1));
        let rest: f64 = values[kept..].iter().sum();
        let next = rest / (n - kept) as f64;
        let settled = kept == q;
        q = kept;
        delta = next;
        if settled {
            break;
        }
    }
    let factors = order[..q]
        .iter()
        .zip(&values)
        .map(|(&k, &lambda)| {
            let w = eigen.eigenvectors.column(k);
            // unit eigenvector of S, times sqrt(lambda - delta)
            let norm = (mf * lambda).sqrt();
            let scale = (lambda - delta).max(0.0).sqrt() / norm;
            (0..n)
                .map(|i| scale * (0..m).map(|j| w[j] * samples[j][i]).sum::<f64>())
                .collect()
        })
        .collect();
    (delta, factors)
}

/// The noise samples of one observable's residual, each with the weight its covariance
/// enters C with.
#[derive(Debug, Clone, Default)]
pub struct NoiseSamples {
    /// Differences d = s_a - s_b of runs at one friction on two packings.
    pub packing_pairs: Vec<Vec<f64>>,
    /// Weight of C_pack in C: 1/k against lab repeats, 1 + 1/k against one measured file.
    pub packing_weight: f64,
    /// Deviations e_r of each lab repeat from the repeats' mean (empty for one file).
    pub lab_deviations: Vec<Vec<f64>>,
    /// Variance of independent measurement noise added on the diagonal (sigma_m^2; 0 with
    /// lab repeats, whose scatter holds it).
    pub measurement_variance: f64,
}

/// The low-rank-plus-diagonal C of the residual from its noise samples (see the module doc),
/// with the principal components kept per group; `None` with fewer than 2 samples in all
/// (a lab's R repeats count R - 1), or no variance.
pub fn estimate(samples: &NoiseSamples) -> Option<(LowRank, [usize; 2])> {
    let pairs = samples.packing_pairs.len();
    let repeats = samples.lab_deviations.len();
    let lab = repeats >= 2;
    if pairs + if lab { repeats - 1 } else { 0 } < 2 {
        return None;
    }
    let mut diagonal = samples.measurement_variance;
    let mut factors: Vec<Vec<f64>> = Vec::new();
    let mut components = [0; 2];
    let mut add = |x: Vec<Vec<f64>>, weight: f64, slot: usize| {
        let (delta, w) = ppca(&x);
        components[slot] = w.len();
        diagonal += weight * delta;
        let r = weight.sqrt();
        factors.extend(
            w.into_iter()
                .map(|u| u.into_iter().map(|v| v * r).collect()),
        );
    };
    // simulated: x = d / sqrt(2), so that (1/m) sum x x^T estimates C_pack
    if pairs > 0 {
        let x = samples
            .packing_pairs
            .iter()
            .map(|d| d.iter().map(|v| v / 2f64.sqrt()).collect())
            .collect();
        add(x, samples.packing_weight, 0);
    }
    // lab: x = e sqrt(R / (R - 1)), so that (1/R) sum x x^T = sum e e^T / (R - 1) = C_lab;
    // the mean of R repeats has C_lab / R
    if lab {
        let r = repeats as f64;
        let x = samples
            .lab_deviations
            .iter()
            .map(|e| e.iter().map(|v| v * (r / (r - 1.0)).sqrt()).collect())
            .collect();
        add(x, 1.0 / r, 1);
    }
    let n = samples
        .packing_pairs
        .first()
        .or(samples.lab_deviations.first())
        .map_or(0, Vec::len);
    let total = diagonal + factors.iter().map(|u| dot(u, u)).sum::<f64>() / n.max(1) as f64;
    if total.is_nan() || total <= 0.0 {
        return None;
    }
    // keep C well conditioned: the diagonal at least 1e-3 of the mean variance
    let diagonal = diagonal.max(1e-3 * total);
    Some((LowRank::new(diagonal, factors), components))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// The second mode: a bump over the points (not in the span of a line).
    fn bump(i: usize, n: usize) -> f64 {
        (std::f64::consts::PI * i as f64 / (n - 1) as f64).sin()
    }

    /// C = s^2 I + a^2 1 1^T + b^2 g g^T as a dense matrix, g a bump.
    fn dense(n: usize, s: f64, a: f64, b: f64) -> DMatrix<f64> {
        let g: Vec<f64> = (0..n).map(|i| bump(i, n)).collect();
        DMatrix::from_fn(n, n, |i, j| {
            a * a + b * b * g[i] * g[j] + if i == j { s * s } else { 0.0 }
        })
    }

    /// A draw of N(0, s^2 I + a^2 1 1^T + b^2 g g^T).
    fn draw(rng: &mut SplitMix64, n: usize, s: f64, a: f64, b: f64) -> Vec<f64> {
        let (za, zb) = (rng.normal(), rng.normal());
        (0..n)
            .map(|i| s * rng.normal() + a * za + b * zb * bump(i, n))
            .collect()
    }

    #[test]
    fn woodbury_and_the_determinant_lemma_match_the_dense_matrix() {
        let mut rng = SplitMix64::new(3);
        let n = 12;
        let factors: Vec<Vec<f64>> = (0..3)
            .map(|_| (0..n).map(|_| rng.normal()).collect())
            .collect();
        let c = LowRank::new(0.3, factors.clone());
        let mut dense = DMatrix::<f64>::identity(n, n) * 0.3;
        for u in &factors {
            let u = DVector::from_vec(u.clone());
            dense += &u * u.transpose();
        }
        let r: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let rv = DVector::from_vec(r.clone());
        let chol = dense.clone().cholesky().unwrap();
        let want = rv.dot(&chol.solve(&rv));
        assert!(
            (c.quadratic(&r) - want).abs() < 1e-9 * want,
            "{}",
            c.quadratic(&r)
        );
        let log_det = 2.0 * chol.l().diagonal().iter().map(|x| x.ln()).sum::<f64>();
        assert!((c.log_det(n) - log_det).abs() < 1e-9, "{}", c.log_det(n));
        let scaled = c.scaled(4.0);
        assert!((scaled.quadratic(&r) - want / 4.0).abs() < 1e-9 * want);
        assert!((c.mean_variance(n) - dense.trace() / n as f64).abs() < 1e-12);
    }

    #[test]
    fn ppca_keeps_the_modes_the_samples_see_and_the_trace() {
        let mut rng = SplitMix64::new(5);
        // white noise: no component, delta the variance
        let white: Vec<Vec<f64>> = (0..20)
            .map(|_| draw(&mut rng, 40, 0.01, 0.0, 0.0))
            .collect();
        let (delta, w) = ppca(&white);
        assert!(w.is_empty(), "{}", w.len());
        assert!((delta.sqrt() / 0.01 - 1.0).abs() < 0.1, "{delta}");
        // a common mode and a bump over weak white noise: two components, of the right size
        let modes: Vec<Vec<f64>> = (0..30)
            .map(|_| draw(&mut rng, 40, 0.001, 0.01, 0.02))
            .collect();
        let (delta, w) = ppca(&modes);
        assert_eq!(w.len(), 2, "delta {delta}");
        assert!((delta.sqrt() / 0.001 - 1.0).abs() < 0.3, "{delta}");
        // the variance of the points' mean, a^2 + b^2 mean(g)^2, to the sampling error of 30
        // draws
        let g = (0..40).map(|i| bump(i, 40)).sum::<f64>() / 40.0;
        let want = 0.01f64.powi(2) + (0.02 * g).powi(2);
        let got: f64 = w
            .iter()
            .map(|u| (u.iter().sum::<f64>() / 40.0).powi(2))
            .sum();
        assert!(
            (got / want).sqrt() > 0.65 && (got / want).sqrt() < 1.35,
            "{got} vs {want}"
        );
        // the trace is kept
        let trace: f64 = modes.iter().map(|x| dot(x, x)).sum::<f64>() / 30.0;
        let kept = 40.0 * delta + w.iter().map(|u| dot(u, u)).sum::<f64>();
        assert!((kept / trace - 1.0).abs() < 1e-9, "{kept} {trace}");
    }

    /// The toy of the issue: y = theta_1 + theta_2 x + e with e ~ N(0, C), C = s^2 I plus a
    /// common mode and a bump (a packing that flows faster is ahead everywhere, most in the
    /// middle), flat prior, n = 40 points. The posterior is Gaussian with covariance
    /// (X^T C^-1 X)^-1 and mean (X^T C^-1 X)^-1 X^T C^-1 y.
    struct Toy {
        xs: Vec<f64>,
        ys: Vec<f64>,
        /// C estimated from `m` lab repeats and `m` pairs of simulated packings.
        estimated: LowRank,
        /// Its principal components (packings, lab).
        components: [usize; 2],
        /// The residual's true covariance C (1 + 1/m).
        exact: DMatrix<f64>,
    }

    const TOY: (usize, f64, f64, f64) = (40, 0.004, 0.01, 0.02);

    fn toy(m: usize, seed: u64) -> Toy {
        let (n, s, a, b) = TOY;
        let mut rng = SplitMix64::new(seed);
        let xs: Vec<f64> = (0..n).map(|i| i as f64 / (n - 1) as f64).collect();
        // the residual of one simulated packing (C_pack) against the lab's mean of m repeats
        // (C_lab / m), both of the same shape here
        let lab: Vec<Vec<f64>> = (0..m).map(|_| draw(&mut rng, n, s, a, b)).collect();
        let mean: Vec<f64> = (0..n)
            .map(|i| lab.iter().map(|v| v[i]).sum::<f64>() / m as f64)
            .collect();
        let pairs: Vec<Vec<f64>> = (0..m)
            .map(|_| {
                let (u, v) = (draw(&mut rng, n, s, a, b), draw(&mut rng, n, s, a, b));
                u.iter().zip(&v).map(|(p, q)| p - q).collect()
            })
            .collect();
        let samples = NoiseSamples {
            packing_pairs: pairs,
            packing_weight: 1.0,
            lab_deviations: lab
                .iter()
                .map(|v| v.iter().zip(&mean).map(|(x, m)| x - m).collect())
                .collect(),
            measurement_variance: 0.0,
        };
        let (estimated, components) = estimate(&samples).unwrap();
        let noise = draw(&mut rng, n, s, a, b);
        let ys = xs
            .iter()
            .zip(&noise)
            .map(|(x, e)| 0.3 + 0.15 * x + e)
            .collect();
        Toy {
            xs,
            ys,
            estimated,
            components,
            exact: dense(n, s, a, b) * (1.0 + 1.0 / m as f64),
        }
    }

    /// The closed-form posterior (means, sds) of the toy's line under covariance `c`.
    fn line_posterior(t: &Toy, c: &DMatrix<f64>) -> ([f64; 2], [f64; 2]) {
        let n = t.xs.len();
        let design = DMatrix::from_fn(n, 2, |i, j| if j == 0 { 1.0 } else { t.xs[i] });
        let inv = c.clone().try_inverse().unwrap();
        let cov = (design.transpose() * &inv * &design).try_inverse().unwrap();
        let mean = &cov * design.transpose() * &inv * DVector::from_vec(t.ys.clone());
        ([mean[0], mean[1]], [cov[(0, 0)].sqrt(), cov[(1, 1)].sqrt()])
    }

    fn to_dense(c: &LowRank, n: usize) -> DMatrix<f64> {
        let mut d = DMatrix::<f64>::identity(n, n) * c.diagonal;
        for u in &c.factors {
            let u = DVector::from_vec(u.clone());
            d += &u * u.transpose();
        }
        d
    }

    /// With C estimated from 400 lab repeats and 400 pairs, the posterior sampled as the
    /// calibration samples it matches the closed form with the true C: means within 0.1 sd,
    /// sds within 15 %; independent points with the same per-point variance are too narrow.
    #[test]
    fn the_posterior_with_the_estimated_covariance_matches_the_closed_form() {
        let t = toy(400, 2027);
        assert_eq!(t.components, [2, 2], "the two modes, in both groups");
        let (mean_true, sd_true) = line_posterior(&t, &t.exact);
        let bounds = [[-0.5, 1.1], [-0.8, 1.1], [0.1, 0.1]];
        let residual = |f: [f64; 3]| -> Vec<f64> {
            t.xs.iter()
                .zip(&t.ys)
                .map(|(x, y)| f[0] + f[1] * x - y)
                .collect()
        };
        let log_weight = |f: [f64; 3]| -0.5 * t.estimated.quadratic(&residual(f));
        let sample = crate::calibrate::posterior::sample(bounds, 16384, &log_weight);
        let p = crate::calibrate::posterior::summarise(&sample, bounds, 0.9);
        for k in 0..2 {
            assert!(
                (p.mean[k] - mean_true[k]).abs() < 0.1 * sd_true[k],
                "mean {k}: {} vs {} (sd {})",
                p.mean[k],
                mean_true[k],
                sd_true[k]
            );
            assert!(
                (p.std[k] / sd_true[k] - 1.0).abs() < 0.15,
                "sd {k}: {} vs {}",
                p.std[k],
                sd_true[k]
            );
        }
        let n = t.xs.len() as f64;
        let var = t.exact.trace() / n;
        let white = |f: [f64; 3]| -0.5 * residual(f).iter().map(|r| r * r).sum::<f64>() / var;
        let w = crate::calibrate::posterior::summarise(
            &crate::calibrate::posterior::sample(bounds, 16384, &white),
            bounds,
            0.9,
        );
        assert!(
            w.std[0] < 0.75 * sd_true[0],
            "{} vs {}",
            w.std[0],
            sd_true[0]
        );
    }

    /// Why `calibrate` keeps the scalar likelihood: the inverse of a covariance estimated from
    /// few samples is biased high. On the same toy, with 40 repeats and 40 pairs (already far
    /// more than a lab's 3 repeats and a calibration's few repeated friction sets) the
    /// intercept's sd comes out 34-44 % too narrow on seeds 1-3, with 100 of each 18-25 %,
    /// with 400 3-9 % (asserted: below 0.8, between that and 1, within 12 %).
    #[test]
    fn a_covariance_from_few_repeats_gives_too_narrow_a_posterior() {
        let ratio = |m: usize, seed: u64| {
            let t = toy(m, seed);
            let exact = line_posterior(&t, &t.exact).1[0];
            line_posterior(&t, &to_dense(&t.estimated, t.xs.len())).1[0] / exact
        };
        for seed in [1, 2, 3] {
            eprintln!(
                "seed {seed}: {} {} {}",
                ratio(40, seed),
                ratio(100, seed),
                ratio(400, seed)
            );
            let few = ratio(40, seed);
            assert!(few < 0.8, "40 samples, seed {seed}: sd ratio {few}");
            let more = ratio(100, seed);
            assert!(few < more && more < 1.0, "seed {seed}: {few} {more}");
            let many = ratio(400, seed);
            assert!(
                (many - 1.0).abs() < 0.12,
                "400 samples, seed {seed}: {many}"
            );
        }
    }
}
