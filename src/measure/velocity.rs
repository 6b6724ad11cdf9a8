//! PTV velocities and the area-weighted bulk velocity in a square averaging box, over the
//! spheres adjacent to the sidewall; depth profiles by shifting the box along y.

use super::overlap::disc_rectangle_overlap;

/// PTV velocity (m/s): displacement between two positions (m) over `delta_t` (s).
///
/// A `delta_t` that is not positive and finite gives NaN components.
pub fn ptv_velocity(before: [f64; 3], after: [f64; 3], delta_t: f64) -> [f64; 3] {
    if !(delta_t > 0.0 && delta_t.is_finite()) {
        return [f64::NAN; 3];
    }
    [
        (after[0] - before[0]) / delta_t,
        (after[1] - before[1]) / delta_t,
        (after[2] - before[2]) / delta_t,
    ]
}

/// Which spheres the camera sees: those whose centre is near the sidewall plane.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WallFilter {
    /// z of the sidewall plane the camera looks at (m).
    pub wall_z: f64,
    /// Largest distance of a sphere centre from the wall plane to count as adjacent (m).
    pub max_distance: f64,
}

impl Default for WallFilter {
    /// The wall z = 0, at most one sphere diameter (0.016 m) away.
    fn default() -> Self {
        WallFilter {
            wall_z: 0.0,
            max_distance: 0.016,
        }
    }
}

impl WallFilter {
    /// True when `centre` (m) lies within `max_distance` of the wall plane.
    pub fn is_adjacent(&self, centre: [f64; 3]) -> bool {
        (centre[2] - self.wall_z).abs() <= self.max_distance
    }
}

/// Area-weighted bulk velocity (m/s) in the square box of side `box_side` (m) centred at
/// `box_centre` (m): `sum A_i u_i / sum A_i`, `A_i` the area of disc i (centre
/// `centres_xy[i]`, radius `radii[i]`, m) inside the box.
///
/// `None` when no disc overlaps the box. Entries beyond the shortest slice are ignored;
/// discs whose velocity is not finite are skipped.
pub fn bulk_velocity(
    centres_xy: &[[f64; 2]],
    radii: &[f64],
    velocities: &[[f64; 2]],
    box_centre: [f64; 2],
    box_side: f64,
) -> Option<[f64; 2]> {
    let (area, u) = weighted(centres_xy, radii, velocities, box_centre, box_side);
    (area > 0.0).then_some(u)
}

/// Total overlap area (m^2) and area-weighted velocity (m/s; zero when the area is zero).
fn weighted(
    centres_xy: &[[f64; 2]],
    radii: &[f64],
    velocities: &[[f64; 2]],
    box_centre: [f64; 2],
    box_side: f64,
) -> (f64, [f64; 2]) {
    let h = 0.5 * box_side;
    let (x0, x1) = (box_centre[0] - h, box_centre[0] + h);
    let (y0, y1) = (box_centre[1] - h, box_centre[1] + h);
    let (mut area, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for ((c, &r), v) in centres_xy.iter().zip(radii).zip(velocities) {
        if !(v[0].is_finite() && v[1].is_finite()) {
            continue;
        }
        let a = disc_rectangle_overlap(c[0], c[1], r, x0, x1, y0, y1);
        if a > 0.0 {
            area += a;
            sx += a * v[0];
            sy += a * v[1];
        }
    }
    if area > 0.0 {
        (area, [sx / area, sy / area])
    } else {
        (0.0, [0.0; 2])
    }
}

/// One point of a depth profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfilePoint {
    /// Height of the box centre above the base (m).
    pub y: f64,
    /// Bulk velocity along the base, downstream (m/s).
    pub u_x: f64,
    /// Bulk velocity normal to the base (m/s).
    pub u_y: f64,
    /// Total disc area inside the box (m^2), the weight of this point.
    pub area: f64,
}

/// Depth profile at `x` (m): boxes of side 2 `diameter` centred at `(x, k * diameter)`,
/// k = 1, 2, ..., up to the top of the highest disc; boxes that no disc overlaps are left out.
///
/// The inputs are as for [`bulk_velocity`] (pass only the wall-adjacent spheres). A
/// `diameter` that is not positive and finite gives an empty profile.
pub fn depth_profile(
    centres_xy: &[[f64; 2]],
    radii: &[f64],
    velocities: &[[f64; 2]],
    x: f64,
    diameter: f64,
) -> Vec<ProfilePoint> {
    if diameter <= 0.0 || !diameter.is_finite() || !x.is_finite() {
        return Vec::new();
    }
    let top = centres_xy
        .iter()
        .zip(radii)
        .map(|(c, &r)| c[1] + r)
        .filter(|v| v.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    let mut out = Vec::new();
    let mut k = 1u32;
    while k as f64 * diameter <= top {
        let y = k as f64 * diameter;
        let (area, u) = weighted(centres_xy, radii, velocities, [x, y], 2.0 * diameter);
        if area > 0.0 {
            out.push(ProfilePoint {
                y,
                u_x: u[0],
                u_y: u[1],
                area,
            });
        }
        k += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn ptv_is_displacement_over_time() {
        let v = ptv_velocity([0.1, 0.02, 0.0], [0.102, 0.019, 0.0005], 0.002);
        let want = [1.0, -0.5, 0.25];
        for k in 0..3 {
            assert!((v[k] - want[k]).abs() < 1e-9, "{v:?}");
        }
        assert!(ptv_velocity([0.0; 3], [1.0; 3], 0.0)[0].is_nan());
    }

    #[test]
    fn wall_filter_keeps_spheres_near_the_wall() {
        let w = WallFilter::default();
        assert!(w.is_adjacent([0.1, 0.1, 0.008]));
        assert!(w.is_adjacent([0.1, 0.1, 0.016]));
        assert!(!w.is_adjacent([0.1, 0.1, 0.017]));
        let w = WallFilter {
            wall_z: 0.1,
            max_distance: 0.01,
        };
        assert!(w.is_adjacent([0.0, 0.0, 0.095]) && !w.is_adjacent([0.0, 0.0, 0.0]));
    }

    #[test]
    fn bulk_velocity_weights_by_area() {
        // Box [0, 0.032]^2. Sphere 1 (r = 0.004) wholly inside at u = (1, 0); sphere 2
        // (r = 0.008) centred on the edge x = 0.032: half inside, at u = (3, 1).
        // A1 = pi 0.004^2, A2 = pi 0.008^2 / 2 = 2 A1, so U = (1 + 2*3)/3, (0 + 2*1)/3.
        let c = [[0.016, 0.016], [0.032, 0.016], [0.5, 0.5]];
        let r = [0.004, 0.008, 0.008];
        let v = [[1.0, 0.0], [3.0, 1.0], [100.0, 100.0]]; // third sphere outside the box
        let u = bulk_velocity(&c, &r, &v, [0.016, 0.016], 0.032).unwrap();
        assert!(
            (u[0] - 7.0 / 3.0).abs() < 1e-12 && (u[1] - 2.0 / 3.0).abs() < 1e-12,
            "{u:?}"
        );
        // Both wholly inside: plain area weights (1 : 4).
        let c = [[0.010, 0.010], [0.020, 0.020]];
        let u = bulk_velocity(&c, &r[..2], &v[..2], [0.016, 0.016], 0.032).unwrap();
        assert!((u[0] - (1.0 + 4.0 * 3.0) / 5.0).abs() < 1e-12, "{u:?}");
        assert!((u[1] - 4.0 / 5.0).abs() < 1e-12, "{u:?}");
        // Nothing overlaps.
        assert!(bulk_velocity(&c, &r[..2], &v[..2], [1.0, 1.0], 0.032).is_none());
        assert!(bulk_velocity(&[], &[], &[], [0.0, 0.0], 0.032).is_none());
    }

    #[test]
    fn depth_profile_shifts_the_box_by_one_diameter() {
        // A column of spheres at x = 0.1 m, centres y = D/2, 3D/2, 5D/2, u_x = 10 y.
        let d = 0.016;
        let c: Vec<[f64; 2]> = (0..3).map(|k| [0.1, (k as f64 + 0.5) * d]).collect();
        let r = vec![0.5 * d; 3];
        let v: Vec<[f64; 2]> = c.iter().map(|p| [10.0 * p[1], 0.0]).collect();
        let p = depth_profile(&c, &r, &v, 0.1, d);
        // Top of the highest disc is 3 D: boxes at y = D, 2D, 3D.
        assert_eq!(p.len(), 3);
        for (k, pt) in p.iter().enumerate() {
            assert!((pt.y - (k as f64 + 1.0) * d).abs() < 1e-15);
        }
        // Box at y = D covers spheres 1 and 2 wholly (y in [0, 2D]): mean of their speeds.
        let a = PI * 0.25 * d * d;
        assert!((p[0].area - 2.0 * a).abs() < 1e-12 * a);
        assert!((p[0].u_x - 10.0 * d).abs() < 1e-12, "{:?}", p[0]);
        // Box at y = 2D ([D, 3D]) covers spheres 2 and 3; the one at 3D only sphere 3.
        assert!((p[1].u_x - 20.0 * d).abs() < 1e-12, "{:?}", p[1]);
        assert!((p[2].area - a).abs() < 1e-12 * a);
        assert!((p[2].u_x - 25.0 * d).abs() < 1e-12);
        assert!(depth_profile(&c, &r, &v, 0.1, 0.0).is_empty());
    }
}
