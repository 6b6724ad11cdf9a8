//! The gather pass: for every sphere its cross-list entries in pair order, its wall contacts
//! (batched in lanes) and the second half kick, fused with the next step's drift; and the
//! wall-plane cache it reads.

use super::*;
/// The particle arrays that the gather pass updates (all slots, or those of a part): centres
/// (m), velocities (m/s), spins (rad/s) and wall springs (N, `n_walls` per sphere).
/// The completed pair sums become the new forces and torques.
pub(super) struct GatherArrays<'s> {
    pub(super) position: &'s mut [[f64; 3]],
    /// Centres and radii as [x, y, z, r] (see `Simulation::records`), written with the
    /// centres.
    pub(super) records: &'s mut [[f64; 4]],
    pub(super) velocity: &'s mut [[f64; 3]],
    pub(super) spin: &'s mut [[f64; 3]],
    pub(super) wall_shear: &'s mut [[f64; 3]],
}

impl<'s> GatherArrays<'s> {
    /// The gather's work on these spheres, from slot `first` on, of the part of the pair pass
    /// starting at `part_first`, with cross lists `cross` and pair sums `sum_force`,
    /// `sum_torque`.
    pub(super) fn part(
        self,
        first: usize,
        part_first: usize,
        cross: pairs::CrossLists<'s>,
        sum_force: &'s mut [[f64; 3]],
        sum_torque: &'s mut [[f64; 3]],
    ) -> GatherPart<'s> {
        GatherPart {
            first,
            part_first,
            cross,
            sum_force,
            sum_torque,
            spheres: self,
        }
    }

    /// The arrays of the parts at slot boundaries `cuts` (see [`split_at_cuts`]).
    pub(super) fn split(
        self,
        cuts: &'s [usize],
        n_walls: usize,
    ) -> impl Iterator<Item = GatherArrays<'s>> + 's {
        split_at_cuts(self.position, cuts, 1)
            .zip(split_at_cuts(self.records, cuts, 1))
            .zip(split_at_cuts(self.velocity, cuts, 1))
            .zip(split_at_cuts(self.spin, cuts, 1))
            .zip(split_at_cuts(self.wall_shear, cuts, n_walls))
            .map(
                |((((position, records), velocity), spin), wall_shear)| GatherArrays {
                    position,
                    records,
                    velocity,
                    spin,
                    wall_shear,
                },
            )
    }
}

/// What `near_walls` depends on: a wall's activity, plane, and whether it moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct WallKey {
    pub(super) active: bool,
    pub(super) moving: bool,
    pub(super) origin: [f64; 3],
    pub(super) normal: [f64; 3],
}

impl WallKey {
    pub(super) fn of(w: &Wall) -> Self {
        let moving = w.velocity != [0.0; 3];
        WallKey {
            active: w.active,
            moving,
            // a moving wall is near every sphere whatever its position
            origin: if moving { [0.0; 3] } else { w.origin },
            normal: w.normal,
        }
    }
}

/// The plane of a wall as the gather pass tests it: touching needs 0 < height < radius.
#[derive(Debug, Clone, Copy)]
pub(super) struct Plane {
    pub(super) origin: [f64; 3],
    pub(super) normal: [f64; 3],
    /// 0 for an active wall, +infinity for an inactive one.
    pub(super) floor: f64,
    pub(super) wall: usize,
}

impl Plane {
    /// The plane of wall `w`.
    pub(super) fn of(w: usize, wall: &Wall) -> Self {
        Plane {
            origin: wall.origin,
            normal: wall.normal,
            floor: if wall.active { 0.0 } else { f64::INFINITY },
            wall: w,
        }
    }

    /// Whether the two planes are the same bit for bit.
    pub(super) fn same_bits(&self, other: &Plane) -> bool {
        let bits = |p: &Plane| {
            (
                p.origin.map(f64::to_bits),
                p.normal.map(f64::to_bits),
                p.floor.to_bits(),
                p.wall,
            )
        };
        bits(self) == bits(other)
    }
}

/// Makes `planes` those of `walls`, writing only the planes that changed. Every member of a
/// pass reads them; on a machine whose two cores share no cache, a line written by one core
/// costs the other a transfer of up to about 0.5 us when it next reads it, and the walls are
/// mostly at rest.
pub(super) fn update_planes(planes: &mut Vec<Plane>, walls: &[Wall]) {
    if planes.len() != walls.len() {
        planes.clear();
        planes.extend(walls.iter().enumerate().map(|(w, wall)| Plane::of(w, wall)));
        return;
    }
    for (w, (plane, wall)) in planes.iter_mut().zip(walls).enumerate() {
        let new = Plane::of(w, wall);
        if !plane.same_bits(&new) {
            *plane = new;
        }
    }
}

/// Inputs of the gather pass.
pub(super) struct Gather<'a> {
    pub(super) walls: &'a [Wall],
    pub(super) planes: &'a [Plane],
    pub(super) near_walls: &'a [u64],
    /// Room of the cross lists of the pair pass per block (see [`pairs`]).
    pub(super) cross_start: &'a [u32],
    /// Per block, the work of the last gather, for balancing threads.
    pub(super) gather_cost: &'a [std::sync::atomic::AtomicU32],
    pub(super) contact: &'a ContactTable,
    pub(super) radius: &'a [f64],
    pub(super) inv_mass: &'a [f64],
    pub(super) inv_inertia: &'a [f64],
    pub(super) half: f64,
    pub(super) dt: f64,
    pub(super) n_walls: usize,
    /// Set when the pass also does the next step's kick and drift.
    pub(super) next: Option<DriftSettings<'a>>,
}

/// Sphere-wall contacts collected before a kernel run.
pub(super) const WALL_HITS: usize = 128;

/// A touching sphere-wall pair of the gather pass: sphere (index in the chunk), wall, the
/// wall's pair kind, and the wall's point nearest the centre (m).
#[derive(Debug, Clone, Copy)]
pub(super) struct WallHit {
    pub(super) sphere: u32,
    pub(super) wall: u32,
    pub(super) kind: PairKind,
    pub(super) point: [f64; 3],
}

impl Default for WallHit {
    fn default() -> Self {
        WallHit {
            sphere: 0,
            wall: 0,
            kind: PairKind::SphereWall,
            point: [0.0; 3],
        }
    }
}

/// Room for one collection of wall contacts and their results, one per thread, kept by the
/// simulation and reused by every chunk a thread gathers (zeroing its 14 kB per chunk made
/// small chunks slow, and once per step per thread cost about 0.5 us).
#[derive(Clone)]
pub(super) struct WallScratch {
    pub(super) hits: [WallHit; WALL_HITS],
    pub(super) out: [WallOut; WALL_HITS],
}

impl std::fmt::Debug for WallScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("WallScratch")
    }
}

impl Default for WallScratch {
    fn default() -> Self {
        WallScratch {
            hits: [WallHit::default(); WALL_HITS],
            out: [WallOut::default(); WALL_HITS],
        }
    }
}

/// Counts the gather work of the blocks of a part of the slots `first..end` (spheres + 4 x
/// wall contacts per block) and stores it in [`Gather::gather_cost`], block by block.
pub(super) struct GatherWork {
    pub(super) first: usize,
    pub(super) end: usize,
    /// The block being counted, and its wall contacts so far.
    pub(super) block: usize,
    pub(super) hits: u32,
}

impl GatherWork {
    /// A wall contact of the sphere in `slot` (slots in increasing order).
    #[inline(always)]
    pub(super) fn hit(&mut self, gather: &Gather<'_>, slot: usize) {
        while self.block < slot / pairs::BLOCK {
            self.store(gather);
        }
        self.hits += 1;
    }

    /// Stores the count of the current block and moves to the next.
    pub(super) fn store(&mut self, gather: &Gather<'_>) {
        let b = self.block;
        let spheres = ((b + 1) * pairs::BLOCK).min(self.end) - (b * pairs::BLOCK).max(self.first);
        // added: a part's spheres may be gathered in many chunks, by several threads (see
        // `fused_pass`); the counts are zeroed before each gather pass
        if let Some(c) = gather.gather_cost.get(b) {
            c.fetch_add(
                spheres as u32 + 4 * self.hits,
                std::sync::atomic::Ordering::Relaxed,
            );
        }
        self.block += 1;
        self.hits = 0;
    }

    /// Stores the counts of the part's remaining blocks.
    pub(super) fn finish(mut self, gather: &Gather<'_>) {
        while self.block * pairs::BLOCK < self.end {
            self.store(gather);
        }
    }
}

/// Centres (m), velocities (m/s) and spins (rad/s) of the spheres of a gather chunk.
pub(super) struct Spheres<'s> {
    pub(super) position: &'s [[f64; 3]],
    pub(super) velocity: &'s [[f64; 3]],
    pub(super) spin: &'s [[f64; 3]],
}

/// Force, torque (on the sphere) and updated spring of a [`WallHit`].
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct WallOut {
    pub(super) force: [f64; 3],
    pub(super) torque: [f64; 3],
    pub(super) shear: [f64; 3],
}

/// The spheres from slot `first` on that one call of the gather pass updates: their pair sums
/// (gravity plus own-block pair forces, N, and pair torques, N m; see [`pairs`]; completed
/// here into the new force and torque), their last step's force and torque (N, N m; only
/// read), velocity and spin (half-step on entry,
/// end of step on return, or the next step's half-step), centres (moved only by the next
/// step's drift) and wall springs (N, `n_walls` per sphere).
pub(super) struct GatherPart<'s> {
    pub(super) first: usize,
    /// First slot of the part of the pair pass these spheres belong to (a block boundary).
    pub(super) part_first: usize,
    /// The cross lists with entries for these spheres (see [`pairs::add_cross`]).
    pub(super) cross: pairs::CrossLists<'s>,
    pub(super) sum_force: &'s mut [[f64; 3]],
    pub(super) sum_torque: &'s mut [[f64; 3]],
    /// Their particle arrays.
    pub(super) spheres: GatherArrays<'s>,
}

impl Gather<'_> {
    /// [`Gather::chunk_lanes`] with AVX lanes where the CPU has AVX2, else portable lanes;
    /// the scalar walls when there are more than 64.
    /// Returns true if the next step's drift (if done) made a rebuild due.
    pub(super) fn chunk(&self, mut part: GatherPart<'_>, scratch: &mut WallScratch) -> bool {
        self.add_cross(&mut part);
        if self.planes.len() > 64 {
            self.walls_scalar(&mut part);
            let (p, s) = (part.spheres, part.first);
            return self.kick_all::<lanes::Portable>(
                s,
                part.sum_force,
                part.sum_torque,
                p.position,
                p.records,
                p.velocity,
                p.spin,
            );
        }
        #[cfg(target_arch = "x86_64")]
        if pairs::simd_available() {
            // SAFETY: the CPU has AVX2, POPCNT and BMI1 (`simd_available`).
            return unsafe { self.chunk_avx2(part, scratch) };
        }
        self.chunk_lanes::<lanes::Portable>(part, scratch)
    }

    /// [`Gather::chunk_lanes`] with AVX lanes, compiled for AVX2, POPCNT and BMI1.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    pub(super) unsafe fn chunk_avx2(
        &self,
        part: GatherPart<'_>,
        scratch: &mut WallScratch,
    ) -> bool {
        self.chunk_lanes::<lanes::Avx>(part, scratch)
    }

    /// Pair sums (completed by [`Gather::chunk`]), wall contacts in wall order (evaluated
    /// in batches by [`forces::kernel`], with the wall as a second body of radius 0 and no
    /// spin: the same operations as [`forces::sphere_wall`]), and the second half kick of the
    /// spheres from slot `first` on.
    #[inline(always)]
    pub(super) fn chunk_lanes<T: lanes::Lanes>(
        &self,
        part: GatherPart<'_>,
        scratch: &mut WallScratch,
    ) -> bool {
        let GatherPart {
            first,
            sum_force,
            sum_torque,
            spheres:
                GatherArrays {
                    position,
                    records,
                    velocity,
                    spin,
                    wall_shear,
                },
            ..
        } = part;
        let n_walls = self.n_walls;
        let n = velocity.len();
        let WallScratch { hits, out } = scratch;
        let mut start = 0;
        let mut work = GatherWork {
            first,
            end: first + n,
            block: first / pairs::BLOCK,
            hits: 0,
        };
        let mut due = false;
        while start < n {
            // collect the wall contacts of spheres start..end
            let mut count = 0;
            let mut end = start;
            while end < n {
                let slot = first + end;
                let mut near = self.near_walls[slot];
                if count + near.count_ones() as usize > WALL_HITS {
                    break;
                }
                let (pos, r) = (position[end], self.radius[slot]);
                while near != 0 {
                    let w = near.trailing_zeros() as usize;
                    near &= near - 1;
                    let plane = &self.planes[w];
                    let shear = &mut wall_shear[end * n_walls + w];
                    let height = dot(sub(pos, plane.origin), plane.normal);
                    // inactive walls have an infinite offset and never touch
                    if height < r && height > plane.floor {
                        let wall = &self.walls[plane.wall];
                        let point = wall.closest_point(pos);
                        let d = sub(point, pos);
                        let d2 = dot(d, d);
                        if d2 < r * r && d2 != 0.0 {
                            hits[count] = WallHit {
                                sphere: end as u32,
                                wall: w as u32,
                                kind: wall.kind,
                                point,
                            };
                            count += 1;
                            continue;
                        }
                    }
                    forget_spring(shear);
                }
                end += 1;
            }
            let spheres = Spheres {
                position,
                velocity,
                spin,
            };
            self.wall_batches::<T>(&hits[..count], first, &spheres, wall_shear, out);
            // the wall forces added to the sums, in wall order per sphere
            for (hit, o) in hits[..count].iter().zip(out.iter()) {
                let k = hit.sphere as usize;
                sum_force[k] = add(sum_force[k], o.force);
                sum_torque[k] = add(sum_torque[k], o.torque);
                wall_shear[k * n_walls + hit.wall as usize] = o.shear;
                work.hit(self, first + k);
            }
            let (a, b) = (start, end);
            due |= self.kick_all::<T>(
                first + a,
                &sum_force[a..b],
                &sum_torque[a..b],
                &mut position[a..b],
                &mut records[a..b],
                &mut velocity[a..b],
                &mut spin[a..b],
            );
            start = end;
        }
        work.finish(self);
        due
    }

    /// Second half kick of the spheres from slot `first` on with their completed sums (N,
    /// N m), then, if this pass does it, the next step's kick and drift (centres written to
    /// `position` and `records`); true if that drift made a rebuild due.
    ///
    /// [`lanes::LANES`] spheres at a time, their vectors' components one after the other in
    /// `T` lanes (each sphere's factors spread over its three components, see
    /// [`lanes::Lanes::spread3`]); then, sphere by sphere, the records and the rebuild test.
    /// The same operations per component as the scalar loop for the last spheres (the second
    /// half kick, then [`DriftSettings::sphere`]), so the same bits.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn kick_all<T: lanes::Lanes>(
        &self,
        first: usize,
        sum_force: &[[f64; 3]],
        sum_torque: &[[f64; 3]],
        position: &mut [[f64; 3]],
        records: &mut [[f64; 4]],
        velocity: &mut [[f64; 3]],
        spin: &mut [[f64; 3]],
    ) -> bool {
        use lanes::LANES;
        let n = sum_force.len();
        let sum_torque = &sum_torque[..n];
        let (position, velocity, spin) = (&mut position[..n], &mut velocity[..n], &mut spin[..n]);
        let records = &mut records[..n];
        let radius = &self.radius[first..first + n];
        let inv_mass = &self.inv_mass[first..first + n];
        let inv_inertia = &self.inv_inertia[first..first + n];
        let half = self.half;
        let grouped = n / LANES * LANES;
        let flat = |v: &[[f64; 3]]| v.as_ptr() as *const f64;
        let flat_mut = |v: &mut [[f64; 3]]| v.as_mut_ptr() as *mut f64;
        let (sf, st) = (flat(sum_force), flat(sum_torque));
        let (x, v, w) = (flat_mut(position), flat_mut(velocity), flat_mut(spin));
        let splat = T::splat;
        for k in (0..grouped).step_by(LANES) {
            // SAFETY: spheres k..k + LANES are within every array (k + LANES <= n): their
            // components are the f64 3k..3(k + LANES), LANES at a time.
            unsafe {
                let (im, ii) = (
                    T::load(inv_mass.as_ptr().add(k)),
                    T::load(inv_inertia.as_ptr().add(k)),
                );
                let (kick_m, kick_i) = ((splat(half) * im).spread3(), (splat(half) * ii).spread3());
                let next = self.next.as_ref().map(|next| {
                    (
                        (splat(next.half) * im).spread3(),
                        (splat(next.half) * ii).spread3(),
                        next.dt,
                    )
                });
                for c in 0..3 {
                    let at = 3 * k + c * LANES;
                    let f = T::load(sf.add(at));
                    // half-step v + dt/2 F_old/m  ->  end of step v + dt/2 (F_old + F_new)/m
                    let vel = T::load(v.add(at)) + f * kick_m[c];
                    let t = T::load(st.add(at));
                    let spn = T::load(w.add(at)) + t * kick_i[c];
                    match &next {
                        Some((m, i, dt)) => {
                            // the next step's half kick and drift (`DriftSettings::sphere`)
                            let half_step = vel + f * m[c];
                            let centre = T::load(x.add(at)) + half_step * splat(*dt);
                            centre.store(x.add(at));
                            half_step.store(v.add(at));
                            (spn + t * i[c]).store(w.add(at));
                        }
                        None => {
                            vel.store(v.add(at));
                            spn.store(w.add(at));
                        }
                    }
                }
            }
        }
        let mut due = false;
        if let Some(next) = &self.next {
            for k in 0..grouped {
                records[k] = centre_radius(position[k], radius[k]);
                due |= next.rebuild_due(first + k, position[k]);
            }
        }
        for k in grouped..n {
            let (f, t) = (sum_force[k], sum_torque[k]);
            // half-step v + dt/2 F_old/m  ->  end of step v + dt/2 (F_old + F_new)/m
            velocity[k] = add(velocity[k], scale(f, half * inv_mass[k]));
            spin[k] = add(spin[k], scale(t, half * inv_inertia[k]));
            if let Some(next) = &self.next {
                let (x, v, w) = (&mut position[k], &mut velocity[k], &mut spin[k]);
                next.sphere(x, v, w, f, t, inv_mass[k], inv_inertia[k]);
                records[k] = centre_radius(*x, radius[k]);
                due |= next.rebuild_due(first + k, *x);
            }
        }
        due
    }

    /// Evaluates the wall contacts `hits`, [`lanes::LANES`] of one wall kind at a time, into
    /// `out` (same order as `hits`).
    #[inline(always)]
    pub(super) fn wall_batches<T: lanes::Lanes>(
        &self,
        hits: &[WallHit],
        first: usize,
        spheres: &Spheres<'_>,
        wall_shear: &[[f64; 3]],
        out: &mut [WallOut; WALL_HITS],
    ) {
        use lanes::{LANES, V3};
        let mut of_kind = [0usize; WALL_HITS];
        for kind in [
            PairKind::SphereBase,
            PairKind::SphereWall,
            PairKind::SphereSphere,
        ] {
            let mut m = 0;
            for (h, hit) in hits.iter().enumerate() {
                of_kind[m] = h;
                m += (hit.kind == kind) as usize;
            }
            let params = self.contact.get(kind);
            for batch in of_kind[..m].chunks(LANES) {
                // spare lanes repeat the first contact; their results are dropped
                let h: [usize; LANES] =
                    std::array::from_fn(|l| batch[if l < batch.len() { l } else { 0 }]);
                let hit = |l: usize| &hits[h[l]];
                let sphere = |l: usize| hit(l).sphere as usize;
                let wall = |l: usize| &self.walls[self.planes[hit(l).wall as usize].wall];
                let n_walls = self.n_walls;
                let input = forces::Batch {
                    position_i: V3::gather(std::array::from_fn(|l| spheres.position[sphere(l)])),
                    position_j: V3::gather(std::array::from_fn(|l| hit(l).point)),
                    velocity_i: V3::gather(std::array::from_fn(|l| spheres.velocity[sphere(l)])),
                    velocity_j: V3::gather(std::array::from_fn(|l| wall(l).velocity)),
                    spin_i: V3::gather(std::array::from_fn(|l| spheres.spin[sphere(l)])),
                    spin_j: V3::zero(),
                    radius_i: T::from_array(std::array::from_fn(|l| {
                        self.radius[first + sphere(l)]
                    })),
                    radius_j: T::splat(0.0),
                    shear: V3::gather(std::array::from_fn(|l| {
                        wall_shear[sphere(l) * n_walls + hit(l).wall as usize]
                    })),
                };
                let result = forces::kernel(&input, params, self.dt, false);
                let (force, torque, shear) = (
                    result.force.scatter(),
                    result.torque_i.scatter(),
                    result.shear.scatter(),
                );
                for (l, &h) in batch.iter().enumerate() {
                    out[h] = WallOut {
                        force: force[l],
                        torque: torque[l],
                        shear: shear[l],
                    };
                }
            }
        }
    }

    /// The wall contacts of [`Gather::chunk_lanes`] in scalar form, added to the part's pair
    /// sums, for scenes with more than 64 walls (beyond what the `near_walls` bit masks
    /// hold): every sphere is tested against every wall.
    pub(super) fn walls_scalar(&self, part: &mut GatherPart<'_>) {
        let n_walls = self.n_walls;
        let p = &mut part.spheres;
        for k in 0..p.velocity.len() {
            let slot = part.first + k;
            let (f, t) = (&mut part.sum_force[k], &mut part.sum_torque[k]);
            let (pos, r) = (p.position[k], self.radius[slot]);
            let shears = &mut p.wall_shear[k * n_walls..k * n_walls + self.planes.len()];
            let (v, w) = (p.velocity[k], p.spin[k]);
            for (plane, shear) in self.planes.iter().zip(shears.iter_mut()) {
                self.wall(plane, shear, pos, r, v, w, f, t);
            }
        }
    }

    /// Adds the cross lists to the pair sums of the part's spheres, completing them: gravity
    /// plus all pair forces (N), and all pair torques (N m), of each sphere.
    #[inline(always)]
    pub(super) fn add_cross(&self, part: &mut GatherPart<'_>) {
        pairs::add_cross(
            part.cross,
            self.cross_start,
            part.part_first,
            part.first,
            part.sum_force,
            part.sum_torque,
        );
    }

    /// Contact of one sphere with one wall, added to its force `f` and torque `t`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn wall(
        &self,
        plane: &Plane,
        shear: &mut [f64; 3],
        pos: [f64; 3],
        r: f64,
        velocity: [f64; 3],
        spin: [f64; 3],
        f: &mut [f64; 3],
        t: &mut [f64; 3],
    ) {
        let height = dot(sub(pos, plane.origin), plane.normal);
        // inactive walls have an infinite offset and never touch
        if !(height < r && height > plane.floor) {
            forget_spring(shear);
            return;
        }
        let wall = &self.walls[plane.wall];
        let closest = wall.closest_point(pos);
        let Some(touch) = sphere_wall(pos, r, velocity, spin, closest, wall.velocity) else {
            *shear = [0.0; 3];
            return;
        };
        let out = contact_force(&touch, self.contact.get(wall.kind), shear, self.dt);
        *f = add(*f, out.force);
        *t = add(*t, out.torque_first);
    }
}
