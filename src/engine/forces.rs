//! Contact forces: the linear spring-dashpot normal force, the incremental tangential spring
//! with a Coulomb slider, and the torques they exert (PHYSICS.md, "Contact law").
//!
//! Normal force F_n = k_n d_n + c_n u_n, not clipped (see [`crate::contact`]); the Coulomb cap
//! and Mindlin's k_t use max(F_n, 0). The stored tangential spring force is rotated into the
//! current tangent plane each step (keeping its magnitude), incremented by -k_t v_t dt with v_t
//! the tangential relative velocity at the contact point (spins included), and capped at
//! f max(F_n, 0); when capped the stored spring is reset so that spring + dashpot equals the cap.
//!
//! Two forms of the one law, side by side: [`sphere_sphere`] + [`contact_force`] for one
//! contact (the scalar walls, the tests), and `kernel` for a batch of contacts in SIMD lanes
//! (the pair pass and the batched walls), the same operations in the same order, so the same
//! bits (`pairs/tests.rs` checks them lane by lane).

use super::lanes::{cbrt, Lanes, V3};
use super::state::{add, cross, dot, scale, sub};
use crate::contact::PairParams;

/// True when a stored spring has any bit set (signed zeros included): one that a contact
/// that has opened must forget.
#[inline(always)]
pub fn holds_spring(s: &[f64; 3]) -> bool {
    (s[0].to_bits() | s[1].to_bits() | s[2].to_bits()) != 0
}

/// Forgets the spring of a contact that is not touching (+0 in every component), storing only
/// where some bit is set: most are zero already.
#[inline(always)]
pub fn forget_spring(s: &mut [f64; 3]) {
    if holds_spring(s) {
        *s = [0.0; 3];
    }
}

/// The force on the first body and the torques on both, for one contact.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ContactForce {
    /// Force on the first body (N); the second gets minus this.
    pub force: [f64; 3],
    /// Torque on the first body (N m).
    pub torque_first: [f64; 3],
    /// Torque on the second body (N m).
    pub torque_second: [f64; 3],
}

/// Kinematics of a contact: unit normal from body 1 to body 2, overlap, lever arms,
/// and the relative velocity of body 1 with respect to body 2 at the contact point.
#[derive(Debug, Clone, Copy)]
pub struct Contact {
    /// Unit normal pointing from body 1 towards body 2.
    pub normal: [f64; 3],
    /// Overlap d_n > 0 (m).
    pub overlap: f64,
    /// Distance from body 1's centre to the contact point (m).
    pub arm_first: f64,
    /// Distance from body 2's centre to the contact point (m); 0 for a wall.
    pub arm_second: f64,
    /// Relative velocity (body 1 minus body 2) at the contact point (m/s).
    pub relative_velocity: [f64; 3],
}

/// Evaluates one contact and updates its stored tangential spring force `shear` (N, the force
/// on body 1). `dt` is the time step (s).
#[inline(always)]
pub fn contact_force(
    c: &Contact,
    params: &PairParams,
    shear: &mut [f64; 3],
    dt: f64,
) -> ContactForce {
    let n = c.normal;
    let approach = dot(c.relative_velocity, n);
    let normal_force = params.normal_stiffness * c.overlap + params.normal_damping * approach;
    let normal_clipped = normal_force.max(0.0);
    let v_t = sub(c.relative_velocity, scale(n, approach));

    // rotate the stored spring into the current tangent plane, keeping its magnitude
    let old = dot(*shear, *shear);
    let mut s = sub(*shear, scale(n, dot(*shear, n)));
    let new = dot(s, s);
    if new > 0.0 && new != old {
        s = scale(s, (old / new).sqrt());
    }
    let k_t = params.tangential_stiffness(normal_clipped);
    s = sub(s, scale(v_t, k_t * dt));
    let dashpot = scale(v_t, -params.tangential_damping);
    let mut tangential = add(s, dashpot);
    let limit = params.friction * normal_clipped;
    let t2 = dot(tangential, tangential);
    if t2 > limit * limit {
        tangential = if t2 > 0.0 {
            scale(tangential, limit / t2.sqrt())
        } else {
            [0.0; 3]
        };
        s = sub(tangential, dashpot);
    }
    *shear = s;

    let force = add(scale(n, -normal_force), tangential);
    let n_cross_t = cross(n, tangential);
    ContactForce {
        force,
        torque_first: scale(n_cross_t, c.arm_first),
        torque_second: scale(n_cross_t, c.arm_second),
    }
}

/// Contact kinematics of two spheres, or `None` if they do not overlap.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn sphere_sphere(
    position_i: [f64; 3],
    position_j: [f64; 3],
    radius_i: f64,
    radius_j: f64,
    velocity_i: [f64; 3],
    velocity_j: [f64; 3],
    spin_i: [f64; 3],
    spin_j: [f64; 3],
) -> Option<Contact> {
    let d = sub(position_j, position_i);
    let dist2 = dot(d, d);
    let reach = radius_i + radius_j;
    if dist2 >= reach * reach {
        return None;
    }
    let dist = dist2.sqrt();
    let normal = scale(d, 1.0 / dist);
    let overlap = reach - dist;
    let arm_first = radius_i - 0.5 * overlap;
    let arm_second = radius_j - 0.5 * overlap;
    let spin = add(scale(spin_i, arm_first), scale(spin_j, arm_second));
    let relative_velocity = add(sub(velocity_i, velocity_j), cross(spin, normal));
    Some(Contact {
        normal,
        overlap,
        arm_first,
        arm_second,
        relative_velocity,
    })
}

/// Contact kinematics of a sphere (body 1) against the nearest point `wall_point` of a wall
/// moving at `wall_velocity` (body 2), or `None` if they do not overlap.
#[inline(always)]
pub fn sphere_wall(
    position: [f64; 3],
    radius: f64,
    velocity: [f64; 3],
    spin: [f64; 3],
    wall_point: [f64; 3],
    wall_velocity: [f64; 3],
) -> Option<Contact> {
    // normal from the sphere towards the wall
    let d = sub(wall_point, position);
    let dist2 = dot(d, d);
    if dist2 >= radius * radius || dist2 == 0.0 {
        return None;
    }
    let dist = dist2.sqrt();
    let normal = scale(d, 1.0 / dist);
    let overlap = radius - dist;
    let arm_first = radius - 0.5 * overlap;
    let relative_velocity = add(
        sub(velocity, wall_velocity),
        cross(scale(spin, arm_first), normal),
    );
    Some(Contact {
        normal,
        overlap,
        arm_first,
        arm_second: 0.0,
        relative_velocity,
    })
}

// The same contact law for LANES pairs at once, as the pair pass and the walls evaluate it.

/// Inputs of [`LANES`](super::lanes::LANES) touching sphere pairs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Batch<T> {
    /// Centres of the first spheres (m).
    pub position_i: V3<T>,
    /// Centres of the second spheres (m).
    pub position_j: V3<T>,
    /// Velocities of the first spheres (m/s).
    pub velocity_i: V3<T>,
    /// Velocities of the second spheres (m/s).
    pub velocity_j: V3<T>,
    /// Spins of the first spheres (rad/s).
    pub spin_i: V3<T>,
    /// Spins of the second spheres (rad/s).
    pub spin_j: V3<T>,
    /// Radii of the first spheres (m).
    pub radius_i: T,
    /// Radii of the second spheres (m).
    pub radius_j: T,
    /// Stored tangential springs (N, force on the first sphere).
    pub shear: V3<T>,
}

/// Results of [`kernel`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct BatchOut<T> {
    /// Force on the first spheres (N); the second get minus this.
    pub force: V3<T>,
    /// Torques on the first spheres (N m).
    pub torque_i: V3<T>,
    /// Torques on the second spheres (N m).
    pub torque_j: V3<T>,
    /// Updated tangential springs (N).
    pub shear: V3<T>,
}

/// [`sphere_sphere`] followed by [`contact_force`] for
/// [`LANES`](super::lanes::LANES) touching pairs at once, the same operations in the same order (a test checks the
/// results bit for bit); branches become per-lane selects. With `mostly_stuck` set, the
/// Coulomb cap's square root and division are skipped when no lane slides (the same results;
/// it pays where most contacts stick, as between spheres, and not where the branch is hard to
/// predict, as on the base).
#[inline(always)]
pub(crate) fn kernel<T: Lanes>(
    b: &Batch<T>,
    params: &PairParams,
    dt: f64,
    mostly_stuck: bool,
) -> BatchOut<T> {
    // kinematics (sphere_sphere)
    let d = b.position_j - b.position_i;
    let dist = d.dot(d).sqrt();
    let reach = b.radius_i + b.radius_j;
    let n = d.scale(T::splat(1.0) / dist);
    let overlap = reach - dist;
    let half = T::splat(0.5);
    let arm_i = b.radius_i - half * overlap;
    let arm_j = b.radius_j - half * overlap;
    let spin = b.spin_i.scale(arm_i) + b.spin_j.scale(arm_j);
    let relative_velocity = (b.velocity_i - b.velocity_j) + spin.cross(n);

    // contact law (contact_force)
    let zero = T::splat(0.0);
    let approach = relative_velocity.dot(n);
    let normal_force =
        T::splat(params.normal_stiffness) * overlap + T::splat(params.normal_damping) * approach;
    let normal_clipped = normal_force.max(zero);
    let v_t = relative_velocity - n.scale(approach);
    let shear = b.shear;
    let old = shear.dot(shear);
    let mut s = shear - n.scale(shear.dot(n));
    let new = s.dot(s);
    // rotated where new > 0 and new != old
    let rotated = V3::where_ne(new, old, s.scale((old / new).sqrt()), s);
    s = V3::where_gt(new, zero, rotated, s);
    let k_t = if params.mindlin_coefficient > 0.0 {
        T::splat(params.mindlin_coefficient) * cbrt(normal_clipped.max(zero))
    } else {
        T::splat(params.fixed_tangential_stiffness)
    };
    s = s - v_t.scale(k_t * T::splat(dt));
    let dashpot = v_t.scale(T::splat(-params.tangential_damping));
    let mut tangential = s + dashpot;
    let limit = T::splat(params.friction) * normal_clipped;
    let t2 = tangential.dot(tangential);
    let limit2 = limit * limit;
    if !mostly_stuck || T::any_gt(t2, limit2) {
        let capped = V3::where_gt(t2, zero, tangential.scale(limit / t2.sqrt()), V3::zero());
        s = V3::where_gt(t2, limit2, capped - dashpot, s);
        tangential = V3::where_gt(t2, limit2, capped, tangential);
    }

    let nxt = n.cross(tangential);
    BatchOut {
        force: n.scale(-normal_force) + tangential,
        torque_i: nxt.scale(arm_i),
        torque_j: nxt.scale(arm_j),
        shear: s,
    }
}
