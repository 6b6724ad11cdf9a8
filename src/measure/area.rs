//! Projected area A(t): the area of the union of the spheres' discs projected onto the
//! sidewall plane (x, y), inside the reservoir window.
//!
//! A scanline in y: strips of height `resolution` on a fixed grid from y = 0; at each strip's
//! mid-height the exact chord of every disc crossing it is clipped to the window, the chords
//! are merged (sort and sweep) and the covered length times the strip height is summed.
//! Discs are sorted by their lowest point once, so each strip only visits the discs that
//! cross it.

/// Window and resolution of the projected-area measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AreaSettings {
    /// Upstream edge of the window along the base (m).
    pub x_min: f64,
    /// Downstream edge of the window along the base (m); the reservoir gate.
    pub x_max: f64,
    /// Strip height of the scanline (m); smaller is more accurate and slower.
    pub resolution: f64,
}

/// Default strip height (m): D/40 for D = 0.016 m spheres.
pub const DEFAULT_RESOLUTION: f64 = 4.0e-4;

impl Default for AreaSettings {
    /// The reservoir window 0 <= x <= 0.35 m at [`DEFAULT_RESOLUTION`].
    fn default() -> Self {
        AreaSettings {
            x_min: 0.0,
            x_max: 0.35,
            resolution: DEFAULT_RESOLUTION,
        }
    }
}

/// Projected area (m^2) of the union of the discs (centres `(x, y)` of `centres`, m; radius
/// `d / 2` of `diameters`, m) inside the window `x_min <= x <= x_max`, `y >= 0`.
///
/// The z coordinate is ignored (projection onto the sidewall). Spheres with a non-finite
/// centre or a diameter that is not positive and finite are skipped; if the slices differ in
/// length the extra entries are ignored. An empty window (`x_max <= x_min`) gives 0; a
/// resolution that is not positive and finite falls back to [`DEFAULT_RESOLUTION`].
pub fn projected_area(centres: &[[f64; 3]], diameters: &[f64], settings: &AreaSettings) -> f64 {
    let (x0, x1) = (settings.x_min, settings.x_max);
    if x0.is_nan() || x1.is_nan() || x0 >= x1 {
        return 0.0;
    }
    let h = if settings.resolution > 0.0 && settings.resolution.is_finite() {
        settings.resolution
    } else {
        DEFAULT_RESOLUTION
    };
    // Discs as (cx, cy, r), kept only where they can touch the window.
    let mut discs: Vec<(f64, f64, f64)> = centres
        .iter()
        .zip(diameters)
        .filter_map(|(c, &d)| {
            let r = 0.5 * d;
            let ok = c[0].is_finite() && c[1].is_finite() && r > 0.0 && r.is_finite();
            (ok && c[0] + r > x0 && c[0] - r < x1 && c[1] + r > 0.0).then_some((c[0], c[1], r))
        })
        .collect();
    if discs.is_empty() {
        return 0.0;
    }
    discs.sort_unstable_by(|a, b| (a.1 - a.2).total_cmp(&(b.1 - b.2)));
    // Active discs with their current chord (a, b): kept in the order of the previous strip's
    // chord starts, so that re-sorting each strip is a cheap insertion sort (chords change
    // order rarely between neighbouring strips).
    let mut active: Vec<Chord> = Vec::with_capacity(256);
    let mut next = 0; // first disc not yet activated
    let mut covered = 0.0; // sum of covered chord lengths over strips (m)
                           // First strip whose mid-height can meet the lowest disc.
    let mut k = strip_index(discs[0].1 - discs[0].2, h);
    loop {
        let ym = (k as f64 + 0.5) * h;
        while next < discs.len() && discs[next].1 - discs[next].2 <= ym {
            let (cx, cy, r) = discs[next];
            active.push(Chord {
                cx,
                cy,
                r,
                a: cx,
                b: cx,
            });
            next += 1;
        }
        active.retain(|c| c.cy + c.r > ym);
        if active.is_empty() {
            if next >= discs.len() {
                break;
            }
            // Jump over the empty gap to the next disc.
            k = strip_index(discs[next].1 - discs[next].2, h).max(k + 1);
            continue;
        }
        for c in active.iter_mut() {
            let dy = ym - c.cy;
            let half = (c.r * c.r - dy * dy).max(0.0).sqrt();
            c.a = (c.cx - half).max(x0);
            c.b = (c.cx + half).min(x1);
        }
        insertion_sort(&mut active);
        covered += union_length(&active);
        k += 1;
    }
    covered * h
}

/// An active disc and its chord `[a, b]` (m) on the current scanline.
#[derive(Debug, Clone, Copy)]
struct Chord {
    cx: f64,
    cy: f64,
    r: f64,
    a: f64,
    b: f64,
}

/// Sorts by chord start; linear time on nearly sorted input.
fn insertion_sort(v: &mut [Chord]) {
    for i in 1..v.len() {
        let x = v[i];
        let mut j = i;
        while j > 0 && v[j - 1].a > x.a {
            v[j] = v[j - 1];
            j -= 1;
        }
        v[j] = x;
    }
}

/// Index k >= 0 of the first strip whose mid-height (k + 1/2) h is at or above `y`.
fn strip_index(y: f64, h: f64) -> u64 {
    let k = (y / h - 0.5).ceil();
    if k > 0.0 {
        k as u64
    } else {
        0
    }
}

/// Total length covered by the union of the chords (sorted by start; empty chords count 0).
fn union_length(chords: &[Chord]) -> f64 {
    let mut total = 0.0;
    let mut current: Option<(f64, f64)> = None;
    for c in chords.iter().filter(|c| c.b > c.a) {
        match current {
            Some((ca, cb)) if c.a <= cb => current = Some((ca, cb.max(c.b))),
            Some((ca, cb)) => {
                total += cb - ca;
                current = Some((c.a, c.b));
            }
            None => current = Some((c.a, c.b)),
        }
    }
    if let Some((ca, cb)) = current {
        total += cb - ca;
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn fine(res: f64) -> AreaSettings {
        AreaSettings {
            resolution: res,
            ..AreaSettings::default()
        }
    }

    #[test]
    fn one_disc_is_pi_r_squared() {
        let r = 0.008;
        let a = projected_area(&[[0.1, 0.05, 0.02]], &[2.0 * r], &fine(1e-5));
        let exact = PI * r * r;
        // Tolerance 1e-4 relative (midpoint rule, strip height r / 800).
        assert!((a - exact).abs() < 1e-4 * exact, "{a} vs {exact}");
        // At the default resolution (r / 20), isolated discs at 50 heights: 0.5 % relative
        // (the midpoint rule is worst on an isolated disc; measured worst 3.5e-3).
        let mut worst: f64 = 0.0;
        for k in 0..50 {
            let y = 0.05 + k as f64 * 1.3e-5;
            let a = projected_area(&[[0.1, y, 0.02]], &[2.0 * r], &AreaSettings::default());
            worst = worst.max((a - exact).abs() / exact);
        }
        eprintln!("single disc at the default resolution: worst relative error {worst:.2e}");
        assert!(worst < 5e-3, "{worst}");
    }

    #[test]
    fn two_overlapping_discs_subtract_the_lens() {
        let (r, d): (f64, f64) = (0.008, 0.01);
        let lens = 2.0 * r * r * (d / (2.0 * r)).acos() - 0.5 * d * (4.0 * r * r - d * d).sqrt();
        let exact = 2.0 * PI * r * r - lens;
        // Discs overlapping diagonally, one of them at another z (ignored).
        let s = d / 2f64.sqrt();
        let a = projected_area(
            &[[0.1, 0.05, 0.0], [0.1 + s, 0.05 + s, 0.03]],
            &[2.0 * r; 2],
            &fine(1e-5),
        );
        assert!((a - exact).abs() < 1e-4 * exact, "{a} vs {exact}");
    }

    #[test]
    fn window_edge_cuts_a_segment() {
        let r: f64 = 0.008;
        let h: f64 = 0.003; // centre this far inside the gate x = 0.35 m
        let segment = r * r * (h / r).acos() - h * (r * r - h * h).sqrt();
        let exact = PI * r * r - segment;
        let a = projected_area(&[[0.35 - h, 0.05, 0.0]], &[2.0 * r], &fine(1e-5));
        assert!((a - exact).abs() < 1e-4 * exact, "{a} vs {exact}");
        // Same at the upstream edge x = 0, centre outside: only the segment is inside.
        let a = projected_area(&[[-h, 0.05, 0.0]], &[2.0 * r], &fine(1e-5));
        assert!((a - segment).abs() < 1e-3 * segment, "{a} vs {segment}");
    }

    #[test]
    fn disc_outside_and_bad_input_give_zero() {
        let s = AreaSettings::default();
        assert_eq!(projected_area(&[[0.4, 0.05, 0.0]], &[0.016], &s), 0.0);
        assert_eq!(projected_area(&[[0.1, -0.05, 0.0]], &[0.016], &s), 0.0);
        assert_eq!(projected_area(&[[f64::NAN, 0.05, 0.0]], &[0.016], &s), 0.0);
        assert_eq!(projected_area(&[[0.1, 0.05, 0.0]], &[-0.016], &s), 0.0);
        assert_eq!(projected_area(&[], &[], &s), 0.0);
        let bad = AreaSettings {
            x_min: 1.0,
            x_max: 0.0,
            ..s
        };
        assert_eq!(projected_area(&[[0.1, 0.05, 0.0]], &[0.016], &bad), 0.0);
    }

    #[test]
    fn gaps_between_discs_are_skipped_correctly() {
        // Two discs far apart in y: the empty gap between them is jumped over.
        let r = 0.008;
        let a = projected_area(
            &[[0.1, 0.02, 0.0], [0.2, 0.5, 0.0]],
            &[2.0 * r; 2],
            &fine(1e-5),
        );
        let exact = 2.0 * PI * r * r;
        assert!((a - exact).abs() < 1e-4 * exact, "{a} vs {exact}");
    }

    /// Deterministic xorshift generator in [0, 1).
    pub(crate) fn rng(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Jittered hexagonal lattice of D = 0.016 m discs filling 0.35 m x 0.2 m, `layers`
    /// layers across the width (each with its own random offset), jitter 0.1 D.
    pub(crate) fn dense_packing(layers: usize) -> (Vec<[f64; 3]>, Vec<f64>) {
        let d = 0.016;
        let mut next = rng(0x2545_f491_4f6c_dd1d);
        let (mut c, mut ds) = (Vec::new(), Vec::new());
        for layer in 0..layers {
            let (ox, oy) = (d * next(), 0.5 * d * next());
            let dy = d * 3f64.sqrt() / 2.0;
            let mut j = 0;
            while 0.5 * d + oy + j as f64 * dy < 0.2 {
                let y = 0.5 * d + oy + j as f64 * dy;
                let mut i = 0;
                loop {
                    let x = ox + (i as f64 + 0.5 * (j % 2) as f64) * d;
                    if x > 0.35 + 0.5 * d {
                        break;
                    }
                    let jx = 0.1 * d * (next() - 0.5);
                    let jy = 0.1 * d * (next() - 0.5);
                    c.push([x + jx, y + jy, d * (layer as f64 + 0.5)]);
                    ds.push(d * (0.95 + 0.1 * next()));
                    i += 1;
                }
                j += 1;
            }
        }
        (c, ds)
    }

    #[test]
    fn default_resolution_is_within_half_a_percent_on_dense_packings() {
        // Single layer (open pores between discs) and a 10-layer ~3000-sphere packing,
        // against a 10x finer scanline. Tolerance 0.5 % relative.
        for layers in [1, 10] {
            let (c, d) = dense_packing(layers);
            let s = AreaSettings::default();
            let a = projected_area(&c, &d, &s);
            let reference = projected_area(&c, &d, &fine(s.resolution / 10.0));
            let rel = (a - reference).abs() / reference;
            eprintln!("{layers} layer(s), {} discs: A = {a:.6e} m^2, 10x finer {reference:.6e}, rel diff {rel:.2e}", c.len());
            assert!(rel < 5e-3, "{layers} layers: {a} vs {reference} ({rel})");
        }
    }
}
