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

pub mod forces;
pub mod kernel_bench;
pub(crate) mod lanes;
pub mod neighbor;
pub(crate) mod pairs;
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

/// Smallest scene that [`Simulation::run_steps`] runs with a [`team`] of threads: four
/// blocks of the pair pass.
pub const TEAM_MIN_SPHERES: usize = 4 * pairs::BLOCK;

/// Settings of the integrator and the safety checks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EngineSettings {
    /// Time step (s).
    pub time_step: f64,
    /// Gravity vector (m/s^2).
    pub gravity: [f64; 3],
    /// Verlet skin as a fraction of the largest diameter (-). The default 0.05 was chosen by
    /// timing the full flume (benches/PERFORMANCE.md, sixth session): against 0.1 it has a
    /// sixth fewer candidate pairs and twice the rebuilds, and runs 1.5-3.5 % faster at 19
    /// and 29 degrees, early and late in the avalanche; 0.03-0.04 were no faster.
    pub skin_fraction: f64,
    /// Spheres whose centre leaves this box [min, max] (m) are removed; `None` keeps all.
    pub keep_region: Option<[[f64; 3]; 2]>,
    /// Largest overlap allowed, as a fraction of the diameter, before the run is stopped (-).
    pub max_overlap_fraction: f64,
    /// Steps between health checks (NaN, overlap, escaped spheres, energy).
    pub check_every: u64,
}

impl Default for EngineSettings {
    fn default() -> Self {
        EngineSettings {
            time_step: 2e-6,
            gravity: [0.0, -9.81, 0.0],
            skin_fraction: 0.05,
            keep_region: None,
            max_overlap_fraction: 0.05,
            check_every: 200,
        }
    }
}

/// Wall-clock seconds spent in each pass of the step loop since the simulation was made (or
/// restored), for profiling; not part of the state.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PassTimes {
    /// Half kick and drift, where a step does it on its own (s; within `run_steps` and
    /// `run_until` it is mostly done in the gather pass and counted there).
    pub drift: f64,
    /// Neighbour-list rebuilds, removal and spatial sort (s).
    pub rebuild: f64,
    /// Sphere-sphere pair pass (s).
    pub pairs: f64,
    /// Cross lists, walls, second half kick and the next step's drift where fused (s).
    pub gather: f64,
    /// Sphere slots that a thread gathered only after waiting for the earlier threads' pairs,
    /// which reach into them (summed over passes; see `fused_pass`).
    pub handed_over: u64,
    /// Sphere slots that a thread gathered for another that had not got to them yet (summed
    /// over passes; see `fused_pass`).
    pub stolen: u64,
}

impl PassTimes {
    /// The time spent since `earlier` was read.
    pub fn since(&self, earlier: &PassTimes) -> PassTimes {
        PassTimes {
            drift: self.drift - earlier.drift,
            rebuild: self.rebuild - earlier.rebuild,
            pairs: self.pairs - earlier.pairs,
            gather: self.gather - earlier.gather,
            handed_over: self.handed_over - earlier.handed_over,
            stolen: self.stolen - earlier.stolen,
        }
    }
}

impl std::fmt::Display for PassTimes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "seconds per pass: drift {:.2}, rebuild {:.2}, pairs {:.2}, gather {:.2}",
            self.drift, self.rebuild, self.pairs, self.gather
        )
    }
}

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
            let (due, pairs_seconds, handed_over, stolen) = fused_pass(
                &pass,
                &ctx,
                sums,
                gather,
                block_cuts,
                &self.slot_cuts,
                &mut self.wall_scratch,
            );
            self.timings.pairs += pairs_seconds;
            self.timings.handed_over += handed_over;
            self.timings.stolen += stolen;
            self.timings.gather += clock.elapsed().as_secs_f64() - pairs_seconds;
            due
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

/// Runs `work` on each of `parts`, part t on member t of this thread's [`team`] when it leads
/// one of that size (each thread then gets the same part in every pass of a step and finds its
/// spheres' data in its own core's cache); otherwise with rayon::join, the calling thread
/// taking the first part and idle pool threads stealing the others.
pub(crate) fn broadcast_parts<A: Send>(parts: Vec<A>, work: impl Fn(A) + Sync) {
    if team::size() == Some(parts.len()) {
        let slots: Vec<std::sync::Mutex<Option<A>>> = parts
            .into_iter()
            .map(|a| std::sync::Mutex::new(Some(a)))
            .collect();
        team::run(&|t| {
            let part = slots
                .get(t)
                .and_then(|m| m.lock().ok().and_then(|mut a| a.take()));
            if let Some(a) = part {
                work(a);
            }
        });
        return;
    }
    fn split<A: Send>(mut parts: Vec<A>, work: &(impl Fn(A) + Sync)) {
        match parts.len() {
            0 => {}
            1 => work(parts.pop().expect("one part")),
            len => {
                let right = parts.split_off(len / 2);
                rayon::join(|| split(parts, work), || split(right, work));
            }
        }
    }
    split(parts, &work);
}

/// The particle arrays that the gather pass updates (all slots, or those of a part): centres
/// (m), velocities (m/s), spins (rad/s) and wall springs (N, `n_walls` per sphere).
/// The completed pair sums become the new forces and torques.
struct GatherArrays<'s> {
    position: &'s mut [[f64; 3]],
    /// Centres and radii as [x, y, z, r] (see `Simulation::records`), written with the
    /// centres.
    records: &'s mut [[f64; 4]],
    velocity: &'s mut [[f64; 3]],
    spin: &'s mut [[f64; 3]],
    wall_shear: &'s mut [[f64; 3]],
}

impl<'s> GatherArrays<'s> {
    /// The gather's work on these spheres, from slot `first` on, of the part of the pair pass
    /// starting at `part_first`, with cross lists `cross` and pair sums `sum_force`,
    /// `sum_torque`.
    fn part(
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
    fn split(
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

/// What one member of [`fused_pass`] owns alone: the springs and touch masks of its pairs,
/// and its room for wall contacts.
struct FusedPart<'s> {
    member: usize,
    shear: &'s mut [[f64; 3]],
    masks: &'s mut [u16],
    /// Room for its wall contacts.
    scratch: &'s mut WallScratch,
}

/// The gather pass's arrays, shared by the members of [`fused_pass`] (see [`GatherArrays`]
/// and [`GatherPart`]).
struct SharedGather<'s> {
    position: team::Shared<'s, [f64; 3]>,
    records: team::Shared<'s, [f64; 4]>,
    velocity: team::Shared<'s, [f64; 3]>,
    spin: team::Shared<'s, [f64; 3]>,
    wall_shear: team::Shared<'s, [f64; 3]>,
    sum_force: team::Shared<'s, [f64; 3]>,
    sum_torque: team::Shared<'s, [f64; 3]>,
    n_walls: usize,
}

impl SharedGather<'_> {
    /// The gather's work on slots `slots`, of the part of the pair pass starting at
    /// `part_first`, with cross lists `cross` (see [`GatherArrays::part`]).
    ///
    /// # Safety
    /// No other thread may read or write these slots of any of the arrays while the part
    /// lives.
    unsafe fn part<'p>(
        &'p self,
        slots: std::ops::Range<usize>,
        part_first: usize,
        cross: pairs::CrossLists<'p>,
    ) -> GatherPart<'p> {
        let walls = slots.start * self.n_walls..slots.end * self.n_walls;
        // SAFETY: the caller's contract.
        unsafe {
            GatherArrays {
                position: self.position.piece_mut(slots.clone()),
                records: self.records.piece_mut(slots.clone()),
                velocity: self.velocity.piece_mut(slots.clone()),
                spin: self.spin.piece_mut(slots.clone()),
                wall_shear: self.wall_shear.piece_mut(walls),
            }
            .part(
                slots.start,
                part_first,
                cross,
                self.sum_force.piece_mut(slots.clone()),
                self.sum_torque.piece_mut(slots),
            )
        }
    }
}

/// Slots per chunk that a member of [`fused_pass`] claims of its own gather after its first
/// claim (of all but its last [`STEAL_TAIL`] slots, and at least this many); with the tail
/// shorter than a chunk, the second claim takes what the other members left of the tail.
/// Measured on an Intel Skylake-SP VM, 2 threads, 19 degrees, 1000-step segments of each
/// setting interleaved in one run: own chunks of 64 and taken ones of 64 were 2-3 % slower
/// than 128 / 32; 128 / 32, 128 / 16 and 192 / 32 were within noise of each other (all with a
/// first claim of all but the tail).
const OWN_CHUNK: usize = 128;
/// Slots at the end of a member's own gather that another member may take (the owner claims
/// the rest at once, then what is left of these in one more claim). Every chunk costs some work
/// of its own (its wall contacts are evaluated in their own batches), and a slot gathered by
/// another member costs both cores cache misses, in this step and in the next one's pairs.
/// On a Zen 2 VM (2 threads, LAMMPS peer scene, 0.2 s): chunks of 128 throughout took 6.84 /
/// 6.85 s, a tail of 256 6.65 / 6.67 s and no chunks taken at all 6.58 / 6.62 s; in another
/// session, runs alternated three times: tails of 256, 128 and 64 took 6.82, 6.76 and 6.73 s
/// on average, none taken 6.72 s. The small tail keeps some slack for a member held back.
const STEAL_TAIL: usize = 64;
/// Slots per chunk that a member of [`fused_pass`] takes of another member's gather.
const STOLEN_CHUNK: usize = 32;

/// For tests: the member of every fused pass that waits 200 us before it gathers its own
/// spheres, so that the others take its chunks (`usize::MAX`, the default: none). It changes
/// only who computes what, never a result.
#[doc(hidden)]
pub static HOLD_BACK_MEMBER: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(usize::MAX);

/// The pair pass and the gather pass of a step as one pass of the current team, part t of
/// `block_cuts` (slots `slot_cuts[t]..slot_cuts[t + 1]`) on member t; returns whether the
/// drift made a rebuild due, the seconds member 0 spent on its pairs, the number of slots
/// gathered after a wait and the number gathered by another member (see below). Requires a
/// team of `block_cuts.len() - 1` members. The results are those of the two passes run one
/// after the other, bit for bit: every sphere's sums are added in the same order, and which
/// thread gathers a sphere does not change what it computes.
///
/// A member goes from its pairs straight on to its spheres instead of waiting for all pairs
/// to be done, so that a member with more pair work and one with more gather work even out
/// over the step. Only two things of member t depend on the members before it: their pairs
/// read the records (centres and radii), velocities and spins of member t's first slots, below
/// [`pairs::Layout::reach_before`] of its first block, and add cross-list entries to them.
/// Member t therefore gathers its other spheres first, then waits for the earlier members'
/// pairs (a [`team::Handover`]) and gathers those first slots.
///
/// The other spheres' sums are completed first, all at once; then the member gathers them
/// from the front ([`team::Claims`]): all but the last [`STEAL_TAIL`] at once, then what is
/// left of those, while a member that has finished its own work takes chunks of
/// [`STOLEN_CHUNK`] from the back. How fast
/// each part goes varies from step to step (on a shared machine by tens of microseconds), and
/// the cuts between parts can only fall at block boundaries: a member taking the other's last
/// chunks evens that out.
///
/// The sphere arrays, sums and cross lists are lent out piece by piece through
/// [`team::Shared`], each piece only in the phase of the pass that the SAFETY comment at its
/// borrow names.
fn fused_pass(
    pass: &pairs::PairPass<'_>,
    ctx: &Gather<'_>,
    sums: pairs::PairSums<'_>,
    gather: GatherArrays<'_>,
    block_cuts: &[usize],
    slot_cuts: &[usize],
    scratch: &mut [WallScratch],
) -> (bool, f64, u64, u64) {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    let layout = pass.layout;
    let parts = block_cuts.len() - 1;
    assert_eq!(
        team::size(),
        Some(parts),
        "a fused pass needs a team member per part"
    );
    assert!(scratch.len() >= parts, "wall-contact room for every member");
    let n = gather.position.len();
    let n_walls = ctx.n_walls;
    let pairs::PairSums {
        shear,
        cross,
        cross_len,
        force: sum_force,
        torque: sum_torque,
        masks,
    } = sums;
    let parts_of = |range: fn(&pairs::Layout, std::ops::Range<usize>) -> std::ops::Range<usize>| {
        block_cuts
            .windows(2)
            .map(move |w| range(layout, w[0]..w[1]).len())
    };
    let mut own = split_by_lengths(shear, parts_of(pairs::Layout::pair_range))
        .zip(split_by_lengths(masks, parts_of(pairs::Layout::mask_range)))
        .zip(scratch.iter_mut())
        .enumerate()
        .map(|(member, ((shear, masks), scratch))| FusedPart {
            member,
            shear,
            masks,
            scratch,
        })
        .collect::<Vec<_>>();
    own.truncate(parts);
    // slots from `mid` on: no earlier member's pairs read them or add entries to them
    let mid = |t: usize| {
        layout
            .reach_before(block_cuts[t])
            .clamp(slot_cuts[t], slot_cuts[t + 1])
    };
    let claims: Vec<team::Claims> = (0..parts)
        .map(|t| team::Claims::new(mid(t)..slot_cuts[t + 1]))
        .collect();
    let cross = team::Shared::new(cross);
    let cross_len = team::Shared::new(cross_len);
    let arrays = SharedGather {
        position: team::Shared::new(gather.position),
        records: team::Shared::new(gather.records),
        velocity: team::Shared::new(gather.velocity),
        spin: team::Shared::new(gather.spin),
        wall_shear: team::Shared::new(gather.wall_shear),
        sum_force: team::Shared::new(sum_force),
        sum_torque: team::Shared::new(sum_torque),
        n_walls,
    };
    let SharedGather {
        records,
        velocity,
        spin,
        sum_force,
        sum_torque,
        ..
    } = &arrays;
    let pairs_done = team::Handover::new(parts);
    let summed = team::Handover::new(parts);
    let due = AtomicBool::new(false);
    let pairs_seconds = AtomicU64::new(0);
    let handed_over = AtomicU64::new(0);
    let stolen = AtomicU64::new(0);
    // Gathers the unclaimed slots of member `owner`'s later slots (`mid..end`), claimed from
    // the front by the owner (all but the last STEAL_TAIL at once, then OWN_CHUNK at a time)
    // or STOLEN_CHUNK at a time from the back by another member, until none are left, once
    // the owner's sums are complete; returns whether a rebuild is due and the slots gathered.
    let gather_claims = |owner: usize, from_back: bool, scratch: &mut WallScratch| {
        summed.wait_for(owner);
        let (mut due, mut slots_done) = (false, 0);
        loop {
            let claim = if from_back {
                claims[owner].back(STOLEN_CHUNK)
            } else if slots_done == 0 {
                let rest = claims[owner].unclaimed();
                claims[owner].front(rest.saturating_sub(STEAL_TAIL).max(OWN_CHUNK))
            } else {
                claims[owner].front(OWN_CHUNK)
            };
            let Some(slots) = claim else {
                return (due, slots_done);
            };
            slots_done += slots.len();
            // complete sums: no cross lists left to add
            let no_lists = pairs::CrossLists {
                from: 0,
                entries: &[],
                len: &[],
            };
            // SAFETY: the owner's `summed` flag says these sums are complete; the claim gives
            // the slots to this thread alone; and no member's pairs read them any more (the
            // owner's are done, those of earlier members end below `mid`, later members' read
            // only their own slots and beyond).
            let part = unsafe { arrays.part(slots, slot_cuts[owner], no_lists) };
            due |= ctx.chunk(part, scratch);
        }
    };
    broadcast_parts(own, |o| {
        let t = o.member;
        let (b0, b1) = (block_cuts[t], block_cuts[t + 1]);
        let (first, end) = (slot_cuts[t], slot_cuts[t + 1]);
        let clock = std::time::Instant::now();
        // raised when this member's sums are complete, or when its part panics before that
        // (the others then go on, and the pass reports the panic)
        let summed_flag = summed.raise_on_drop(t);
        {
            let _raised = pairs_done.raise_on_drop(t);
            // The slots these pairs read. Later members write those beyond `end` only after
            // this member's flag is raised (they are below their `mid`). Other members write
            // this member's slots only from its `mid` on and after its `summed` flag, and
            // those of later members from their `mid` on (at or beyond `reads`, `reach` being
            // a prefix maximum); this member's gather comes after.
            let reads = first..layout.reach_before(b1).max(end).min(n);
            // SAFETY: as said above, no thread writes `reads` while these pieces live.
            let (x, v, w) = unsafe {
                (
                    records.piece(reads.clone()),
                    velocity.piece(reads.clone()),
                    spin.piece(reads),
                )
            };
            // SAFETY: only this member writes its blocks' cross lists, and its slots' sums
            // until its `summed` flag; later members read the lists after its `pairs_done`
            // flag, and other members touch its sums only after its `summed` flag.
            let out = unsafe {
                pairs::PairSums {
                    shear: o.shear,
                    cross: cross.piece_mut(layout.cross_range(b0..b1)),
                    cross_len: cross_len.piece_mut(b0..b1),
                    force: sum_force.piece_mut(first..end),
                    torque: sum_torque.piece_mut(first..end),
                    masks: o.masks,
                }
            };
            pass.with_spheres(first, x, v, w)
                .run_blocks(b0..b1, out, end);
        }
        if t == 0 {
            pairs_seconds.store(clock.elapsed().as_secs_f64().to_bits(), Ordering::Relaxed);
        }
        let mid = mid(t);
        handed_over.fetch_add((mid - first) as u64, Ordering::Relaxed);
        {
            // SAFETY: this member's cross lists are no longer written (its pairs are done),
            // and the sums of slots `mid..end` are read or written by no other member until
            // this member's `summed` flag is raised.
            unsafe {
                let lists = pairs::CrossLists {
                    from: b0,
                    entries: cross.piece(layout.cross_range(b0..b1)),
                    len: cross_len.piece(b0..b1),
                };
                pairs::add_cross(
                    lists,
                    ctx.cross_start,
                    first,
                    mid,
                    sum_force.piece_mut(mid..end),
                    sum_torque.piece_mut(mid..end),
                );
            }
        }
        drop(summed_flag);
        if HOLD_BACK_MEMBER.load(Ordering::Relaxed) == t {
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
        let scratch = o.scratch;
        let (mut drift_due, _) = gather_claims(t, false, scratch);
        pairs_done.wait_before(t);
        // SAFETY: the earlier members' pairs are done: they no longer read slots
        // `first..mid` nor write their cross lists; no one else writes these slots.
        let border = unsafe {
            let lists = pairs::CrossLists {
                from: 0,
                entries: cross.piece(layout.cross_range(0..b1)),
                len: cross_len.piece(0..b1),
            };
            arrays.part(first..mid, first, lists)
        };
        drift_due |= ctx.chunk(border, scratch);
        // then the other members' last chunks, once their sums are complete (skipping
        // those with none left)
        let mut taken = 0;
        for v in (t + 1..parts).chain(0..t) {
            if !claims[v].is_empty() {
                let (due, slots) = gather_claims(v, true, scratch);
                drift_due |= due;
                taken += slots;
            }
        }
        stolen.fetch_add(taken as u64, Ordering::Relaxed);
        if drift_due {
            due.store(true, Ordering::Relaxed);
        }
    });
    (
        due.into_inner(),
        f64::from_bits(pairs_seconds.into_inner()),
        handed_over.into_inner(),
        stolen.into_inner(),
    )
}

/// Splits `v` into consecutive pieces at the slot boundaries `cuts` (first 0, last v.len()
/// or beyond, scaled by `per_slot` items per slot), one piece per part, without allocating
/// (it runs before every pass on more than one thread).
fn split_at_cuts<'a, T>(
    v: &'a mut [T],
    cuts: &'a [usize],
    per_slot: usize,
) -> impl Iterator<Item = &'a mut [T]> + 'a {
    split_by_lengths(v, cuts.windows(2).map(move |w| (w[1] - w[0]) * per_slot))
}

/// Splits `v` into consecutive pieces of `lengths` (the last ones cut short at the end of
/// `v`), without allocating.
pub(crate) fn split_by_lengths<'a, T>(
    mut v: &'a mut [T],
    lengths: impl Iterator<Item = usize> + 'a,
) -> impl Iterator<Item = &'a mut [T]> + 'a {
    lengths.map(move |len| {
        let len = len.min(v.len());
        let (part, rest) = std::mem::take(&mut v).split_at_mut(len);
        v = rest;
        part
    })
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

/// Step, rebuild threshold and keep region of the kick and drift (see
/// [`Simulation::kick_drift`]).
#[derive(Clone, Copy)]
struct DriftSettings<'a> {
    half: f64,
    dt: f64,
    /// True when the list no longer matches the spheres (a rebuild is due anyway).
    stale: bool,
    /// Centres at the last rebuild, empty when the list is stale.
    reference: &'a [[f64; 3]],
    /// Square of the displacement that makes a rebuild due (m^2).
    limit: f64,
    keep: Option<[[f64; 3]; 2]>,
    /// The first slot tested against `keep` (see [`keep_test_from`]).
    keep_from: usize,
}

/// The first slot whose sphere may leave the keep region `keep` ([min, max], m) before a
/// rebuild is due: every sphere in a slot before it has its centre at the last rebuild
/// (`reference`) more than half the skin `skin` (m), plus 0.1 % for round-off, inside every
/// face, so that leaving the region would first move it more than half the skin, which makes
/// a rebuild due anyway. The drift tests only the slots from here on: the same decisions,
/// without the six comparisons per sphere where none can matter (in the flume only spheres
/// near the outlet are tested, and they come last in cell order).
fn keep_test_from(reference: &[[f64; 3]], keep: [[f64; 3]; 2], skin: f64) -> usize {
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
    fn new(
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
    fn sphere(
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
    fn rebuild_due(&self, slot: usize, x: [f64; 3]) -> bool {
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
struct Drift<'a> {
    next: DriftSettings<'a>,
    force: &'a [[f64; 3]],
    torque: &'a [[f64; 3]],
    radius: &'a [f64],
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
}

impl Drift<'_> {
    /// Kick and drift of the spheres from slot `first` on (centres written to `x` and
    /// `records`); true if a rebuild is due.
    #[inline(always)]
    fn chunk(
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

/// What `near_walls` depends on: a wall's activity, plane, and whether it moves.
#[derive(Debug, Clone, Copy, PartialEq)]
struct WallKey {
    active: bool,
    moving: bool,
    origin: [f64; 3],
    normal: [f64; 3],
}

impl WallKey {
    fn of(w: &Wall) -> Self {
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
struct Plane {
    origin: [f64; 3],
    normal: [f64; 3],
    /// 0 for an active wall, +infinity for an inactive one.
    floor: f64,
    wall: usize,
}

impl Plane {
    /// The plane of wall `w`.
    fn of(w: usize, wall: &Wall) -> Self {
        Plane {
            origin: wall.origin,
            normal: wall.normal,
            floor: if wall.active { 0.0 } else { f64::INFINITY },
            wall: w,
        }
    }

    /// Whether the two planes are the same bit for bit.
    fn same_bits(&self, other: &Plane) -> bool {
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
fn update_planes(planes: &mut Vec<Plane>, walls: &[Wall]) {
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
struct Gather<'a> {
    walls: &'a [Wall],
    planes: &'a [Plane],
    near_walls: &'a [u64],
    /// Room of the cross lists of the pair pass per block (see [`pairs`]).
    cross_start: &'a [u32],
    /// Per block, the work of the last gather, for balancing threads.
    gather_cost: &'a [std::sync::atomic::AtomicU32],
    contact: &'a ContactTable,
    radius: &'a [f64],
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    half: f64,
    dt: f64,
    n_walls: usize,
    /// Set when the pass also does the next step's kick and drift.
    next: Option<DriftSettings<'a>>,
}

/// Sphere-wall contacts collected before a kernel run.
const WALL_HITS: usize = 128;

/// A touching sphere-wall pair of the gather pass: sphere (index in the chunk), wall, the
/// wall's pair kind, and the wall's point nearest the centre (m).
#[derive(Debug, Clone, Copy)]
struct WallHit {
    sphere: u32,
    wall: u32,
    kind: PairKind,
    point: [f64; 3],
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
struct WallScratch {
    hits: [WallHit; WALL_HITS],
    out: [WallOut; WALL_HITS],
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
struct GatherWork {
    first: usize,
    end: usize,
    /// The block being counted, and its wall contacts so far.
    block: usize,
    hits: u32,
}

impl GatherWork {
    /// A wall contact of the sphere in `slot` (slots in increasing order).
    #[inline(always)]
    fn hit(&mut self, gather: &Gather<'_>, slot: usize) {
        while self.block < slot / pairs::BLOCK {
            self.store(gather);
        }
        self.hits += 1;
    }

    /// Stores the count of the current block and moves to the next.
    fn store(&mut self, gather: &Gather<'_>) {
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
    fn finish(mut self, gather: &Gather<'_>) {
        while self.block * pairs::BLOCK < self.end {
            self.store(gather);
        }
    }
}

/// Centres (m), velocities (m/s) and spins (rad/s) of the spheres of a gather chunk.
struct Spheres<'s> {
    position: &'s [[f64; 3]],
    velocity: &'s [[f64; 3]],
    spin: &'s [[f64; 3]],
}

/// Force, torque (on the sphere) and updated spring of a [`WallHit`].
#[derive(Debug, Clone, Copy, Default)]
struct WallOut {
    force: [f64; 3],
    torque: [f64; 3],
    shear: [f64; 3],
}

/// The spheres from slot `first` on that one call of the gather pass updates: their pair sums
/// (gravity plus own-block pair forces, N, and pair torques, N m; see [`pairs`]; completed
/// here into the new force and torque), their last step's force and torque (N, N m; only
/// read), velocity and spin (half-step on entry,
/// end of step on return, or the next step's half-step), centres (moved only by the next
/// step's drift) and wall springs (N, `n_walls` per sphere).
struct GatherPart<'s> {
    first: usize,
    /// First slot of the part of the pair pass these spheres belong to (a block boundary).
    part_first: usize,
    /// The cross lists with entries for these spheres (see [`pairs::add_cross`]).
    cross: pairs::CrossLists<'s>,
    sum_force: &'s mut [[f64; 3]],
    sum_torque: &'s mut [[f64; 3]],
    /// Their particle arrays.
    spheres: GatherArrays<'s>,
}

impl Gather<'_> {
    /// [`Gather::chunk_lanes`] with AVX lanes where the CPU has AVX2, else portable lanes;
    /// the scalar walls when there are more than 64.
    /// Returns true if the next step's drift (if done) made a rebuild due.
    fn chunk(&self, mut part: GatherPart<'_>, scratch: &mut WallScratch) -> bool {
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
    unsafe fn chunk_avx2(&self, part: GatherPart<'_>, scratch: &mut WallScratch) -> bool {
        self.chunk_lanes::<lanes::Avx>(part, scratch)
    }

    /// Pair sums (completed by [`Gather::chunk`]), wall contacts in wall order (evaluated
    /// in batches by [`pairs::kernel`], with the wall as a second body of radius 0 and no
    /// spin: the same operations as [`forces::sphere_wall`]), and the second half kick of the
    /// spheres from slot `first` on.
    #[inline(always)]
    fn chunk_lanes<T: lanes::Lanes>(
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
    fn kick_all<T: lanes::Lanes>(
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
    fn wall_batches<T: lanes::Lanes>(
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
                let input = pairs::Batch {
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
                let result = pairs::kernel(&input, params, self.dt, false);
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
    fn walls_scalar(&self, part: &mut GatherPart<'_>) {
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
    fn add_cross(&self, part: &mut GatherPart<'_>) {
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
    fn wall(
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
