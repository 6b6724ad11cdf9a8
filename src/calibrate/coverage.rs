//! Whether intervals mean what they say: over many twins made at known truths, the share of
//! level-`q` intervals that hold the truth should be about `q`, and the truth's rank among the
//! posterior draws should be uniform (simulation-based calibration, Talts et al. 2018,
//! arXiv:1804.06788, Algorithm 1). These are the tools of a coverage study; the test below
//! checks them on a linear-Gaussian model whose posterior is known, sampled as a
//! calibration samples it.

use serde::{Deserialize, Serialize};

/// The coverage of one coefficient's intervals over a set of twins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Twins whose interval holds the truth.
    pub covered: usize,
    /// Twins.
    pub total: usize,
    /// covered / total.
    pub share: f64,
    /// The Wilson score 95 % range of the true coverage given that share (Wilson 1927,
    /// *J. Am. Stat. Assoc.* 22, 209): what the share can tell with this many twins.
    pub range_95: [f64; 2],
}

/// The coverage of `intervals[i]` (low, high) for `truths[i]`; ends inclusive.
pub fn coverage(truths: &[f64], intervals: &[[f64; 2]]) -> Coverage {
    let total = truths.len().min(intervals.len());
    let covered = truths
        .iter()
        .zip(intervals)
        .filter(|(t, [lo, hi])| lo <= *t && *t <= hi)
        .count();
    let share = if total > 0 {
        covered as f64 / total as f64
    } else {
        f64::NAN
    };
    Coverage {
        covered,
        total,
        share,
        range_95: wilson(covered, total, 1.959963984540054),
    }
}

/// The Wilson score interval of a binomial share with `z` standard normal deviates.
pub fn wilson(successes: usize, trials: usize, z: f64) -> [f64; 2] {
    if trials == 0 {
        return [0.0, 1.0];
    }
    let n = trials as f64;
    let p = successes as f64 / n;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// The SBC rank of `truth` among posterior `draws`: how many draws lie below it (0 to L for
/// L draws). Over twins with truths drawn from the prior, the ranks are uniform on 0..=L when
/// the posterior is right.
pub fn sbc_rank(draws: &[f64], truth: f64) -> usize {
    draws.iter().filter(|&&d| d < truth).count()
}

/// Counts of `ranks` (each 0..=draws) in `bins` equal bins, for an SBC histogram.
pub fn rank_histogram(ranks: &[usize], draws: usize, bins: usize) -> Vec<usize> {
    let mut h = vec![0; bins.max(1)];
    for &r in ranks {
        let b = (r * bins / (draws + 1)).min(bins - 1);
        h[b] += 1;
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::posterior::{sample, summarise};
    use crate::rng::SplitMix64;

    #[test]
    fn wilson_ranges_are_those_of_the_tables() {
        // 18 of 20: 0.699-0.972 (e.g. Newcombe 1998, Stat. Med. 17, 857, method 3)
        let [lo, hi] = wilson(18, 20, 1.959963984540054);
        assert!(
            (lo - 0.699).abs() < 1e-3 && (hi - 0.972).abs() < 1e-3,
            "{lo} {hi}"
        );
        // none of 10: 0-0.278
        let [lo, hi] = wilson(0, 10, 1.959963984540054);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-3, "{hi}");
        let c = coverage(&[0.5, 0.5, 0.5], &[[0.4, 0.6], [0.5, 0.7], [0.6, 0.7]]);
        assert_eq!((c.covered, c.total), (2, 3));
        assert_eq!(sbc_rank(&[0.1, 0.2, 0.3], 0.25), 2);
        assert_eq!(rank_histogram(&[0, 1, 2, 3], 3, 2), vec![2, 2]);
    }

    /// 200 twins of the linear-Gaussian model y_i = a + b x_i + e_i (sd 0.05, 20 points),
    /// truths drawn from a uniform prior, each posterior sampled on the calibration's
    /// quasi-random sampler: the 90 % intervals cover 85-95 % of the truths, the 50 % ones
    /// 40-60 %, and the SBC ranks among the stored draws fill four bins evenly (each within
    /// 30-70 of 50).
    #[test]
    fn intervals_of_a_known_posterior_cover_as_they_say() {
        let mut rng = SplitMix64::new(33);
        let xs: Vec<f64> = (0..20).map(|i| i as f64 / 19.0).collect();
        let sigma = 0.05;
        // the prior: a in [0.2, 0.4], b in [0.05, 0.25], wide against the posterior (sd
        // about 0.02 and 0.04) so that it barely truncates it
        let bounds = [[0.0, 0.6], [-0.15, 0.45], [0.1, 0.1]];
        let (mut truths, mut i90, mut i50) = (
            vec![Vec::new(); 2],
            vec![Vec::new(); 2],
            vec![Vec::new(); 2],
        );
        let mut ranks = vec![Vec::new(); 2];
        for _ in 0..200 {
            let truth = [0.2 + 0.2 * rng.uniform(), 0.05 + 0.2 * rng.uniform()];
            let ys: Vec<f64> = xs
                .iter()
                .map(|x| truth[0] + truth[1] * x + sigma * rng.normal())
                .collect();
            let misfit = |f: [f64; 3]| -> f64 {
                xs.iter()
                    .zip(&ys)
                    .map(|(x, y)| (y - f[0] - f[1] * x).powi(2))
                    .sum::<f64>()
                    / (2.0 * sigma * sigma)
            };
            let s = sample(bounds, 4096, &|f| -misfit(f));
            let p90 = summarise(&s, bounds, 0.9);
            let p50 = summarise(&s, bounds, 0.5);
            for k in 0..2 {
                truths[k].push(truth[k]);
                i90[k].push(p90.intervals[k]);
                i50[k].push(p50.intervals[k]);
                let draws: Vec<f64> = p90.draws.iter().map(|d| d[k]).collect();
                ranks[k].push(sbc_rank(&draws, truth[k]));
            }
        }
        for k in 0..2 {
            let c90 = coverage(&truths[k], &i90[k]);
            let c50 = coverage(&truths[k], &i50[k]);
            assert!(
                (0.85..=0.95).contains(&c90.share),
                "90 % of coefficient {k}: {c90:?}"
            );
            assert!(
                (0.40..=0.60).contains(&c50.share),
                "50 % of coefficient {k}: {c50:?}"
            );
            let h = rank_histogram(&ranks[k], 256, 4);
            eprintln!(
                "coefficient {k}: 90 % cover {:.3} {:?}, 50 % cover {:.3}, ranks {h:?}",
                c90.share, c90.range_95, c50.share
            );
            assert!(
                h.iter().all(|&n| (30..=70).contains(&n)),
                "ranks of {k}: {h:?}"
            );
        }
    }
}
