//! Particle state as structure-of-arrays.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// All spheres of a simulation, one array per quantity, indexed by particle slot.
///
/// Slots are re-ordered (spatial sort) and compacted (removal) at neighbour-list rebuilds;
/// `id` is the stable identity of a sphere.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Particles {
    /// Stable sphere identity.
    pub id: Vec<u32>,
    /// Centre position (m).
    pub position: Vec<[f64; 3]>,
    /// Centre velocity (m/s).
    pub velocity: Vec<[f64; 3]>,
    /// Angular velocity (rad/s).
    pub spin: Vec<[f64; 3]>,
    /// Radius (m).
    pub radius: Vec<f64>,
    /// 1 / mass (1/kg).
    pub inv_mass: Vec<f64>,
    /// 1 / moment of inertia, I = (2/5) m R^2 (1/(kg m^2)).
    pub inv_inertia: Vec<f64>,
    /// Total force of the last force evaluation (N).
    pub force: Vec<[f64; 3]>,
    /// Total torque of the last force evaluation (N m).
    pub torque: Vec<[f64; 3]>,
}

impl Particles {
    /// Number of spheres.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when there are no spheres.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Centre and radius of every sphere as [x, y, z, r] (m), written into `out` (the form
    /// the pair pass reads; no allocation once `out` has room).
    pub fn centres_and_radii(&self, out: &mut Vec<[f64; 4]>) {
        out.clear();
        out.extend(
            self.position
                .iter()
                .zip(&self.radius)
                .map(|(&x, &r)| centre_radius(x, r)),
        );
    }

    /// Adds a sphere at rest with the given id, centre (m), radius (m) and density (kg/m^3).
    pub fn push(&mut self, id: u32, position: [f64; 3], radius: f64, density: f64) {
        let mass = density * 4.0 / 3.0 * PI * radius.powi(3);
        self.id.push(id);
        self.position.push(position);
        self.velocity.push([0.0; 3]);
        self.spin.push([0.0; 3]);
        self.radius.push(radius);
        self.inv_mass.push(1.0 / mass);
        self.inv_inertia.push(1.0 / (0.4 * mass * radius * radius));
        self.force.push([0.0; 3]);
        self.torque.push([0.0; 3]);
    }

    /// Mass of sphere `slot` (kg).
    pub fn mass(&self, slot: usize) -> f64 {
        1.0 / self.inv_mass[slot]
    }

    /// Total translational plus rotational kinetic energy (J).
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.len())
            .map(|k| {
                0.5 * (dot(self.velocity[k], self.velocity[k]) / self.inv_mass[k]
                    + dot(self.spin[k], self.spin[k]) / self.inv_inertia[k])
            })
            .sum()
    }

    /// Total linear momentum (kg m/s).
    pub fn momentum(&self) -> [f64; 3] {
        let mut p = [0.0; 3];
        for k in 0..self.len() {
            p = add(p, scale(self.velocity[k], 1.0 / self.inv_mass[k]));
        }
        p
    }

    /// Keeps the slots for which `keep` is true, preserving order.
    pub(crate) fn retain(&mut self, keep: &[bool]) {
        fn filter<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
            let mut k = 0;
            v.retain(|_| {
                k += 1;
                keep[k - 1]
            });
        }
        filter(&mut self.id, keep);
        filter(&mut self.position, keep);
        filter(&mut self.velocity, keep);
        filter(&mut self.spin, keep);
        filter(&mut self.radius, keep);
        filter(&mut self.inv_mass, keep);
        filter(&mut self.inv_inertia, keep);
        filter(&mut self.force, keep);
        filter(&mut self.torque, keep);
    }

    /// Re-orders the slots: new slot k holds old slot `order[k]`.
    pub(crate) fn permute(&mut self, order: &[u32]) {
        fn apply<T: Copy>(v: &mut Vec<T>, order: &[u32]) {
            let old = std::mem::take(v);
            v.extend(order.iter().map(|&k| old[k as usize]));
        }
        apply(&mut self.id, order);
        apply(&mut self.position, order);
        apply(&mut self.velocity, order);
        apply(&mut self.spin, order);
        apply(&mut self.radius, order);
        apply(&mut self.inv_mass, order);
        apply(&mut self.inv_inertia, order);
        apply(&mut self.force, order);
        apply(&mut self.torque, order);
    }
}

/// a . b
#[inline(always)]
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// a x b
#[inline(always)]
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The record [x, y, z, r] of a sphere with centre `x` (m) and radius `r` (m), the form the
/// pair pass reads (see [`Particles::centres_and_radii`]).
#[inline(always)]
pub fn centre_radius(x: [f64; 3], r: f64) -> [f64; 4] {
    [x[0], x[1], x[2], r]
}

/// a + b
#[inline(always)]
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// a - b
#[inline(always)]
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// s a
#[inline(always)]
pub fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
