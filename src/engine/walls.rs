//! Finite planar walls: rectangles with a material kind, optionally moving.

use super::state::{add, dot, scale, sub};
use crate::contact::PairKind;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A rectangle `origin + a u + b v` (0 <= a <= length_u, 0 <= b <= length_v); spheres live on the
/// side its normal `u x v / |u x v|` points to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// Name used in messages ("base", "gate", ...).
    pub name: String,
    /// Which pair constants apply (sphere-base or sphere-wall).
    pub kind: PairKind,
    /// One corner (m).
    pub origin: [f64; 3],
    /// Unit vector along the first edge.
    pub axis_u: [f64; 3],
    /// Length of the first edge (m).
    pub length_u: f64,
    /// Unit vector along the second edge.
    pub axis_v: [f64; 3],
    /// Length of the second edge (m).
    pub length_v: f64,
    /// Unit normal towards the spheres.
    pub normal: [f64; 3],
    /// Velocity of the wall (m/s); it translates rigidly.
    pub velocity: [f64; 3],
    /// Inactive walls exert no force (a removed gate).
    pub active: bool,
}

impl Wall {
    /// A rectangle with corner `origin` and edges `edge_u`, `edge_v` (m); the normal is
    /// `edge_u x edge_v` normalised.
    pub fn rectangle(
        name: &str,
        kind: PairKind,
        origin: Vector3<f64>,
        edge_u: Vector3<f64>,
        edge_v: Vector3<f64>,
    ) -> Self {
        let normal = edge_u.cross(&edge_v).normalize();
        let u = edge_u.normalize();
        let v = edge_v.normalize();
        Wall {
            name: name.to_string(),
            kind,
            origin: origin.into(),
            axis_u: u.into(),
            length_u: edge_u.norm(),
            axis_v: v.into(),
            length_v: edge_v.norm(),
            normal: normal.into(),
            velocity: [0.0; 3],
            active: true,
        }
    }

    /// Signed distance of `point` from the wall's plane, positive on the spheres' side (m).
    #[inline(always)]
    pub fn plane_distance(&self, point: [f64; 3]) -> f64 {
        dot(sub(point, self.origin), self.normal)
    }

    /// True when the projection of `point` onto the plane falls inside the rectangle.
    #[inline(always)]
    pub fn covers(&self, point: [f64; 3]) -> bool {
        let rel = sub(point, self.origin);
        let a = dot(rel, self.axis_u);
        let b = dot(rel, self.axis_v);
        (0.0..=self.length_u).contains(&a) && (0.0..=self.length_v).contains(&b)
    }

    /// Nearest point of the rectangle to `point` (m).
    #[inline(always)]
    pub fn closest_point(&self, point: [f64; 3]) -> [f64; 3] {
        let rel = sub(point, self.origin);
        let a = dot(rel, self.axis_u).clamp(0.0, self.length_u);
        let b = dot(rel, self.axis_v).clamp(0.0, self.length_v);
        add(
            self.origin,
            add(scale(self.axis_u, a), scale(self.axis_v, b)),
        )
    }

    /// Moves the wall by its velocity over `dt` (s). The origin is written only when its bits
    /// change: the threads of a pass read the walls, and a write (even of the same value)
    /// would take their cache line to this core every step.
    pub fn advance(&mut self, dt: f64) {
        let moved = add(self.origin, scale(self.velocity, dt));
        if moved.map(f64::to_bits) != self.origin.map(f64::to_bits) {
            self.origin = moved;
        }
    }
}

/// The six walls of the box [lo, hi] (m), facing inwards: the face y = lo is the base
/// (sphere-base constants), the others are sphere-wall.
pub fn closed_box(lo: [f64; 3], hi: [f64; 3]) -> Vec<Wall> {
    let o = Vector3::from(lo);
    let size = Vector3::from(hi) - o;
    let ex = Vector3::new(size.x, 0.0, 0.0);
    let ey = Vector3::new(0.0, size.y, 0.0);
    let ez = Vector3::new(0.0, 0.0, size.z);
    vec![
        Wall::rectangle("base", PairKind::SphereBase, o, ez, ex),
        Wall::rectangle("top", PairKind::SphereWall, o + ey, ex, ez),
        Wall::rectangle("x_min", PairKind::SphereWall, o, ey, ez),
        Wall::rectangle("x_max", PairKind::SphereWall, o + ex, ez, ey),
        Wall::rectangle("z_min", PairKind::SphereWall, o, ex, ey),
        Wall::rectangle("z_max", PairKind::SphereWall, o + ez, ey, ex),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_walls_face_inwards() {
        let walls = closed_box([0.0; 3], [1.0, 2.0, 3.0]);
        let centre = [0.5, 1.0, 1.5];
        for w in &walls {
            assert!(w.plane_distance(centre) > 0.0, "{} faces outwards", w.name);
            assert!(w.covers(centre), "{} does not cover the centre", w.name);
        }
    }

    #[test]
    fn a_wall_moves_by_its_velocity_and_keeps_its_bits_at_rest() {
        let mut walls = closed_box([-0.0, 0.0, 0.0], [1.0, 2.0, 3.0]);
        let (moving, resting) = walls.split_at_mut(1);
        moving[0].velocity = [0.5, 0.0, -1.0];
        moving[0].advance(0.1);
        let want: [f64; 3] = [-0.0 + 0.05, 0.0, -0.1];
        assert_eq!(moving[0].origin.map(f64::to_bits), want.map(f64::to_bits));
        // at rest: x + 0 dt is x, but -0.0 + 0.0 is +0.0, as a written sum would give
        let x_min = &mut resting[1];
        assert_eq!(x_min.origin[0].to_bits(), (-0.0f64).to_bits());
        let before = x_min.origin;
        x_min.advance(0.1);
        assert_eq!(x_min.origin[0].to_bits(), 0.0f64.to_bits());
        assert_eq!(
            x_min.origin[1..]
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>(),
            before[1..].iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        let settled = x_min.origin.map(f64::to_bits);
        x_min.advance(0.1);
        assert_eq!(x_min.origin.map(f64::to_bits), settled);
    }
}
