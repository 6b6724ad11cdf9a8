//! Particle state as structure-of-arrays, and the [x, y, z, r] records that the pair pass reads
//! (kept 32-byte aligned: [`Records`]).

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

/// The records [x, y, z, r] of every slot (see [`centre_radius`]) in a buffer aligned to 32
/// bytes, so that no record straddles two cache lines: the pair pass loads each with one
/// 256-bit read. A `Vec<[f64; 4]>` is only 8-byte aligned, and where its buffer lands
/// depends on what was allocated before: with records at 16 bytes past a line, half of them
/// straddle one.
#[derive(Debug, Clone, Default)]
pub struct Records(Vec<Record>);

/// One record, aligned to its size.
#[repr(C, align(32))]
#[derive(Debug, Clone, Copy, Default)]
struct Record([f64; 4]);

// what viewing a slice of records as a slice of [f64; 4] relies on: the same stride
const _: () = assert!(std::mem::size_of::<Record>() == std::mem::size_of::<[f64; 4]>());

impl Records {
    /// The records of `particles`' slots.
    pub fn make(&mut self, particles: &Particles) {
        self.0.clear();
        self.0.extend(
            particles
                .position
                .iter()
                .zip(&particles.radius)
                .map(|(&x, &r)| Record(centre_radius(x, r))),
        );
    }

    /// Makes room for `n` records (new ones zero).
    pub fn resize(&mut self, n: usize) {
        self.0.resize(n, Record::default());
    }
}

impl std::ops::Deref for Records {
    type Target = [[f64; 4]];
    fn deref(&self) -> &[[f64; 4]] {
        // SAFETY: `Record` is `repr(C)` around one `[f64; 4]`: the same size (32 bytes) and
        // a larger alignment, so its slice is a valid slice of `[f64; 4]`.
        unsafe { std::slice::from_raw_parts(self.0.as_ptr().cast(), self.0.len()) }
    }
}

impl std::ops::DerefMut for Records {
    fn deref_mut(&mut self) -> &mut [[f64; 4]] {
        // SAFETY: as in `deref`.
        unsafe { std::slice::from_raw_parts_mut(self.0.as_mut_ptr().cast(), self.0.len()) }
    }
}

/// The record [x, y, z, r] of a sphere with centre `x` (m) and radius `r` (m), the form the
/// pair pass reads (see [`Records`]).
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_are_aligned_to_their_size_and_hold_centres_and_radii() {
        let mut particles = Particles::default();
        let mut records = Records::default();
        // allocations of odd sizes in between, so that some buffer would land off a line
        let mut keep = Vec::new();
        for n in 1..40u32 {
            particles.push(n, [0.1 * n as f64, -0.2, 0.3 + n as f64], 0.008, 2500.0);
            keep.push(vec![0u8; 8 * n as usize + 8]);
            records.make(&particles);
            assert_eq!(records.as_ptr() as usize % 32, 0, "{n} records");
            let plain: Vec<[f64; 4]> = (0..particles.len())
                .map(|k| {
                    let [x, y, z] = particles.position[k];
                    [x, y, z, particles.radius[k]]
                })
                .collect();
            assert_eq!(&records[..], &plain[..]);
            records.resize(2 * n as usize);
            assert_eq!(records.as_ptr() as usize % 32, 0);
            assert_eq!(records[..n as usize], plain[..]);
            assert!(records[n as usize..].iter().all(|r| *r == [0.0; 4]));
        }
    }
}
