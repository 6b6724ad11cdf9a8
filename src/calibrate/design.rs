//! Space-filling point sets of the unit cube: seeded Latin hypercubes for the Bayesian
//! search's first design, and the Halton sequence for quasi-random sampling of the posterior
//! and of acquisition candidates. Both are deterministic.

use crate::rng::SplitMix64;

/// The first primes: the Halton bases of up to 8 dimensions.
const PRIMES: [u64; 8] = [2, 3, 5, 7, 11, 13, 17, 19];

/// Radical inverse of `i` in base `b` (van der Corput).
pub fn radical_inverse(mut i: u64, b: u64) -> f64 {
    let mut f = 1.0;
    let mut r = 0.0;
    while i > 0 {
        f /= b as f64;
        r += f * (i % b) as f64;
        i /= b;
    }
    r
}

/// Point `i` (from 1) of the `d`-dimensional Halton sequence, shifted modulo 1 by `shift`
/// (a Cranley-Patterson rotation; zeros for the plain sequence). `d` is at most 8.
pub fn halton(i: u64, d: usize, shift: &[f64]) -> Vec<f64> {
    (0..d)
        .map(|k| {
            let v = radical_inverse(i, PRIMES[k]) + shift.get(k).copied().unwrap_or(0.0);
            v - v.floor()
        })
        .collect()
}

/// A Latin hypercube of `n` points in `d` dimensions: each axis cut into `n` equal strata,
/// one point per stratum, jittered within it, strata paired by seeded shuffles. Of
/// `tries` such designs, the one whose closest pair is farthest apart (maximin).
pub fn latin_hypercube(n: usize, d: usize, seed: u64, tries: usize) -> Vec<Vec<f64>> {
    let mut rng = SplitMix64::new(seed);
    let mut best: Option<(f64, Vec<Vec<f64>>)> = None;
    for _ in 0..tries.max(1) {
        let mut columns: Vec<Vec<f64>> = Vec::with_capacity(d);
        for _ in 0..d {
            let mut strata: Vec<usize> = (0..n).collect();
            // Fisher-Yates shuffle
            for i in (1..n).rev() {
                let j = (rng.uniform() * (i + 1) as f64) as usize;
                strata.swap(i, j.min(i));
            }
            columns.push(
                strata
                    .iter()
                    .map(|&s| (s as f64 + rng.uniform()) / n as f64)
                    .collect(),
            );
        }
        let points: Vec<Vec<f64>> = (0..n)
            .map(|i| (0..d).map(|k| columns[k][i]).collect())
            .collect();
        let closest = closest_pair(&points);
        if best.as_ref().is_none_or(|(b, _)| closest > *b) {
            best = Some((closest, points));
        }
    }
    best.map(|b| b.1).unwrap_or_default()
}

/// Smallest distance between two of `points` (infinity for fewer than two).
pub fn closest_pair(points: &[Vec<f64>]) -> f64 {
    let mut m = f64::INFINITY;
    for i in 0..points.len() {
        for j in 0..i {
            let d: f64 = points[i]
                .iter()
                .zip(&points[j])
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            m = m.min(d);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latin_hypercube_has_one_point_per_stratum_and_is_seeded() {
        let n = 9;
        let p = latin_hypercube(n, 3, 7, 20);
        assert_eq!(p.len(), n);
        for k in 0..3 {
            let mut strata: Vec<usize> = p.iter().map(|x| (x[k] * n as f64) as usize).collect();
            strata.sort();
            assert_eq!(strata, (0..n).collect::<Vec<_>>(), "axis {k}");
        }
        assert_eq!(p, latin_hypercube(n, 3, 7, 20));
        assert_ne!(p, latin_hypercube(n, 3, 8, 20));
    }

    #[test]
    fn halton_fills_the_cube_evenly() {
        // the first values in base 2 and 3
        assert_eq!(halton(1, 2, &[]), vec![0.5, 1.0 / 3.0]);
        assert_eq!(halton(2, 2, &[]), vec![0.25, 2.0 / 3.0]);
        // 4096 points: each octant holds an eighth, to 1 %
        let mut counts = [0usize; 8];
        for i in 1..=4096 {
            let x = halton(i, 3, &[0.3, 0.6, 0.9]);
            assert!(x.iter().all(|v| (0.0..1.0).contains(v)));
            let o =
                (x[0] >= 0.5) as usize + 2 * (x[1] >= 0.5) as usize + 4 * (x[2] >= 0.5) as usize;
            counts[o] += 1;
        }
        for c in counts {
            assert!((c as f64 - 512.0).abs() < 5.12, "{counts:?}");
        }
    }
}
