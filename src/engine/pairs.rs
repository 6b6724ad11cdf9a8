//! The sphere-sphere pair pass: the contact force of every candidate pair, summed per sphere in
//! an order that does not depend on the number of threads.
//!
//! Slots (in cell order, see [`super::neighbor::spatial_order`]) are cut into blocks of
//! [`BLOCK`] consecutive slots. Block b owns the pairs whose first sphere `i` lies in b and
//! works through them in pair order, adding each pair force to the sums of its own spheres. The
//! force on a second sphere `j` in a later block (a *cross* pair) goes to the block's cross
//! list instead, one entry per touching cross pair in pair order; the gather pass adds the cross
//! lists, block by block and in pair order, to the sums of their spheres after the own blocks'
//! sums. The blocks are the same on any number of threads, and so are the sums, bit for bit.
//!
//! Within a block a branch-free scan finds the touching pairs, 16 candidates (`SCAN`) at a
//! time, and after each such stretch every [`LANES`] touching pairs found are evaluated
//! together (in pair order) by [`kernel`] (the batched contact law, in [`super::forces`] beside
//! the scalar one): the scan's loads then run while the kernel's long chains of dependent
//! arithmetic wait on each other. A 16-bit mask per stretch remembers
//! which of its pairs touched in the last pass, so that the scan finds the contacts that have
//! opened (and forgets their springs) without reading every candidate's spring. The kernel mirrors
//! [`super::forces::sphere_sphere`] and [`super::forces::contact_force`] operation for
//! operation over lane arrays that the compiler maps to SIMD instructions (AVX2 where the CPU
//! has it, chosen at run time; the same IEEE operations either way, so results do not depend
//! on the CPU).

use super::forces::{holds_spring, kernel, Batch};
#[cfg(target_arch = "x86_64")]
use super::lanes::Avx;
use super::lanes::{Lanes, Portable, LANES, V3};
use super::neighbor::Pair;
use super::state::{add, dot, sub};
use crate::contact::PairParams;
use std::ops::Range;
use std::sync::atomic::{AtomicU32, Ordering};

/// Slots per block. Fixed, so that the summation order is the same on any thread count
/// (why 256: benches/PERFORMANCE.md, "Measurements behind the constants").
pub const BLOCK: usize = 256;

/// Room of the ring of touching pairs found by the scan and not yet evaluated.
const HITS: usize = 256;

/// Candidate pairs scanned between two kernel batches: the scan's loads then run in the
/// shadow of the kernel's long chains of dependent arithmetic.
const SCAN: usize = 16;
// a stretch's touch mask is a u16
const _: () = assert!(SCAN <= 16);

/// How far a block has filled its cross lists: entries for spheres before `part_end` (the
/// end of the block's part of the slots, see [`Layout::cuts`]) from the front of its room,
/// the others from the back.
struct CrossFill {
    part_end: usize,
    local: usize,
    remote: usize,
}

/// The touching pairs the scan found in a block so far (local pair indices, in pair order):
/// `count` of them, the last ones in the ring `hits`.
struct Found {
    /// The ring, and room for [`LANES`] more that [`Lanes::push_hits`] may write past its
    /// end (copied to its front when they count).
    hits: [u32; HITS + LANES],
    count: usize,
}

/// The force and torque a touching cross pair exerts on its second sphere.
#[derive(Debug, Clone, Copy, Default)]
pub struct Cross {
    /// Slot of the second sphere.
    pub sphere: u32,
    /// Force on sphere `j` (N).
    pub force: [f64; 3],
    /// Torque on sphere `j` (N m).
    pub torque: [f64; 3],
}

/// Where each block's pairs and room for its cross lists are; derived from the pair list at
/// every rebuild.
#[derive(Debug, Default)]
pub struct Layout {
    /// The pair-list rebuild count and sizes this layout was made for.
    made_for: Option<(u64, usize, usize)>,
    /// Block b's pairs are `pairs[pair_start[b]..pair_start[b + 1]]`.
    pair_start: Vec<u32>,
    /// Block b's touch masks (one per stretch of [`SCAN`] candidates) are
    /// `masks[mask_start[b]..mask_start[b + 1]]`.
    mask_start: Vec<u32>,
    /// Entry b: one more than the largest second sphere of the pairs of blocks before b (0
    /// for none), see [`Layout::reach_before`].
    reach: Vec<u32>,
    /// Block b's cross lists have room `cross_start[b]..cross_start[b + 1]` (one entry per
    /// candidate cross pair; see [`PairSums::cross_len`] for how the touching ones fill it).
    pub cross_start: Vec<u32>,
    /// Work of each block in the last pair pass (candidates + 4 x touching pairs), for
    /// [`Layout::cuts`].
    cost: Vec<AtomicU32>,
    /// Work of each block's spheres in the last gather pass (spheres + 4 x wall contacts).
    pub gather_cost: Vec<AtomicU32>,
}

/// Block boundaries cutting `blocks` blocks of work `cost(b)` into `parts` runs of about equal
/// work, into `cuts`.
fn balanced_cuts(cost: impl Fn(usize) -> f64, blocks: usize, parts: usize, cuts: &mut Vec<usize>) {
    let total: f64 = (0..blocks).map(&cost).sum();
    cuts.clear();
    cuts.push(0);
    let mut sum = 0.0;
    for b in 0..blocks {
        let c = cost(b);
        let t = cuts.len();
        if t < parts && sum + 0.5 * c > total * t as f64 / parts as f64 {
            cuts.push(b);
        }
        sum += c;
    }
    while cuts.len() < parts {
        cuts.push(blocks);
    }
    cuts.push(blocks);
}

/// A copy of atomic counters.
fn copy(v: &[AtomicU32]) -> Vec<AtomicU32> {
    v.iter()
        .map(|c| AtomicU32::new(c.load(Ordering::Relaxed)))
        .collect()
}

impl Clone for Layout {
    fn clone(&self) -> Self {
        Layout {
            made_for: self.made_for,
            pair_start: self.pair_start.clone(),
            mask_start: self.mask_start.clone(),
            reach: self.reach.clone(),
            cross_start: self.cross_start.clone(),
            cost: copy(&self.cost),
            gather_cost: copy(&self.gather_cost),
        }
    }
}

impl Layout {
    /// Room of all cross lists (candidate cross pairs).
    pub fn cross_count(&self) -> usize {
        self.cross_start.last().copied().unwrap_or(0) as usize
    }

    #[cfg(test)]
    /// Number of touch masks (see [`PairSums::masks`]).
    pub fn mask_count(&self) -> usize {
        self.mask_start.last().copied().unwrap_or(0) as usize
    }

    /// Number of blocks.
    pub fn blocks(&self) -> usize {
        self.pair_start.len().saturating_sub(1)
    }

    /// One more than the largest second sphere of the pairs of blocks before `b` (0 for
    /// none): the pair pass of those blocks reads sphere data only from their own slots and
    /// the slots below this one, and writes cross-list entries only for spheres below it.
    pub fn reach_before(&self, b: usize) -> usize {
        self.reach.get(b).copied().unwrap_or(0) as usize
    }

    /// One more than the largest sphere slot in the pair list (0 for none; the second sphere
    /// of a pair is its larger slot).
    fn slots_below(&self) -> usize {
        self.reach_before(self.blocks())
    }

    /// The range of pair indices of blocks `blocks`.
    pub fn pair_range(&self, blocks: Range<usize>) -> Range<usize> {
        self.pair_start[blocks.start] as usize..self.pair_start[blocks.end] as usize
    }

    /// The range of touch masks of blocks `blocks`.
    pub fn mask_range(&self, blocks: Range<usize>) -> Range<usize> {
        self.mask_start[blocks.start] as usize..self.mask_start[blocks.end] as usize
    }

    /// The room of the cross lists of blocks `blocks`.
    pub fn cross_range(&self, blocks: Range<usize>) -> Range<usize> {
        self.cross_start[blocks.start] as usize..self.cross_start[blocks.end] as usize
    }

    /// Block boundaries cutting the blocks into `parts` runs of about equal work in the last
    /// pass (`parts + 1` entries from 0 to [`Layout::blocks`]). Only who computes what depends
    /// on this, never a result.
    ///
    /// The work counted is that of the pair pass plus that of the gather pass, and all passes
    /// of a step use the same cuts: each thread then finds the data of its spheres in its own
    /// core's cache, which matters more than a perfect balance of any one pass.
    /// Written into `cuts` (no allocation once it has room).
    pub fn cuts(&self, parts: usize, cuts: &mut Vec<usize>) {
        let blocks = self.blocks();
        if parts <= 1 {
            cuts.clear();
            cuts.extend([0, blocks]);
            return;
        }
        let cost = |b: usize| {
            let work = self.cost[b].load(Ordering::Relaxed);
            (work + self.gather_cost[b].load(Ordering::Relaxed)).max(1) as f64
        };
        balanced_cuts(cost, blocks, parts, cuts);
    }

    /// Re-derives the layout for `pairs` (sorted by (i, j)) of `n` spheres unless it is
    /// already the one for list rebuild `rebuilds`; true if it did. Panics if the pairs are not
    /// in the order of [`super::neighbor::check_pairs`] (a list from `NeighborList::rebuild`
    /// always is; the simulation checks a restored one first).
    pub fn update(&mut self, pairs: &[Pair], n: usize, rebuilds: u64) -> bool {
        let key = (rebuilds, pairs.len(), n);
        if self.made_for == Some(key) {
            return false;
        }
        // what `check_bounds` does not check and the unchecked loads and sums rely on
        if let Err(e) = super::neighbor::check_pairs(pairs, n) {
            panic!("{e}");
        }
        let blocks = n.div_ceil(BLOCK);
        self.pair_start.clear();
        self.cross_start.clear();
        let mut next = 0usize;
        let mut cross = 0u32;
        for b in 0..blocks {
            self.pair_start.push(next as u32);
            self.cross_start.push(cross);
            let hi = ((b + 1) * BLOCK) as u32;
            while next < pairs.len() && pairs[next].i < hi {
                cross += (pairs[next].j >= hi) as u32;
                next += 1;
            }
        }
        self.pair_start.push(next as u32);
        self.cross_start.push(cross);
        self.mask_start.clear();
        let mut m = 0u32;
        for b in 0..blocks {
            self.mask_start.push(m);
            m += ((self.pair_start[b + 1] - self.pair_start[b]) as usize).div_ceil(SCAN) as u32;
        }
        self.mask_start.push(m);
        self.reach.clear();
        let mut reach = 0u32;
        for b in 0..blocks {
            self.reach.push(reach);
            let own = &pairs[self.pair_start[b] as usize..self.pair_start[b + 1] as usize];
            reach = own.iter().fold(reach, |r, p| r.max(p.j + 1));
        }
        self.reach.push(reach);
        self.cost = (0..blocks)
            .map(|b| AtomicU32::new(self.pair_start[b + 1] - self.pair_start[b]))
            .collect();
        if self.gather_cost.len() != blocks {
            self.gather_cost = (0..blocks).map(|_| AtomicU32::new(BLOCK as u32)).collect();
        }
        self.made_for = Some(key);
        true
    }
}

/// Read-only inputs of the pair pass.
pub struct PairPass<'a> {
    /// Slot of the first entry of `spheres`, `velocity` and `spin` (0 when they hold every
    /// sphere; a part of the pass may be given only the slots it reads).
    pub base: usize,
    /// Centres and radii as [x, y, z, r] (m), from slot `base` on: the scan and the batches
    /// load both with one read.
    pub spheres: &'a [[f64; 4]],
    /// Predicted end-of-step velocities (m/s), from slot `base` on.
    pub velocity: &'a [[f64; 3]],
    /// Predicted end-of-step spins (rad/s), from slot `base` on.
    pub spin: &'a [[f64; 3]],
    /// Masses (kg).
    pub mass: &'a [f64],
    /// Gravity (m/s^2); m g starts each sphere's force sum.
    pub gravity: [f64; 3],
    /// Candidate pairs, sorted by (i, j).
    pub pairs: &'a [Pair],
    /// Block layout of `pairs`.
    pub layout: &'a Layout,
    /// Sphere-sphere contact constants.
    pub params: &'a PairParams,
    /// Time step (s).
    pub dt: f64,
}

/// Per-sphere outputs of the pair pass, and the per-pair state it updates.
pub struct PairSums<'a> {
    /// Stored tangential spring of each pair (N); zeroed for pairs not touching.
    pub shear: &'a mut [[f64; 3]],
    /// Cross lists (see the module doc), room [`Layout::cross_start`].
    pub cross: &'a mut [Cross],
    /// Per block, the lengths of its two cross lists: entries for spheres of the block's own
    /// part of the slots (filled from the front of its room), and for those of later parts
    /// (filled from the back).
    pub cross_len: &'a mut [[u32; 2]],
    /// Per sphere: gravity plus the forces of its own block's pairs (N).
    pub force: &'a mut [[f64; 3]],
    /// Per sphere: the torques of its own block's pairs (N m).
    pub torque: &'a mut [[f64; 3]],
    /// Per stretch of `SCAN` (16) candidates, bit k set when its pair k touched in the last pass
    /// (see [`touch_masks`] for the first pass on a list); updated to this pass's.
    pub masks: &'a mut [u16],
}

impl<'a> PairSums<'a> {
    /// Splits off the outputs of blocks `a..b`, where `self` holds those of blocks `a..`.
    fn split_front(self, layout: &Layout, a: usize, b: usize) -> (PairSums<'a>, PairSums<'a>) {
        let pairs = (layout.pair_start[b] - layout.pair_start[a]) as usize;
        let cross = (layout.cross_start[b] - layout.cross_start[a]) as usize;
        let spheres = ((b - a) * BLOCK).min(self.force.len());
        let (shear, shear_rest) = self.shear.split_at_mut(pairs);
        let (cross, cross_rest) = self.cross.split_at_mut(cross);
        let (cross_len, cross_len_rest) = self.cross_len.split_at_mut(b - a);
        let (force, force_rest) = self.force.split_at_mut(spheres);
        let (torque, torque_rest) = self.torque.split_at_mut(spheres);
        let ms = (layout.mask_start[b] - layout.mask_start[a]) as usize;
        let (masks, masks_rest) = self.masks.split_at_mut(ms);
        (
            PairSums {
                shear,
                cross,
                cross_len,
                force,
                torque,
                masks,
            },
            PairSums {
                shear: shear_rest,
                cross: cross_rest,
                cross_len: cross_len_rest,
                force: force_rest,
                torque: torque_rest,
                masks: masks_rest,
            },
        )
    }
}

impl<'a> PairPass<'a> {
    /// Runs all blocks: on the calling thread when `cuts` has a single part, else part t of
    /// `cuts` (see [`Layout::cuts`]) on thread t of the current team, if any (else through
    /// rayon::join).
    pub(crate) fn run(&self, out: PairSums<'_>, cuts: &[usize]) {
        let blocks = self.layout.blocks();
        if blocks == 0 {
            return;
        }
        let simd = simd_available();
        let n = out.force.len();
        self.check_bounds(0..blocks, &out);
        if cuts.len() <= 2 {
            self.run_part(0..blocks, out, n, simd);
            return;
        }
        let mut parts = Vec::with_capacity(cuts.len());
        let mut rest = out;
        for w in cuts.windows(2) {
            let (part, r) = rest.split_front(self.layout, w[0], w[1]);
            rest = r;
            parts.push((w[0]..w[1], part));
        }
        super::broadcast_parts(parts, |(range, out)| {
            let part_end = (range.end * BLOCK).min(n);
            self.run_part(range, out, part_end, simd);
        });
    }

    /// This pass with the centres and radii `spheres` ([x, y, z, r]), velocities `velocity`
    /// and spins `spin` of the slots from `base` on.
    pub fn with_spheres<'b>(
        &self,
        base: usize,
        spheres: &'b [[f64; 4]],
        velocity: &'b [[f64; 3]],
        spin: &'b [[f64; 3]],
    ) -> PairPass<'b>
    where
        'a: 'b,
    {
        PairPass {
            base,
            spheres,
            velocity,
            spin,
            ..*self
        }
    }

    /// Asserts the preconditions of [`scan`] and [`PairPass::flush`] for blocks `blocks`
    /// with outputs `out`: the sphere arrays hold every slot their pairs refer to, and `out`
    /// the blocks' pairs and spheres.
    fn check_bounds(&self, blocks: Range<usize>, out: &PairSums<'_>) {
        let first = blocks.start * BLOCK;
        let slots_below = self.layout.slots_below();
        let own = (blocks.end * BLOCK).min(slots_below);
        let reads = self.layout.reach_before(blocks.end).max(own);
        let given = self.base..self.base + self.spheres.len();
        assert!(
            given.start <= first
                && reads <= given.end
                && self.velocity.len() == given.len()
                && self.spin.len() == given.len(),
            "pairs of blocks {blocks:?} read sphere slots {first}..{reads}, given {given:?}"
        );
        let spheres = own.saturating_sub(first);
        assert!(
            out.shear.len() == self.layout.pair_range(blocks.clone()).len()
                && out.force.len() >= spheres
                && out.torque.len() >= spheres,
            "outputs of blocks {blocks:?} hold {} pairs and {} spheres",
            out.shear.len(),
            out.force.len().min(out.torque.len())
        );
    }

    /// The pairs of blocks `blocks` (a part of the pass, on the calling thread), of the part
    /// of the slots that ends at `part_end`; `out` holds their pairs, cross lists and
    /// spheres. The sphere arrays need to hold only slots `blocks.start * BLOCK` to
    /// [`Layout::reach_before`]`(blocks.end)` (and to the blocks' end).
    pub(crate) fn run_blocks(&self, blocks: Range<usize>, out: PairSums<'_>, part_end: usize) {
        self.check_bounds(blocks.clone(), &out);
        self.run_part(blocks, out, part_end, simd_available());
    }

    /// Blocks `blocks`, one after the other, of the part of the slots that ends at `part_end`.
    fn run_part(&self, blocks: Range<usize>, out: PairSums<'_>, part_end: usize, simd: bool) {
        let mut rest = out;
        // the ring is filled before it is read: made once for all the blocks
        let mut found = Found {
            hits: [0; HITS + LANES],
            count: 0,
        };
        for b in blocks {
            let (one, r) = rest.split_front(self.layout, b, b + 1);
            rest = r;
            found.count = 0;
            if simd {
                // SAFETY: `simd` is true only when the CPU reports AVX2, POPCNT and BMI1.
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    self.block_avx2(b, one, part_end, &mut found)
                }
            } else {
                self.block::<Portable>(b, one, part_end, &mut found);
            }
        }
    }

    /// [`PairPass::block`] with AVX lanes, compiled for AVX2, POPCNT and BMI1.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    unsafe fn block_avx2(&self, b: usize, out: PairSums<'_>, part_end: usize, found: &mut Found) {
        self.block::<Avx>(b, out, part_end, found)
    }

    /// The pairs of block `b`, of the part of the slots ending at `part_end`; `out` holds the
    /// block's pairs, cross lists and spheres.
    #[inline(always)]
    fn block<T: Lanes>(&self, b: usize, mut out: PairSums<'_>, part_end: usize, found: &mut Found) {
        let lo = b * BLOCK;
        let first_pair = self.layout.pair_start[b] as usize;
        let pairs = &self.pairs[first_pair..first_pair + out.shear.len()];
        for (k, f) in out.force.iter_mut().enumerate() {
            *f = gravity_force(self.gravity, self.mass[lo + k]);
        }
        out.torque.fill([0.0; 3]);
        reclaim_remote(out.cross, out.cross_len[0][1] as usize);
        let mut cross = CrossFill {
            part_end,
            local: 0,
            remote: 0,
        };
        // touching pairs evaluated so far
        let mut done = 0;
        for first in (0..pairs.len()).step_by(SCAN) {
            let end = (first + SCAN).min(pairs.len());
            // SAFETY: `check_bounds` checked the pair indices against the sphere arrays.
            unsafe {
                scan::<T>(
                    &pairs[first..end],
                    first as u32,
                    self.base,
                    self.spheres,
                    &mut out.shear[first..end],
                    found,
                    &mut out.masks[first / SCAN],
                )
            };
            while found.count - done >= LANES {
                let at = done % HITS;
                let batch = &found.hits[at..at + LANES];
                // SAFETY: the hits are pairs of the block, their bounds checked by
                // `check_bounds` and their order by `Layout::update`.
                unsafe { self.flush::<T>(batch, lo, pairs, &mut out, &mut cross) };
                done += LANES;
            }
        }
        if done < found.count {
            let at = done % HITS;
            let rest = &found.hits[at..at + found.count - done];
            // SAFETY: as above.
            unsafe { self.flush::<T>(rest, lo, pairs, &mut out, &mut cross) };
        }
        let work = (pairs.len() + 4 * found.count) as u32;
        out.cross_len[0] = [cross.local as u32, cross.remote as u32];
        self.layout.cost[b].store(work, Ordering::Relaxed);
    }

    /// Evaluates the touching pairs `hits` (local pair indices) of the block starting at slot
    /// `lo`, [`LANES`] at a time, and adds their forces in pair order; cross pairs go to the
    /// cross lists that `cross` fills.
    ///
    /// # Safety
    /// Every hit must be below `pairs.len()` and `out.shear.len()`; the pairs' spheres must be
    /// in the slots of the pass's sphere arrays, their first spheres in the block
    /// (`lo..lo + out.force.len()`) and their second ones after their first (`lo <= j`). The
    /// bounds are checked once per pass by [`PairPass::check_bounds`], the order of the pairs
    /// (sorted by first sphere, first below second) once per list by [`Layout::update`]. The
    /// loads and sums are unchecked (the checks cost about 5 % of the pair pass).
    #[inline(always)]
    unsafe fn flush<T: Lanes>(
        &self,
        hits: &[u32],
        lo: usize,
        pairs: &[Pair],
        out: &mut PairSums<'_>,
        cross: &mut CrossFill,
    ) {
        for batch in hits.chunks(LANES) {
            // spare lanes repeat the first contact; their results are dropped
            let k: [usize; LANES] =
                std::array::from_fn(|l| batch[if l < batch.len() { l } else { 0 }] as usize);
            let pair: [Pair; LANES] =
                // SAFETY: within the bounds of this function's contract (see its docs).
                std::array::from_fn(|l| unsafe { *pairs.get_unchecked(k[l]) });
            let i: [usize; LANES] = pair.map(|p| p.i as usize);
            let j: [usize; LANES] = pair.map(|p| p.j as usize);
            let at = |v: &[[f64; 3]], slots: &[usize; LANES]| {
                // SAFETY: within the bounds of this function's contract (see its docs).
                V3::<T>::gather(slots.map(|s| unsafe { *v.get_unchecked(s) }))
            };
            let base = self.base;
            let (wi, wj) = (i.map(|s| s - base), j.map(|s| s - base));
            // SAFETY: within the bounds of this function's contract (see its docs).
            let row = |s: usize| unsafe { self.spheres.as_ptr().add(s - base) };
            // SAFETY: within the bounds of this function's contract (see its docs).
            let [xi, yi, zi, ri] = unsafe { T::gather_rows(i.map(row)) };
            // SAFETY: within the bounds of this function's contract (see its docs).
            let [xj, yj, zj, rj] = unsafe { T::gather_rows(j.map(row)) };
            let input = Batch {
                position_i: V3([xi, yi, zi]),
                position_j: V3([xj, yj, zj]),
                velocity_i: at(self.velocity, &wi),
                velocity_j: at(self.velocity, &wj),
                spin_i: at(self.spin, &wi),
                spin_j: at(self.spin, &wj),
                radius_i: ri,
                radius_j: rj,
                shear: at(out.shear, &k),
            };
            let result = kernel(&input, self.params, self.dt, true);
            let force = result.force.scatter();
            let torque_i = result.torque_i.scatter();
            let torque_j = result.torque_j.scatter();
            let shear = result.shear.scatter();
            let hi = lo + BLOCK;
            let sum = |v: &mut [[f64; 3]], slot: usize, op: fn(_, _) -> _, x: [f64; 3]| {
                // SAFETY: within the bounds of this function's contract (see its docs).
                let s = unsafe { v.get_unchecked_mut(slot) };
                *s = op(*s, x);
            };
            for l in 0..batch.len() {
                let (k, i, j) = (k[l], i[l] - lo, j[l]);
                // SAFETY: within the bounds of this function's contract (see its docs).
                unsafe { *out.shear.get_unchecked_mut(k) = shear[l] };
                sum(out.force, i, add, force[l]);
                sum(out.torque, i, add, torque_i[l]);
                if j < hi {
                    sum(out.force, j - lo, sub, force[l]);
                    sum(out.torque, j - lo, add, torque_j[l]);
                } else {
                    let entry = Cross {
                        sphere: j as u32,
                        force: force[l].map(|x| -x),
                        torque: torque_j[l],
                    };
                    // local entries from the front, remote ones from the back
                    let at = if j < cross.part_end {
                        cross.local += 1;
                        cross.local - 1
                    } else {
                        cross.remote += 1;
                        out.cross.len() - cross.remote
                    };
                    out.cross[at] = entry;
                }
            }
        }
    }
}

/// Entries of a block's remote list written beyond the last pass's count by
/// [`reclaim_remote`] (the list's length changes a little from pass to pass).
const RECLAIM_MARGIN: usize = 4;

/// Takes back to this core the cache lines of the last `last_remote` (plus
/// [`RECLAIM_MARGIN`]) entries of a block's cross-list room `cross`, before the block writes
/// its remote list there again: one store of an entry's own `sphere` field per entry, in a
/// burst, so that the lines' transfers overlap. The next part's member read those entries in
/// the last pass, which took the lines to its core; the block's own stores of whole entries,
/// spread over its pairs, would wait for them about one line at a time (measured:
/// benches/PERFORMANCE.md, "Measurements behind the constants"). No-op for a block without remote
/// entries last pass (every block on one thread, but for one pass after the thread count
/// changes, whose rewrites change nothing). The count is a hint: after a rebuild it is
/// that of the old layout, and it is cut to the room.
fn reclaim_remote(cross: &mut [Cross], last_remote: usize) {
    if last_remote == 0 {
        return;
    }
    let from = cross.len().saturating_sub(last_remote + RECLAIM_MARGIN);
    for entry in &mut cross[from..] {
        // SAFETY: the pointer comes from `&mut entry.sphere` (valid, aligned, initialized,
        // and this thread's alone); volatile, so that the store of the value just read is
        // not dropped.
        unsafe {
            let sphere = std::ptr::addr_of_mut!(entry.sphere);
            std::ptr::write_volatile(sphere, std::ptr::read_volatile(sphere));
        }
    }
}

/// Scans candidate pairs `pairs` (local indices from `first`, at most [`SCAN`]): adds the
/// touching ones, in order, to `found` (every candidate is written at the ring's next free
/// place, which only a touching one keeps); zeroes the spring of each pair that touched in
/// the last pass (bit set in `mask`) and no longer does, and sets `mask` to this pass's.
///
/// `spheres` holds the centres and radii ([x, y, z, r]) from slot `base` on.
///
/// # Safety
/// Every sphere index of `pairs` must be in `base..base + spheres.len()` (checked once per
/// pass by [`PairPass::check_bounds`]): the loop reads them unchecked.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn scan<T: Lanes>(
    pairs: &[Pair],
    first: u32,
    base: usize,
    spheres: &[[f64; 4]],
    shear: &mut [[f64; 3]],
    found: &mut Found,
    mask: &mut u16,
) {
    let Found { hits, count } = found;
    let shear = &mut shear[..pairs.len()];
    // this pass's touching pairs; those that touched in the last and no longer do (rare) are
    // reset after the loop, so that the loop itself stores nothing per pair but its `hits`
    // entry
    let mut now = 0u16;
    let whole = pairs.len() / LANES * LANES;
    for (g, group) in pairs[..whole].chunks_exact(LANES).enumerate() {
        let k0 = g * LANES;
        let i: [usize; LANES] = std::array::from_fn(|l| group[l].i as usize);
        let j: [usize; LANES] = std::array::from_fn(|l| group[l].j as usize);
        // SAFETY: see the function's contract.
        let row = |s: usize| unsafe { spheres.as_ptr().add(s - base) };
        // SAFETY: within the bounds of this function's contract (see its docs).
        let [xi, yi, zi, ri] = unsafe { T::gather_rows(i.map(row)) };
        // SAFETY: within the bounds of this function's contract (see its docs).
        let [xj, yj, zj, rj] = unsafe { T::gather_rows(j.map(row)) };
        let d = V3([xj - xi, yj - yi, zj - zi]);
        let reach = ri + rj;
        // d . d < reach^2, lane by lane (false for NaN)
        let bits = T::gt_bits(reach * reach, d.dot(d));
        let at = *count & (HITS - 1);
        // SAFETY: `hits` has room for LANES values from `at` < HITS on.
        let pushed = unsafe { T::push_hits(bits, first + k0 as u32, hits.as_mut_ptr().add(at)) };
        if at + pushed > HITS {
            // the ring goes on at its front
            hits.copy_within(HITS..at + pushed, 0);
        }
        *count += pushed;
        now |= (bits as u16) << k0;
    }
    for (k, pair) in pairs.iter().enumerate().skip(whole) {
        let (i, j) = (pair.i as usize, pair.j as usize);
        debug_assert!(i >= base && j >= base && j - base < spheres.len());
        // SAFETY: see the function's contract.
        let ([xi @ .., ri], [xj @ .., rj]) = unsafe {
            (
                *spheres.get_unchecked(i - base),
                *spheres.get_unchecked(j - base),
            )
        };
        let d = sub(xj, xi);
        let reach = ri + rj;
        let touching = dot(d, d) < reach * reach;
        hits[*count & (HITS - 1)] = first + k as u32;
        *count += touching as usize;
        now |= (touching as u16) << k;
    }
    // a contact that has opened forgets its spring (+0 in every component)
    let mut opened = *mask & !now & (u16::MAX >> (16 - pairs.len()));
    *mask = now;
    while opened != 0 {
        let k = opened.trailing_zeros() as usize;
        opened &= opened - 1;
        shear[k] = [0.0; 3];
    }
}

/// The touch masks (see [`PairSums::masks`]) for the first pass on a list: bit k of a stretch
/// set where pair k holds a spring (any bit set, signed zeros included). Only the pair pass
/// writes springs between rebuilds and it leaves one only on a pair it found touching, so from
/// then on the last pass's touching pairs are the ones that may hold a spring: the pass zeroes
/// a spring exactly where it did when it tested every spring.
pub fn touch_masks(layout: &Layout, shear: &[[f64; 3]], masks: &mut Vec<u16>) {
    masks.clear();
    for b in 0..layout.blocks() {
        let (lo, hi) = (
            layout.pair_start[b] as usize,
            layout.pair_start[b + 1] as usize,
        );
        masks.extend(shear[lo..hi].chunks(SCAN).map(|stretch| {
            stretch
                .iter()
                .enumerate()
                .fold(0u16, |m, (k, s)| m | ((holds_spring(s) as u16) << k))
        }));
    }
}

/// The cross lists of blocks `from..from + len.len()`: their entries (`entries[0]` is entry
/// `cross_start[from]`; room per block [`Layout::cross_start`]) and the lengths of their
/// lists (see [`PairSums::cross_len`]).
#[derive(Clone, Copy)]
pub struct CrossLists<'a> {
    /// The first block.
    pub from: usize,
    /// Entries of the blocks' rooms.
    pub entries: &'a [Cross],
    /// Lengths of the blocks' lists.
    pub len: &'a [[u32; 2]],
}

/// Adds the cross lists `cross` (room `cross_start` per block) to the sums `force` (N) and
/// `torque` (N m) of the spheres from slot `first` on, of the part of the slots that starts
/// at `part_first` (a block boundary), block by block and in pair order: the local lists of
/// the part's own blocks and the remote lists (read back to front) of earlier blocks. The
/// parts must be those the pair pass ran with. Blocks that `cross` does not hold are
/// skipped: it must hold those with entries for these spheres.
pub fn add_cross(
    cross: CrossLists<'_>,
    cross_start: &[u32],
    part_first: usize,
    first: usize,
    force: &mut [[f64; 3]],
    torque: &mut [[f64; 3]],
) {
    let end = first + force.len();
    let blocks = end.div_ceil(BLOCK).min(cross.from + cross.len.len());
    let offset = cross_start[cross.from] as usize;
    let mut add_entry = |c: &Cross| {
        let s = (c.sphere as usize).wrapping_sub(first);
        if s < force.len() {
            force[s] = add(force[s], c.force);
            torque[s] = add(torque[s], c.torque);
        }
    };
    for b in cross.from..blocks {
        let [local, remote] = cross.len[b - cross.from].map(|c| c as usize);
        let (start, end) = (
            cross_start[b] as usize - offset,
            cross_start[b + 1] as usize - offset,
        );
        let cross = cross.entries;
        if b * BLOCK >= part_first {
            cross[start..start + local].iter().for_each(&mut add_entry);
        } else {
            cross[end - remote..end]
                .iter()
                .rev()
                .for_each(&mut add_entry);
        }
    }
}

/// Gravity force m g of a sphere (N), with -0.0 components made +0.0 so that every sum starts
/// from the same bits however the mass was computed.
#[inline(always)]
pub fn gravity_force(gravity: [f64; 3], mass: f64) -> [f64; 3] {
    add(super::state::scale(gravity, mass), [0.0; 3])
}

/// True when the engine runs its AVX2 builds (pairs, walls, kick): the CPU has AVX2,
/// POPCNT and BMI1 (every CPU with AVX2 has the other two: bit counts and trailing zeros in
/// one instruction) and the environment does not set `FLUMECAL_SIMD=portable`, which forces
/// the portable lanes everywhere (the same bits; for checking that, and for profiling).
/// Read once per process.
pub(crate) fn simd_available() -> bool {
    static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVAILABLE.get_or_init(|| {
        let portable = std::env::var("FLUMECAL_SIMD").is_ok_and(|v| v == "portable");
        !portable && cpu_has_avx2()
    })
}

/// True when the CPU has AVX2, POPCNT and BMI1.
pub(crate) fn cpu_has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("popcnt")
            && std::is_x86_feature_detected!("bmi1")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests;
