//! The first half of velocity Verlet: half kick, drift, and the rebuild and keep-region tests.

use super::*;
/// Step, rebuild threshold and keep region of the kick and drift (see
/// [`Simulation::kick_drift`]).
#[derive(Clone, Copy)]
pub(super) struct DriftSettings<'a> {
    pub(super) half: f64,
    pub(super) dt: f64,
    /// True when the list no longer matches the spheres (a rebuild is due anyway).
    pub(super) stale: bool,
    /// Centres at the last rebuild, empty when the list is stale.
    pub(super) reference: &'a [[f64; 3]],
    /// Square of the displacement that makes a rebuild due (m^2).
    pub(super) limit: f64,
    pub(super) keep: Option<[[f64; 3]; 2]>,
    /// The first slot tested against `keep` (see [`keep_test_from`]).
    pub(super) keep_from: usize,
}

/// The first slot whose sphere may leave the keep region `keep` ([min, max], m) before a
/// rebuild is due: every sphere in a slot before it has its centre at the last rebuild
/// (`reference`) more than half the skin `skin` (m), plus 0.1 % for round-off, inside every
/// face, so that leaving the region would first move it more than half the skin, which makes
/// a rebuild due anyway. The drift tests only the slots from here on: the same decisions,
/// without the six comparisons per sphere where none can matter (in the flume only spheres
/// near the outlet are tested, and they come last in cell order).
pub(super) fn keep_test_from(reference: &[[f64; 3]], keep: [[f64; 3]; 2], skin: f64) -> usize {
    let [lo, hi] = keep;
    let margin = 0.5 * skin * 1.001;
    reference
        .iter()
        .position(|x| !(0..3).all(|a| x[a] - lo[a] > margin && hi[a] - x[a] > margin))
        .unwrap_or(reference.len())
}

impl<'a> DriftSettings<'a> {
    /// The settings of `settings` with Verlet skin `skin` (m) and the centres at the last
    /// rebuild `reference` (used only if it has `n` entries), testing the keep region from
    /// slot `keep_from` on.
    pub(super) fn new(
        settings: &EngineSettings,
        skin: f64,
        reference: &'a [[f64; 3]],
        n: usize,
        keep_from: usize,
    ) -> Self {
        let dt = settings.time_step;
        let stale = reference.len() != n;
        DriftSettings {
            half: 0.5 * dt,
            dt,
            stale,
            reference: if stale { &[] } else { reference },
            limit: 0.25 * skin * skin,
            keep: settings.keep_region,
            keep_from: if stale { 0 } else { keep_from },
        }
    }

    /// Kick and drift of one sphere: centre `x`, velocity `v` and spin `w` with its force `f`
    /// (N) and torque `t` (N m); `inv_mass` (1/kg), `inv_inertia` (1/(kg m^2)).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn sphere(
        &self,
        x: &mut [f64; 3],
        v: &mut [f64; 3],
        w: &mut [f64; 3],
        f: [f64; 3],
        t: [f64; 3],
        inv_mass: f64,
        inv_inertia: f64,
    ) {
        let kick = scale(f, self.half * inv_mass);
        let spin_kick = scale(t, self.half * inv_inertia);
        *v = add(*v, kick);
        *w = add(*w, spin_kick);
        *x = add(*x, scale(*v, self.dt));
    }

    /// True if the sphere in `slot`, now at `x`, makes a rebuild due: it moved more than half
    /// the skin since the last rebuild (or its centre is not a number) or left the keep region.
    #[inline(always)]
    // `!(d2 <= limit)` on purpose: one comparison that is also true for a NaN
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub(super) fn rebuild_due(&self, slot: usize, x: [f64; 3]) -> bool {
        let mut due = false;
        if let Some(r) = self.reference.get(slot) {
            let d = sub(x, *r);
            let d2 = dot(d, d);
            // beyond the limit, or not a number
            due |= !(d2 <= self.limit);
        }
        if let (Some([lo, hi]), true) = (self.keep, slot >= self.keep_from) {
            for a in 0..3 {
                due |= !(x[a] >= lo[a] && x[a] <= hi[a]);
            }
        }
        due
    }
}

/// Inputs of the kick/drift pass.
pub(super) struct Drift<'a> {
    pub(super) next: DriftSettings<'a>,
    pub(super) force: &'a [[f64; 3]],
    pub(super) torque: &'a [[f64; 3]],
    pub(super) radius: &'a [f64],
    pub(super) inv_mass: &'a [f64],
    pub(super) inv_inertia: &'a [f64],
}

impl Drift<'_> {
    /// Kick and drift of the spheres from slot `first` on (centres written to `x` and
    /// `records`); true if a rebuild is due.
    #[inline(always)]
    pub(super) fn chunk(
        &self,
        first: usize,
        x: &mut [[f64; 3]],
        records: &mut [[f64; 4]],
        v: &mut [[f64; 3]],
        w: &mut [[f64; 3]],
    ) -> bool {
        let n = x.len();
        let (records, v, w) = (&mut records[..n], &mut v[..n], &mut w[..n]);
        let radius = &self.radius[first..first + n];
        let force = &self.force[first..first + n];
        let torque = &self.torque[first..first + n];
        let inv_mass = &self.inv_mass[first..first + n];
        let inv_inertia = &self.inv_inertia[first..first + n];
        let mut due = false;
        for k in 0..n {
            let s = &self.next;
            s.sphere(
                &mut x[k],
                &mut v[k],
                &mut w[k],
                force[k],
                torque[k],
                inv_mass[k],
                inv_inertia[k],
            );
            records[k] = centre_radius(x[k], radius[k]);
            due |= s.rebuild_due(first + k, x[k]);
        }
        due
    }
}
