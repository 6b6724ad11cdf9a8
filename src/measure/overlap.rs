//! Exact area of a disc inside an axis-aligned rectangle (the circle-square overlap of the
//! bulk-velocity averaging box).
//!
//! The area of the disc in a quadrant `{X >= a, Y >= b}` has a closed form through the
//! antiderivative of the half-chord `sqrt(r^2 - x^2)`; the rectangle is the inclusion-exclusion
//! of its four corner quadrants.

use std::f64::consts::PI;

/// Area (m^2) of the disc of centre `(cx, cy)` (m) and radius `r` (m) that lies inside the
/// rectangle `[x0, x1] x [y0, y1]` (m).
///
/// Infinite bounds are allowed (a half-plane or strip). An empty rectangle, a radius that is
/// not positive, or any NaN argument gives 0.
#[allow(clippy::too_many_arguments)]
pub fn disc_rectangle_overlap(cx: f64, cy: f64, r: f64, x0: f64, x1: f64, y0: f64, y1: f64) -> f64 {
    if [cx, cy, r, x0, x1, y0, y1].iter().any(|v| v.is_nan()) || r <= 0.0 || !r.is_finite() {
        return 0.0;
    }
    if !cx.is_finite() || !cy.is_finite() || x1 <= x0 || y1 <= y0 {
        return 0.0;
    }
    // Shift to the disc's frame and clamp to [-r, r]: beyond the disc nothing changes.
    let clamp = |v: f64| v.clamp(-r, r);
    let (a0, a1) = (clamp(x0 - cx), clamp(x1 - cx));
    let (b0, b1) = (clamp(y0 - cy), clamp(y1 - cy));
    if a0 >= a1 || b0 >= b1 {
        return 0.0;
    }
    if a0 <= -r && a1 >= r && b0 <= -r && b1 >= r {
        return PI * r * r;
    }
    let area =
        quadrant(a0, b0, r) - quadrant(a1, b0, r) - quadrant(a0, b1, r) + quadrant(a1, b1, r);
    area.clamp(0.0, PI * r * r)
}

/// Antiderivative of `sqrt(r^2 - x^2)` on `[-r, r]`.
fn half_chord_integral(x: f64, r: f64) -> f64 {
    let x = x.clamp(-r, r);
    0.5 * (x * (r * r - x * x).max(0.0).sqrt() + r * r * (x / r).clamp(-1.0, 1.0).asin())
}

/// Area of the disc (centre 0, radius `r`) with `X >= a` (a half-plane cut).
fn half_plane(a: f64, r: f64) -> f64 {
    half_chord_integral(r, r) * 2.0 - 2.0 * half_chord_integral(a, r)
}

/// Area of the disc (centre 0, radius `r`) in the quadrant `{X >= a, Y >= b}`, `a, b` in `[-r, r]`.
fn quadrant(a: f64, b: f64, r: f64) -> f64 {
    if b < 0.0 {
        // {Y >= b} is the whole half-plane minus the mirror image of {Y >= -b}.
        return half_plane(a, r) - quadrant(a, -b, r);
    }
    // For Y >= b >= 0 the disc spans |x| < c with vertical extent [b, sqrt(r^2 - x^2)].
    let c = (r * r - b * b).max(0.0).sqrt();
    let lo = a.max(-c);
    if lo >= c {
        return 0.0;
    }
    (half_chord_integral(c, r) - half_chord_integral(lo, r) - b * (c - lo)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative tolerance for closed-form comparisons.
    const TOL: f64 = 1e-12;

    fn close(a: f64, b: f64, scale: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * scale
    }

    /// Circular segment of a disc of radius r cut at distance h (>= 0) from the centre.
    fn segment(r: f64, h: f64) -> f64 {
        r * r * (h / r).acos() - h * (r * r - h * h).sqrt()
    }

    #[test]
    fn disc_inside_is_whole_disc() {
        let a = disc_rectangle_overlap(0.5, 0.4, 0.1, 0.0, 1.0, 0.0, 1.0);
        assert!(close(a, PI * 0.01, PI * 0.01, TOL), "{a}");
    }

    #[test]
    fn disc_on_an_edge_is_half_or_segment() {
        let r = 0.008;
        let full = PI * r * r;
        // Centre on the edge x = 0: half the disc.
        let a = disc_rectangle_overlap(0.0, 0.1, r, 0.0, 1.0, 0.0, 1.0);
        assert!(close(a, full / 2.0, full, TOL), "{a}");
        // Centre 0.3 r inside the edge: disc minus the segment outside.
        let h = 0.3 * r;
        let a = disc_rectangle_overlap(h, 0.1, r, 0.0, 1.0, 0.0, 1.0);
        assert!(close(a, full - segment(r, h), full, TOL), "{a}");
        // Centre 0.3 r outside the top edge y = 1: only the segment is inside.
        let a = disc_rectangle_overlap(0.5, 1.0 + h, r, 0.0, 1.0, 0.0, 1.0);
        assert!(close(a, segment(r, h), full, TOL), "{a}");
    }

    #[test]
    fn disc_on_a_corner_is_a_quarter() {
        let r = 2.0;
        let full = PI * r * r;
        for (cx, cy) in [(0.0, 0.0), (1.0, -3.0), (-2.5, 1.0)] {
            let a = disc_rectangle_overlap(cx, cy, r, cx, cx + 10.0, cy, cy + 10.0);
            assert!(close(a, full / 4.0, full, TOL), "{cx},{cy}: {a}");
        }
        // Each of the four corners of a box.
        for (cx, cy) in [(0.0, 0.0), (3.0, 0.0), (0.0, 5.0), (3.0, 5.0)] {
            let a = disc_rectangle_overlap(cx, cy, 1.0, 0.0, 3.0, 0.0, 5.0);
            assert!(close(a, PI / 4.0, PI, TOL), "{cx},{cy}: {a}");
        }
    }

    #[test]
    fn box_inside_disc_is_box() {
        let a = disc_rectangle_overlap(0.0, 0.0, 1.0, -0.5, 0.6, -0.3, 0.2);
        assert!(close(a, 1.1 * 0.5, PI, TOL), "{a}");
    }

    #[test]
    fn outside_empty_and_bad_input_give_zero() {
        assert_eq!(
            disc_rectangle_overlap(5.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0),
            0.0
        );
        assert_eq!(
            disc_rectangle_overlap(0.5, 0.5, 1.0, 1.0, 0.0, 0.0, 1.0),
            0.0
        );
        assert_eq!(
            disc_rectangle_overlap(0.5, 0.5, -1.0, 0.0, 1.0, 0.0, 1.0),
            0.0
        );
        assert_eq!(
            disc_rectangle_overlap(f64::NAN, 0.5, 1.0, 0.0, 1.0, 0.0, 1.0),
            0.0
        );
        let half = disc_rectangle_overlap(
            0.0,
            0.0,
            1.0,
            0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
        );
        assert!(close(half, PI / 2.0, PI, TOL), "{half}");
    }

    /// Reference: midpoint-rule integral over x of the exact clipped chord length.
    fn numerical(cx: f64, cy: f64, r: f64, x0: f64, x1: f64, y0: f64, y1: f64) -> f64 {
        let n = 200_000;
        let (lo, hi) = (x0.max(cx - r), x1.min(cx + r));
        if hi <= lo {
            return 0.0;
        }
        let h = (hi - lo) / n as f64;
        (0..n)
            .map(|i| {
                let x = lo + (i as f64 + 0.5) * h;
                let c = (r * r - (x - cx) * (x - cx)).max(0.0).sqrt();
                ((cy + c).min(y1) - (cy - c).max(y0)).max(0.0) * h
            })
            .sum()
    }

    #[test]
    fn random_cases_match_numerical_integral() {
        // Deterministic sweep of random discs and boxes; tolerance 1e-6 relative to pi r^2.
        let mut s = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..300 {
            let r = 0.1 + next();
            let (cx, cy) = (4.0 * next() - 2.0, 4.0 * next() - 2.0);
            let (xa, xb) = (4.0 * next() - 2.0, 4.0 * next() - 2.0);
            let (ya, yb) = (4.0 * next() - 2.0, 4.0 * next() - 2.0);
            let (x0, x1) = (xa.min(xb), xa.max(xb));
            let (y0, y1) = (ya.min(yb), ya.max(yb));
            let exact = disc_rectangle_overlap(cx, cy, r, x0, x1, y0, y1);
            let num = numerical(cx, cy, r, x0, x1, y0, y1);
            assert!(
                close(exact, num, PI * r * r, 1e-6),
                "disc ({cx},{cy},{r}) box [{x0},{x1}]x[{y0},{y1}]: {exact} vs {num}"
            );
        }
    }
}
