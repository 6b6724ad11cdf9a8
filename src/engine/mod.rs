//! The soft-sphere DEM engine.
//!
//! - [`state`]: particle arrays (structure of arrays);
//! - [`walls`]: finite rectangular walls;
//! - [`neighbor`]: cell grid and Verlet pair list with contact history;
//! - [`forces`]: the contact law for one contact (walls use it directly);
//! - `pairs` (crate-private): the sphere-sphere pass, blocks of slots and a batched SIMD
//!   kernel;
//! - `lanes` (crate-private): the lane types of that kernel; the AVX2 ones execute AVX2
//!   instructions, so only code behind CPU detection (`pairs::simd_available`) makes them;
//! - [`kernel_bench`]: the kernel's micro-benchmark and which kernel runs here;
//! - `drift` (private): the first half kick and the drift, with the rebuild and keep-region
//!   tests;
//! - `gather` (private): the gather pass (cross-list entries, wall contacts in lanes, the
//!   second half kick fused with the next drift) and its wall-plane cache;
//! - `fused` (private): the pair and gather passes as one pass of a thread team;
//! - `settings` (private): [`EngineSettings`] and the per-pass clocks [`PassTimes`];
//! - this module: [`Simulation`], which runs the step loop.
//!
//! One step is velocity Verlet in three flat passes: (1) half kick and drift of every sphere,
//! (2) the pair pass: per block of slots, the forces of the touching candidate pairs summed into
//! the block's spheres, forces on spheres of later blocks into cross lists, (3) for every
//! sphere its cross-list entries in pair order, its wall contacts and the second half kick.
//! Within [`Simulation::run_steps`] and [`Simulation::run_until`], pass (1) of the next step
//! runs inside pass (3), sphere by sphere, so a step takes two passes; on a [`team`] of
//! threads passes (2) and (3) are one (`fused_pass`): each thread goes from its pairs on to
//! its spheres, waiting only where the pairs of earlier threads reach into its slots. The
//! blocks and every
//! summation order are fixed by the slots alone, so runs are bit-identical on any number of
//! threads (and on CPUs with or without AVX2).

mod drift;
pub mod forces;
mod fused;
mod gather;
pub mod kernel_bench;
pub(crate) mod lanes;
pub mod neighbor;
pub(crate) mod pairs;
mod settings;
pub mod state;
pub mod team;
pub mod walls;

use crate::contact::{ContactTable, PairKind};
use crate::error::{Error, Result};
use forces::{contact_force, forget_spring, sphere_wall};
use neighbor::{Grid, NeighborList};
use serde::{Deserialize, Serialize};
pub use state::Particles;
use state::{add, centre_radius, dot, scale, sub};
pub use walls::Wall;

use drift::*;
pub use fused::HOLD_BACK_MEMBER;
use fused::*;
use gather::*;
pub use settings::{EngineSettings, PassTimes};
use team::{broadcast_parts, split_at_cuts, split_by_lengths};

/// Smallest scene that [`Simulation::run_steps`] runs with a [`team`] of threads: four
/// blocks of the pair pass.
pub const TEAM_MIN_SPHERES: usize = 4 * pairs::BLOCK;

/// A running simulation: spheres, walls, contact constants and the contact history.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Simulation {
    /// Sphere state.
    pub particles: Particles,
    /// Walls.
    pub walls: Vec<Wall>,
    /// Contact constants per pair kind.
    pub contact: ContactTable,
    /// Integrator settings.
    pub settings: EngineSettings,
    /// Verlet list and sphere-sphere contact history (read it through
    /// [`Simulation::neighbors`]: only a rebuild may change the list).
    pub(crate) neighbors: NeighborList,
    /// Stored tangential spring force of each (sphere, wall) pair, index sphere * walls + wall (N).
    pub wall_shear: Vec<[f64; 3]>,
    /// Simulated time (s).
    pub time: f64,
    /// Steps taken.
    pub steps: u64,
    /// Sum over the steps taken of the number of spheres (particle-steps, the unit of the
    /// speed figures).
    #[serde(default)]
    pub particle_steps: u64,
    /// (id, time) of every sphere removed by the keep region.
    pub removed: Vec<(u32, f64)>,
    /// Total energy bound used by the energy check (J), set at the first step.
    energy_ceiling: Option<f64>,
    /// Kinetic plus potential energy carried away by removed spheres (J), for the energy check.
    #[serde(default)]
    removed_energy: f64,
    #[serde(skip)]
    grid: Grid,
    /// Block layout of the pair list (see [`pairs`]).
    #[serde(skip)]
    layout: pairs::Layout,
    /// Which pairs touched in the last pair pass (see [`pairs::PairSums::masks`]), made
    /// anew with the layout.
    #[serde(skip)]
    masks: Vec<u16>,
    /// Cross lists of the pair pass, and the length of each block's list.
    #[serde(skip)]
    cross: Vec<pairs::Cross>,
    #[serde(skip)]
    cross_len: Vec<[u32; 2]>,
    #[serde(skip)]
    planes: Vec<Plane>,
    /// Block and slot boundaries of the parts each thread works on (see
    /// [`broadcast_parts`]).
    #[serde(skip)]
    block_cuts: Vec<usize>,
    /// Room for the next pass's block cuts, compared with `block_cuts` before replacing them.
    #[serde(skip)]
    next_cuts: Vec<usize>,
    #[serde(skip)]
    slot_cuts: Vec<usize>,
    /// Per-sphere sums of gravity and the own-block pair forces, and of the pair torques,
    /// completed by the gather; then swapped with the particles' forces and torques.
    #[serde(skip)]
    sum_force: Vec<[f64; 3]>,
    #[serde(skip)]
    sum_torque: Vec<[f64; 3]>,
    /// Centre and radius of every slot, [x, y, z, r] (m): the pair pass loads both with one
    /// read. Written with the centres by every drift (a run starts with a drift of its own
    /// over all spheres, so changes made to the particles between runs reach them), and made
    /// anew after a rebuild.
    #[serde(skip)]
    records: state::Records,
    /// Room for the wall contacts of the gather, one per thread, kept from step to step.
    #[serde(skip)]
    wall_scratch: Vec<WallScratch>,
    /// Per slot, bit w set when wall w may touch the sphere before the next rebuild.
    #[serde(skip)]
    near_walls: Vec<u64>,
    /// The walls `near_walls` was computed for; `None` forces a refresh.
    #[serde(skip)]
    near_for: Option<Vec<WallKey>>,
    /// Mass of each slot (kg), 1 / inv_mass, refreshed at every rebuild.
    #[serde(skip)]
    mass: Vec<f64>,
    /// Set by the kick/drift pass when the list must be rebuilt.
    #[serde(skip)]
    rebuild_due: bool,
    /// The first slot the drift tests against the keep region, and the region it was found
    /// for at the last rebuild (see [`keep_test_from`]); (0, _) tests every slot.
    #[serde(skip)]
    keep_test: (usize, Option<[[f64; 3]; 2]>),
    /// Set when the last pass already did the next step's kick and drift.
    #[serde(skip)]
    drifted: bool,
    /// Time spent per pass.
    #[serde(skip)]
    pub timings: PassTimes,
}

impl Simulation {
    /// A simulation of `particles` inside `walls`; checks the settings.
    pub fn new(
        particles: Particles,
        walls: Vec<Wall>,
        contact: ContactTable,
        settings: EngineSettings,
    ) -> Result<Self> {
        if !(settings.time_step.is_finite() && settings.time_step > 0.0) {
            return Err(Error::config(
                "time_step",
                "must be a positive number of seconds",
            ));
        }
        if !(settings.skin_fraction > 0.0 && settings.skin_fraction <= 1.0) {
            return Err(Error::config("skin_fraction", "must lie in (0, 1]"));
        }
        let max_d = 2.0 * particles.radius.iter().copied().fold(0.0, f64::max);
        let n_walls = walls.len();
        let n = particles.len();
        Ok(Simulation {
            particles,
            walls,
            contact,
            settings,
            neighbors: NeighborList::new(settings.skin_fraction * max_d),
            wall_shear: vec![[0.0; 3]; n * n_walls.max(1)],
            time: 0.0,
            steps: 0,
            particle_steps: 0,
            removed: Vec::new(),
            energy_ceiling: None,
            removed_energy: 0.0,
            grid: Grid::default(),
            layout: pairs::Layout::default(),
            masks: Vec::new(),
            cross: Vec::new(),
            cross_len: Vec::new(),
            block_cuts: Vec::new(),
            next_cuts: Vec::new(),
            slot_cuts: Vec::new(),
            planes: Vec::new(),
            sum_force: Vec::new(),
            sum_torque: Vec::new(),
            records: state::Records::default(),
            wall_scratch: Vec::new(),
            near_walls: Vec::new(),
            near_for: None,
            mass: Vec::new(),
            rebuild_due: false,
            keep_test: (0, None),
            drifted: false,
            timings: PassTimes::default(),
        })
    }

    /// Number of spheres still in the simulation.
    pub fn len(&self) -> usize {
        self.particles.len()
    }

    /// True when every sphere has been removed.
    pub fn is_empty(&self) -> bool {
        self.particles.is_empty()
    }

    /// Advances `n` steps (see [`Simulation::team_size`] for the threads used).
    pub fn run_steps(&mut self, n: u64) -> Result<()> {
        team::with_team(self.team_size(), || {
            for k in 0..n {
                self.advance(k + 1 < n)?;
            }
            Ok(())
        })
    }

    /// Advances until the simulated time reaches `t_end` (s) (to within half a step); see
    /// [`Simulation::team_size`] for the threads used.
    pub fn run_until(&mut self, t_end: f64) -> Result<()> {
        team::with_team(self.team_size(), || {
            let dt = self.settings.time_step;
            while self.time + 0.5 * dt < t_end {
                // the same sum as the loop condition after this step
                let another = (self.time + dt) + 0.5 * dt < t_end;
                self.advance(another)?;
            }
            Ok(())
        })
    }

    /// Threads a step is shared between, and the size of the [`team`] that
    /// [`Simulation::run_steps`] and [`Simulation::run_until`] start: as many as the current
    /// rayon pool has, for scenes of at least [`TEAM_MIN_SPHERES`]; smaller scenes (too
    /// little work per pass to share) run on one thread, so that many small runs side by side
    /// (tests, calibration) do not wait on or spin against each other. A lone
    /// [`Simulation::step`] starts no team and shares its passes through rayon::join.
    /// Results are the same either way.
    pub fn team_size(&self) -> usize {
        if self.len() >= TEAM_MIN_SPHERES {
            rayon::current_num_threads()
        } else {
            1
        }
    }

    /// The Verlet list and the sphere-sphere contact history.
    pub fn neighbors(&self) -> &NeighborList {
        &self.neighbors
    }

    /// Checks what a simulation read from a file must hold beyond its fields' types: the
    /// pair list in the order the pair pass relies on, with one spring per pair (see
    /// [`neighbor::check_pairs`]).
    pub fn check_restored(&self) -> std::result::Result<(), String> {
        let nl = &self.neighbors;
        neighbor::check_pairs(&nl.pairs, self.particles.len())?;
        if nl.shear.len() != nl.pairs.len() {
            return Err(format!(
                "{} springs for {} pairs",
                nl.shear.len(),
                nl.pairs.len()
            ));
        }
        Ok(())
    }

    /// Advances one time step.
    pub fn step(&mut self) -> Result<()> {
        self.advance(false)
    }

    /// Advances one time step; when `another` follows at once, the first half of that next
    /// step (kick and drift) is done in this step's last pass, sphere by sphere, saving a
    /// pass over the spheres (the same operations in the same order: results are the same
    /// bits). Not across a health check, so that the check sees the end of this step.
    fn advance(&mut self, another: bool) -> Result<()> {
        let dt = self.settings.time_step;
        // the first step builds the list and the initial forces; a simulation restored from a
        // checkpoint has both and continues bit-identically
        if self.neighbors.rebuilds == 0 {
            self.rebuild();
            self.compute_forces(false, false);
            if self.energy_ceiling.is_none() {
                self.energy_ceiling = Some(self.energy_bound());
            }
        }
        if self.mass.len() != self.particles.len() {
            // restored from a checkpoint: the derived per-slot cache is not stored
            self.mass.clear();
            self.mass
                .extend(self.particles.inv_mass.iter().map(|&m| 1.0 / m));
        }
        if !self.drifted {
            let clock = std::time::Instant::now();
            self.kick_drift();
            self.timings.drift += clock.elapsed().as_secs_f64();
        }
        for w in &mut self.walls {
            w.advance(dt);
        }
        if self.rebuild_due {
            let clock = std::time::Instant::now();
            self.rebuild();
            self.timings.rebuild += clock.elapsed().as_secs_f64();
        }
        let checked_next = (self.steps + 1) % self.settings.check_every == 0;
        self.compute_forces(true, another && !checked_next);
        self.time += dt;
        self.steps += 1;
        self.particle_steps += self.particles.len() as u64;
        if self.steps % self.settings.check_every == 0 {
            self.check_health()?;
        }
        Ok(())
    }

    /// Removes spheres outside the keep region, sorts the rest in cell order, rebuilds the list.
    fn rebuild(&mut self) {
        let n_walls = self.walls.len().max(1);
        if let Some([lo, hi]) = self.settings.keep_region {
            let keep: Vec<bool> = self
                .particles
                .position
                .iter()
                .map(|p| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]))
                .collect();
            if keep.iter().any(|k| !k) {
                for (k, &kept) in keep.iter().enumerate() {
                    if !kept {
                        self.removed.push((self.particles.id[k], self.time));
                        self.removed_energy += self.sphere_energy(k);
                    }
                }
                self.particles.retain(&keep);
                let mut k = 0;
                self.wall_shear.retain(|_| {
                    k += 1;
                    keep[(k - 1) / n_walls]
                });
                // slots moved: the pair list must be rebuilt against the old ids
                self.remap_after_retain(&keep);
            }
        }
        let cell =
            2.0 * self.particles.radius.iter().copied().fold(0.0, f64::max) + self.neighbors.skin;
        let order = neighbor::spatial_order(&self.particles, cell.max(1e-9));
        self.particles.permute(&order);
        let old_wall = std::mem::take(&mut self.wall_shear);
        self.wall_shear.reserve(old_wall.len());
        for &k in &order {
            let k = k as usize;
            self.wall_shear
                .extend_from_slice(&old_wall[k * n_walls..(k + 1) * n_walls]);
        }
        let parts = self.team_size();
        self.neighbors
            .rebuild_in_parts(&self.particles, &order, &mut self.grid, parts);
        self.mass.clear();
        self.mass
            .extend(self.particles.inv_mass.iter().map(|&m| 1.0 / m));
        let keep = self.settings.keep_region;
        let from = keep.map_or(0, |k| {
            keep_test_from(&self.neighbors.reference, k, self.neighbors.skin)
        });
        self.keep_test = (from, keep);
        self.rebuild_due = false;
        self.near_for = None;
        // the slots moved
        self.records.make(&self.particles);
    }

    /// The first slot the drift must test against the keep region (0 unless the last rebuild
    /// found it for the current region).
    fn keep_from(&self) -> usize {
        match self.keep_test {
            (from, region) if region == self.settings.keep_region => from,
            _ => 0,
        }
    }

    /// Marks for every sphere the walls that can touch it before the next rebuild: active
    /// walls that move, or whose plane is nearer than radius + skin (a rebuild comes before
    /// any sphere moves half the skin). Wall shear slots of the other walls are zeroed, as the
    /// gather would do for a wall not in contact.
    fn refresh_near_walls(&mut self) {
        let n_walls = self.walls.len().max(1);
        let skin = self.neighbors.skin;
        let p = &self.particles;
        let walls = &self.walls;
        self.near_walls.clear();
        self.near_walls.resize(p.len(), 0);
        // in slot ranges, one per member of the team
        let parts = self.team_size();
        let cuts: Vec<usize> = (0..=parts).map(|t| t * p.len() / parts).collect();
        let pieces: Vec<_> = split_at_cuts(&mut self.near_walls, &cuts, 1)
            .zip(split_at_cuts(&mut self.wall_shear, &cuts, n_walls))
            .zip(&cuts)
            .collect();
        broadcast_parts(pieces, |((near_walls, wall_shear), &first)| {
            for (k, mask) in near_walls.iter_mut().enumerate() {
                let slot = first + k;
                for (w, wall) in walls.iter().enumerate() {
                    let near = wall.active
                        && (wall.velocity != [0.0; 3] || {
                            let h = wall.plane_distance(p.position[slot]);
                            h < p.radius[slot] + skin || h.is_nan()
                        });
                    if w >= 64 {
                        // more than 64 walls: the gather tests all of them
                    } else if near {
                        *mask |= 1u64 << w;
                    } else {
                        wall_shear[k * n_walls + w] = [0.0; 3];
                    }
                }
            }
        });
        self.near_for = Some(self.walls.iter().map(WallKey::of).collect());
    }

    /// After removal, pair slots refer to old slots: rewrite the pair list to the new slots
    /// dropping pairs with a removed sphere, so that the rebuild's history carry-over (by the
    /// spheres' slots in this list) finds the kept pairs.
    fn remap_after_retain(&mut self, keep: &[bool]) {
        let mut new_slot = vec![u32::MAX; keep.len()];
        let mut next = 0u32;
        for (k, &kept) in keep.iter().enumerate() {
            if kept {
                new_slot[k] = next;
                next += 1;
            }
        }
        let nl = &mut self.neighbors;
        let mut pairs = Vec::with_capacity(nl.pairs.len());
        let mut shear = Vec::with_capacity(nl.shear.len());
        for (p, s) in nl.pairs.iter().zip(&nl.shear) {
            let (a, b) = (new_slot[p.i as usize], new_slot[p.j as usize]);
            if a != u32::MAX && b != u32::MAX {
                pairs.push(neighbor::Pair { i: a, j: b });
                shear.push(*s);
            }
        }
        nl.pairs = pairs;
        nl.shear = shear;
    }

    /// The pair pass (blocks and cross lists, see [`pairs`]), then per sphere its cross-list
    /// entries, walls and the second half kick (none when `kick` is false: the initial forces),
    /// and when `drift_next` is set, the kick and drift of the next step (see
    /// [`Simulation::kick_drift`]). The completed sums then become the particles' forces and
    /// torques (the arrays are swapped).
    fn compute_forces(&mut self, kick: bool, drift_next: bool) {
        let walls_changed = match &self.near_for {
            Some(keys) => {
                keys.len() != self.walls.len()
                    || keys
                        .iter()
                        .zip(&self.walls)
                        .any(|(k, w)| *k != WallKey::of(w))
            }
            None => true,
        };
        if walls_changed || self.near_walls.len() != self.particles.len() {
            self.refresh_near_walls();
        }
        let dt = self.settings.time_step;
        let threads = self.team_size();
        let parallel = threads > 1;
        let keep_from = self.keep_from();
        let nl = &mut self.neighbors;
        let n = self.particles.len();
        if self.layout.update(&nl.pairs, n, nl.rebuilds) {
            // a new list (or a restart): which pairs hold a spring
            pairs::touch_masks(&self.layout, &nl.shear, &mut self.masks);
        }
        // The members read the cuts in every pass: they are written only when they change
        // (rarely), so that their cache lines stay shared (see `update_planes`).
        self.layout.cuts(threads, &mut self.next_cuts);
        if self.next_cuts != self.block_cuts {
            std::mem::swap(&mut self.next_cuts, &mut self.block_cuts);
        }
        let block_cuts = &self.block_cuts;
        let slot_cuts = block_cuts.iter().map(|&b| (b * pairs::BLOCK).min(n));
        if !self.slot_cuts.iter().copied().eq(slot_cuts.clone()) {
            self.slot_cuts.clear();
            self.slot_cuts.extend(slot_cuts);
        }
        self.cross
            .resize(self.layout.cross_count(), pairs::Cross::default());
        self.cross_len.resize(self.layout.blocks(), [0; 2]);
        self.sum_force.resize(n, [0.0; 3]);
        self.sum_torque.resize(n, [0.0; 3]);
        // the gather adds its counts (see `GatherWork::store`); `cuts` above used the last ones
        for c in &self.layout.gather_cost {
            c.store(0, std::sync::atomic::Ordering::Relaxed);
        }
        let n_walls = self.walls.len().max(1);
        update_planes(&mut self.planes, &self.walls);
        let Particles {
            position,
            velocity,
            spin,
            radius,
            inv_mass,
            inv_inertia,
            ..
        } = &mut self.particles;
        let reference = &nl.reference;
        let skin = nl.skin;
        let next =
            drift_next.then(|| DriftSettings::new(&self.settings, skin, reference, n, keep_from));
        let stale = next.is_some_and(|s| s.stale);
        let ctx = Gather {
            walls: &self.walls,
            planes: &self.planes,
            near_walls: &self.near_walls,
            cross_start: &self.layout.cross_start,
            gather_cost: &self.layout.gather_cost,
            contact: &self.contact,
            radius,
            inv_mass,
            inv_inertia,
            half: if kick { 0.5 * dt } else { 0.0 },
            dt,
            n_walls,
            next,
        };
        // the sphere arrays are given to each part of the pass (see `PairPass::with_spheres`)
        let pass = pairs::PairPass {
            base: 0,
            spheres: &[],
            velocity: &[],
            spin: &[],
            mass: &self.mass,
            gravity: self.settings.gravity,
            pairs: &nl.pairs,
            layout: &self.layout,
            params: self.contact.get(PairKind::SphereSphere),
            dt,
        };
        let sums = pairs::PairSums {
            shear: &mut nl.shear,
            cross: &mut self.cross,
            cross_len: &mut self.cross_len,
            force: &mut self.sum_force,
            torque: &mut self.sum_torque,
            masks: &mut self.masks,
        };
        let gather = GatherArrays {
            position,
            records: &mut self.records,
            velocity,
            spin,
            wall_shear: &mut self.wall_shear,
        };
        if self.wall_scratch.len() < threads {
            self.wall_scratch.resize_with(threads, WallScratch::default);
        }
        let clock = std::time::Instant::now();
        let due = if parallel && team::size() == Some(threads) {
            let outcome = fused_pass(
                &pass,
                &ctx,
                sums,
                gather,
                block_cuts,
                &self.slot_cuts,
                &mut self.wall_scratch,
            );
            self.timings.pairs += outcome.pairs_seconds;
            self.timings.handed_over += outcome.handed_over;
            self.timings.stolen += outcome.stolen;
            self.timings.gather += clock.elapsed().as_secs_f64() - outcome.pairs_seconds;
            outcome.rebuild_due
        } else {
            pass.with_spheres(0, gather.records, gather.velocity, gather.spin)
                .run(sums, block_cuts);
            self.timings.pairs += clock.elapsed().as_secs_f64();
            let clock = std::time::Instant::now();
            let cross = pairs::CrossLists {
                from: 0,
                entries: &self.cross,
                len: &self.cross_len,
            };
            let due = if !parallel {
                let part = gather.part(0, 0, cross, &mut self.sum_force, &mut self.sum_torque);
                ctx.chunk(part, &mut self.wall_scratch[0])
            } else {
                let cuts = &self.slot_cuts;
                let mut sum_force = split_at_cuts(&mut self.sum_force, cuts, 1);
                let mut sum_torque = split_at_cuts(&mut self.sum_torque, cuts, 1);
                let mut pieces = gather.split(cuts, n_walls);
                let parts: Vec<GatherPart> = cuts[..cuts.len() - 1]
                    .iter()
                    .filter_map(|&first| {
                        let (f, t) = (sum_force.next()?, sum_torque.next()?);
                        Some(pieces.next()?.part(first, first, cross, f, t))
                    })
                    .collect();
                let due = std::sync::atomic::AtomicBool::new(false);
                assert!(
                    self.wall_scratch.len() >= parts.len(),
                    "room for every part"
                );
                let parts: Vec<_> = parts
                    .into_iter()
                    .zip(self.wall_scratch.iter_mut())
                    .collect();
                broadcast_parts(parts, |(part, scratch)| {
                    if ctx.chunk(part, scratch) {
                        due.store(true, std::sync::atomic::Ordering::Relaxed);
                    }
                });
                due.into_inner()
            };
            self.timings.gather += clock.elapsed().as_secs_f64();
            due
        };
        // the completed sums are the new forces; the old forces' room takes the next sums
        std::mem::swap(&mut self.particles.force, &mut self.sum_force);
        std::mem::swap(&mut self.particles.torque, &mut self.sum_torque);
        self.rebuild_due |= due | stale;
        self.drifted = drift_next;
    }

    /// First half of velocity Verlet: v += dt/2 F/m (and the spin likewise), then x += dt v,
    /// leaving in `velocity` (and `spin`) the half-step velocity that the velocity-dependent
    /// forces (dashpots, the tangential spring's increment) use, as LAMMPS's `fix nve/sphere`
    /// does; [`Simulation::compute_forces`] adds the second half kick dt/2 F_new/m.
    ///
    /// The half-step velocity is the midpoint of the step, so the tangential spring's increment
    /// -k_t v_t dt keeps an undamped spring's energy (the predicted end-of-step velocity
    /// v + dt F/m, used before 0.6, acted as a numerical dashpot k_t dt / 2); the dashpots lag by
    /// dt/2, which moves the restitution by about 0.5 % at dt = tau/50 (docs/PHYSICS.md,
    /// "Integration").
    ///
    /// Also decides whether the list must be rebuilt (some sphere moved more than half the skin
    /// or left the keep region): an OR over spheres, so independent of the thread count.
    fn kick_drift(&mut self) {
        let threads = self.team_size();
        let keep_from = self.keep_from();
        let p = &mut self.particles;
        let reference = &self.neighbors.reference;
        let skin = self.neighbors.skin;
        let next = DriftSettings::new(&self.settings, skin, reference, p.len(), keep_from);
        self.rebuild_due |= next.stale;
        let ctx = Drift {
            next,
            force: &p.force,
            torque: &p.torque,
            radius: &p.radius,
            inv_mass: &p.inv_mass,
            inv_inertia: &p.inv_inertia,
        };
        // every record is written below: a run starts here, so changes made to the particles
        // between runs reach the records
        let records = &mut self.records;
        records.resize(p.len());
        let due = if threads == 1 {
            ctx.chunk(0, &mut p.position, records, &mut p.velocity, &mut p.spin)
        } else {
            // the slot ranges of the last force pass, so each thread keeps its spheres
            let n = p.len();
            let even: Vec<usize>;
            let mut cuts: &[usize] = &self.slot_cuts;
            if cuts.len() != threads + 1 || cuts.last() != Some(&n) {
                even = (0..=threads).map(|t| t * n / threads).collect();
                cuts = &even;
            }
            let due = std::sync::atomic::AtomicBool::new(false);
            let parts: Vec<_> = split_at_cuts(&mut p.position, cuts, 1)
                .zip(split_at_cuts(records, cuts, 1))
                .zip(split_at_cuts(&mut p.velocity, cuts, 1))
                .zip(split_at_cuts(&mut p.spin, cuts, 1))
                .zip(cuts.iter())
                .collect();
            broadcast_parts(parts, |((((x, r), v), w), &first)| {
                if ctx.chunk(first, x, r, v, w) {
                    due.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            });
            due.into_inner()
        };
        self.rebuild_due |= due;
    }

    /// Kinetic plus gravitational potential energy of the sphere in `slot` (J).
    fn sphere_energy(&self, slot: usize) -> f64 {
        let p = &self.particles;
        let m = 1.0 / p.inv_mass[slot];
        0.5 * (m * dot(p.velocity[slot], p.velocity[slot])
            + dot(p.spin[slot], p.spin[slot]) / p.inv_inertia[slot])
            - m * dot(self.settings.gravity, p.position[slot])
    }

    /// Kinetic plus gravitational potential energy (J), potential relative to the origin.
    pub fn mechanical_energy(&self) -> f64 {
        let p = &self.particles;
        let potential: f64 = (0..p.len())
            .map(|k| -dot(self.settings.gravity, p.position[k]) / p.inv_mass[k])
            .sum();
        p.kinetic_energy() + potential
    }

    fn energy_bound(&self) -> f64 {
        // Contacts only dissipate; the stored elastic energy at the start is at most the work
        // gravity did compressing the packing. Allow a margin of the energy of lifting all mass
        // by one diameter.
        let p = &self.particles;
        let mass: f64 = p.inv_mass.iter().map(|m| 1.0 / m).sum();
        let d = 2.0 * p.radius.iter().copied().fold(0.0, f64::max);
        let g = dot(self.settings.gravity, self.settings.gravity).sqrt();
        self.mechanical_energy() + mass * g * d + 1e-12
    }

    /// Elastic energy stored in the normal springs, sum of k_n d_n^2 / 2 (J).
    pub fn elastic_energy(&self) -> f64 {
        let p = &self.particles;
        let k_ss = self.contact.get(PairKind::SphereSphere).normal_stiffness;
        let mut energy = 0.0;
        for pr in &self.neighbors.pairs {
            let (i, j) = (pr.i as usize, pr.j as usize);
            let d = sub(p.position[j], p.position[i]);
            let overlap = p.radius[i] + p.radius[j] - dot(d, d).sqrt();
            if overlap > 0.0 {
                energy += 0.5 * k_ss * overlap * overlap;
            }
        }
        for (k, &pos) in p.position.iter().enumerate() {
            for w in &self.walls {
                if let Some(c) = wall_contact(w, pos, p.radius[k], [0.0; 3], [0.0; 3]) {
                    energy += 0.5 * self.contact.get(w.kind).normal_stiffness * c.overlap.powi(2);
                }
            }
        }
        energy
    }

    /// Number of touching sphere-sphere pairs.
    pub fn contact_count(&self) -> usize {
        self.neighbors
            .shear
            .iter()
            .zip(&self.neighbors.pairs)
            .filter(|(_, pr)| {
                let (i, j) = (pr.i as usize, pr.j as usize);
                let d = sub(self.particles.position[j], self.particles.position[i]);
                let r = self.particles.radius[i] + self.particles.radius[j];
                dot(d, d) < r * r
            })
            .count()
    }

    /// Largest overlap, sphere-sphere (as a fraction of the smaller diameter) or sphere-wall
    /// (of the diameter), and its sphere; (0, None) where nothing overlaps.
    pub fn max_overlap(&self) -> (f64, Option<usize>) {
        // every overlap exceeds 0: the contacts that cannot are the ones left out
        self.max_overlap_beyond(0.0).unwrap_or((0.0, None))
    }

    /// The largest overlap and its sphere (see [`Simulation::max_overlap`]) where it exceeds
    /// `limit` (a fraction of the diameter), else `None`. Only the contacts that a test
    /// without square roots or divisions cannot rule out are measured (at full size this
    /// made the health check 2.6 times cheaper than measuring every contact).
    pub fn max_overlap_beyond(&self, limit: f64) -> Option<(f64, Option<usize>)> {
        let p = &self.particles;
        // a margin of 1e-9 of the reach keeps every pair whose rounded fraction can exceed
        // `limit` (the rounding errors are about 1e-16 of it); for walls, whose distances are
        // rounded at the scale of the coordinates, 1e-12 of those is added
        let margin = 1e-9;
        let mut worst = (0.0, None);
        for pr in &self.neighbors.pairs {
            let (i, j) = (pr.i as usize, pr.j as usize);
            let (ri, rj) = (p.radius[i], p.radius[j]);
            // fraction > limit needs dist < ri + rj - 2 min(ri, rj) limit
            let reach = ri + rj;
            let bound = reach - 2.0 * ri.min(rj) * limit + margin * reach;
            let d = sub(p.position[j], p.position[i]);
            if bound > 0.0 && dot(d, d) < bound * bound {
                let frac = (reach - dot(d, d).sqrt()) / (2.0 * ri.min(rj));
                if frac > worst.0 {
                    worst = (frac, Some(i));
                }
            }
        }
        for (k, pos) in p.position.iter().enumerate() {
            let r = p.radius[k];
            // the rectangle's nearest point is no nearer than its plane
            let bound = r * (1.0 - 2.0 * limit) + margin * r;
            let scale = |w: &Wall| {
                let far = |x: [f64; 3]| x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                1e-12 * (far(*pos) + far(w.origin) + w.length_u + w.length_v)
            };
            for w in self.walls.iter().filter(|w| w.active) {
                if w.plane_distance(*pos).abs() < bound + scale(w) {
                    let d = sub(*pos, w.closest_point(*pos));
                    let frac = (r - dot(d, d).sqrt()) / (2.0 * r);
                    if frac > worst.0 {
                        worst = (frac, Some(k));
                    }
                }
            }
        }
        (worst.0 > limit).then_some(worst)
    }

    /// Checks for NaN, excessive overlap, spheres through walls and energy growth.
    pub fn check_health(&self) -> Result<()> {
        let p = &self.particles;
        let advice = "reduce the time step (e.g. halve it) or check the contact constants";
        for k in 0..p.len() {
            let finite = p.position[k]
                .iter()
                .chain(&p.velocity[k])
                .chain(&p.spin[k])
                .all(|v| v.is_finite());
            if !finite {
                return Err(self.failure(k, "position or velocity is not finite", advice));
            }
            for w in self.walls.iter().filter(|w| w.active) {
                if w.plane_distance(p.position[k]) < 0.0 && w.covers(p.position[k]) {
                    return Err(self.failure(
                        k,
                        &format!("sphere id {} passed through wall `{}`", p.id[k], w.name),
                        advice,
                    ));
                }
            }
        }
        if let Some((overlap, who)) = self.max_overlap_beyond(self.settings.max_overlap_fraction) {
            return Err(Error::Numerical {
                time: self.time,
                sphere: who.map(|k| p.id[k] as usize),
                what: format!(
                    "overlap of {:.1} % of the diameter exceeds the limit of {:.1} %",
                    100.0 * overlap,
                    100.0 * self.settings.max_overlap_fraction
                ),
                advice: advice.into(),
            });
        }
        if let Some(ceiling) = self.energy_ceiling {
            let energy = self.mechanical_energy() + self.removed_energy;
            let moving_walls = self
                .walls
                .iter()
                .any(|w| w.active && w.velocity != [0.0; 3]);
            if energy > ceiling && !moving_walls {
                return Err(Error::Numerical {
                    time: self.time,
                    sphere: None,
                    what: format!(
                        "kinetic + potential energy {energy:.4e} J grew beyond its initial bound {ceiling:.4e} J without a source"
                    ),
                    advice: advice.into(),
                });
            }
        }
        Ok(())
    }

    fn failure(&self, slot: usize, what: &str, advice: &str) -> Error {
        Error::Numerical {
            time: self.time,
            sphere: Some(self.particles.id[slot] as usize),
            what: what.into(),
            advice: advice.into(),
        }
    }
}

/// Contact of a sphere with an active wall, approached from the wall's front side.
#[inline(always)]
fn wall_contact(
    wall: &Wall,
    position: [f64; 3],
    radius: f64,
    velocity: [f64; 3],
    spin: [f64; 3],
) -> Option<forces::Contact> {
    if !wall.active {
        return None;
    }
    let height = wall.plane_distance(position);
    if height >= radius || height <= 0.0 {
        return None;
    }
    let q = wall.closest_point(position);
    sphere_wall(position, radius, velocity, spin, q, wall.velocity)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planes_follow_the_walls_bit_for_bit() {
        let mut walls = walls::closed_box([0.0; 3], [1.0, 2.0, 3.0]);
        let mut planes = Vec::new();
        update_planes(&mut planes, &walls);
        let check = |planes: &[Plane], walls: &[Wall]| {
            assert_eq!(planes.len(), walls.len());
            for (w, (p, wall)) in planes.iter().zip(walls).enumerate() {
                assert!(p.same_bits(&Plane::of(w, wall)), "plane {w}");
            }
        };
        check(&planes, &walls);
        // a wall that moves, one that stops acting, and a zero whose sign changes
        walls[1].origin[1] = 2.5;
        walls[3].active = false;
        walls[4].origin[0] = -0.0;
        let unchanged = planes[0];
        update_planes(&mut planes, &walls);
        check(&planes, &walls);
        assert!(planes[0].same_bits(&unchanged));
        assert_eq!(planes[3].floor, f64::INFINITY);
        assert_eq!(planes[4].origin[0].to_bits(), (-0.0f64).to_bits());
        // fewer walls: made anew
        walls.pop();
        update_planes(&mut planes, &walls);
        check(&planes, &walls);
    }
}
