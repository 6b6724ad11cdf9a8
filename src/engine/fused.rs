//! The fused pass: the pair pass and the gather pass of a step as one pass of a thread team,
//! each member going from its pairs straight on to its spheres (see [`fused_pass`]).

use super::*;
/// What one member of [`fused_pass`] owns alone: the springs and touch masks of its pairs,
/// and its room for wall contacts.
pub(super) struct FusedPart<'s> {
    pub(super) member: usize,
    pub(super) shear: &'s mut [[f64; 3]],
    pub(super) masks: &'s mut [u16],
    /// Room for its wall contacts.
    pub(super) scratch: &'s mut WallScratch,
}

/// The gather pass's arrays, shared by the members of [`fused_pass`] (see [`GatherArrays`]
/// and [`GatherPart`]).
pub(super) struct SharedGather<'s> {
    pub(super) position: team::Shared<'s, [f64; 3]>,
    pub(super) records: team::Shared<'s, [f64; 4]>,
    pub(super) velocity: team::Shared<'s, [f64; 3]>,
    pub(super) spin: team::Shared<'s, [f64; 3]>,
    pub(super) wall_shear: team::Shared<'s, [f64; 3]>,
    pub(super) sum_force: team::Shared<'s, [f64; 3]>,
    pub(super) sum_torque: team::Shared<'s, [f64; 3]>,
    pub(super) n_walls: usize,
}

impl SharedGather<'_> {
    /// The gather's work on slots `slots`, of the part of the pair pass starting at
    /// `part_first`, with cross lists `cross` (see [`GatherArrays::part`]).
    ///
    /// # Safety
    /// No other thread may read or write these slots of any of the arrays while the part
    /// lives.
    pub(super) unsafe fn part<'p>(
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
/// (The sizes: benches/PERFORMANCE.md, "Measurements behind the constants".)
pub(super) const OWN_CHUNK: usize = 128;
/// Slots at the end of a member's own gather that another member may take (the owner claims
/// the rest at once, then what is left of these in one more claim). Every chunk costs some work
/// of its own (its wall contacts are evaluated in their own batches), and a slot gathered by
/// another member costs both cores cache misses, in this step and in the next one's pairs.
/// A small tail keeps some slack for a member held back (measured: benches/PERFORMANCE.md,
/// "Measurements behind the constants").
pub(super) const STEAL_TAIL: usize = 64;
/// Slots per chunk that a member of [`fused_pass`] takes of another member's gather.
pub(super) const STOLEN_CHUNK: usize = 32;

/// For tests: the member of every fused pass that waits 200 us before it gathers its own
/// spheres, so that the others take its chunks (`usize::MAX`, the default: none). It changes
/// only who computes what, never a result.
#[doc(hidden)]
pub static HOLD_BACK_MEMBER: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(usize::MAX);

/// What one [`fused_pass`] reports besides its results in the arrays.
#[derive(Debug, Clone, Copy)]
pub(super) struct FusedOutcome {
    /// True if the next step's drift (done in the pass) made a rebuild due.
    pub(super) rebuild_due: bool,
    /// Seconds member 0 spent on its pairs (s).
    pub(super) pairs_seconds: f64,
    /// Slots gathered after waiting for an earlier member's pairs.
    pub(super) handed_over: u64,
    /// Slots gathered by another member than their owner.
    pub(super) stolen: u64,
}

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
pub(super) fn fused_pass(
    pass: &pairs::PairPass<'_>,
    ctx: &Gather<'_>,
    sums: pairs::PairSums<'_>,
    gather: GatherArrays<'_>,
    block_cuts: &[usize],
    slot_cuts: &[usize],
    scratch: &mut [WallScratch],
) -> FusedOutcome {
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
    FusedOutcome {
        rebuild_due: due.into_inner(),
        pairs_seconds: f64::from_bits(pairs_seconds.into_inner()),
        handed_over: handed_over.into_inner(),
        stolen: stolen.into_inner(),
    }
}
