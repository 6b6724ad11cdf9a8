//! Contact forces: the linear spring-dashpot normal force, the incremental tangential spring
//! with a Coulomb slider, and the torques they exert (PHYSICS.md, "Contact law").
//!
//! Normal force F_n = k_n d_n + c_n u_n, not clipped (see [`crate::contact`]); the Coulomb cap
//! and Mindlin's k_t use max(F_n, 0). The stored tangential spring force is rotated into the
//! current tangent plane each step (keeping its magnitude), incremented by -k_t v_t dt with v_t
//! the tangential relative velocity at the contact point (spins included), and capped at
//! f max(F_n, 0); when capped the stored spring is reset so that spring + dashpot equals the cap.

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
