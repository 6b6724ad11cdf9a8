//! A team of threads that stay awake for the length of a run and execute the parts of every
//! pass together.
//!
//! A pass of a step takes tens of microseconds; a rayon worker that has gone to sleep between
//! two passes takes about as long to wake, so with rayon alone the second thread mostly arrives
//! after the first has done all the work. [`with_team`] starts `size - 1` helper threads that
//! spin between passes (yielding after a while), and [`run`] hands part t of a pass to member t
//! and waits for all of them. Which thread computes what never changes a result.
//!
//! Within a pass, members may hand pieces of an array to each other: [`Shared`] lends pieces
//! of a slice, [`Handover`] tells the members waiting on a piece that its writer is done, and
//! [`Claims`] lets a member that has run out of work take chunks of another's.
//!
//! # Soundness
//!
//! Two things here are unsafe, and this is the argument for them (Miri needs a nightly
//! toolchain and loom a build of these atomics behind its own types, neither of which this
//! project's machines have; the tests below run the protocol on real threads instead).
//!
//! - **The task's erased lifetime.** [`run`] stores a pointer to a task that lives only for
//!   the call, with its lifetime erased, where the helpers read it. `run` does not return,
//!   not even by a panic of the leader's own part (caught, then resumed after the wait),
//!   before every helper has counted itself done with the pass (an Acquire load that sees
//!   their Release increments); a helper reads the pointer only after it has seen the pass
//!   begin and calls it only before it counts itself done. So no helper uses the pointer
//!   after the task is gone. A helper's panic is caught in the helper, counted, and re-raised
//!   in the leader after the wait (`a_panicking_helper_fails_its_pass_and_the_team_goes_on`).
//! - **The hand-written `Sync` for the team and for [`Shared`].** The team's one non-`Sync`
//!   field, the task slot, is written by the leader only between passes (after the wait,
//!   before the Release that starts the next) and read by helpers only within a pass: writes
//!   and reads never overlap (`every_member_runs_every_pass_once_with_that_pass_task` runs
//!   many short passes, each with its own task). [`Shared`] hands out what a `&mut [T]` would:
//!   its unsafe methods' contract is that a piece is written by one thread at a time, and the
//!   passes order their borrows by [`Handover`] (Release when a writer is done, Acquire before
//!   a reader starts) and [`Claims`] (each item claimed once,
//!   `claims_from_both_ends_take_every_item_once`). The engine's own tests check the outcome
//!   on top: every result bit-identical on one to four threads and with a member held back
//!   (`tests/engine.rs`).

use std::cell::{Cell, UnsafeCell};
use std::marker::PhantomData;
use std::ops::Range;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};

/// The machine's cores available to this process (1 when unknown).
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `threads` asked for by `setting` (0 = one per core), resolved: more than [`cores`] is an
/// error, since threads on shared cores only wait on each other.
pub fn threads_for(setting: &str, threads: usize) -> crate::error::Result<usize> {
    let cores = cores();
    if threads > cores {
        return Err(crate::error::Error::config(
            setting,
            format!(
                "{threads} threads, but this machine has {cores} cores: use at most {cores} \
                 (0 = one per core)"
            ),
        ));
    }
    Ok(if threads == 0 { cores } else { threads })
}

/// The work of one pass: called once with each member index.
type Task = dyn Fn(usize) + Sync;

/// A task pointer with its lifetime erased; [`run`] keeps the task alive until every member
/// has finished with it.
#[derive(Clone, Copy)]
struct TaskPtr(*const Task);

// SAFETY: the pointee is `Sync`, and `run` does not return before all members are done.
unsafe impl Send for TaskPtr {}

/// State shared by the members of a team.
struct Team {
    /// Number of members, the calling thread included.
    size: usize,
    /// Incremented for every pass (and once more to stop).
    epoch: AtomicUsize,
    /// Helpers finished with the current pass.
    done: AtomicUsize,
    /// The current pass: written by the leader before it advances `epoch`, read by the
    /// helpers once they see it advanced (see `Sync for Team`).
    task: UnsafeCell<Option<TaskPtr>>,
    /// Set when the team is to stop.
    stop: AtomicBool,
    /// Set when a helper's part panicked.
    panicked: AtomicBool,
}

// SAFETY: `task` is the one field that is not `Sync`. The leader writes it only between
// passes: after every helper has counted itself in `done` for the last pass (an Acquire load
// that sees their Release increments) and before it advances `epoch` (Release); a helper
// reads it only after it has seen `epoch` advance (Acquire) and before it counts itself in
// `done`. A write and a read never overlap, and every read sees the last write. (A mutex
// there made each pass start and end with two more cache-line transfers between cores.)
unsafe impl Sync for Team {}

thread_local! {
    /// The team the current thread leads, if any.
    static CURRENT: Cell<*const Team> = const { Cell::new(std::ptr::null()) };
}

/// Spins (then yields) until `cond` holds.
#[inline]
pub(crate) fn wait_until(cond: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !cond() {
        if spins < 1 << 12 {
            std::hint::spin_loop();
            spins += 1;
        } else {
            std::thread::yield_now();
        }
    }
}

/// Runs `body` on this thread with a team of `size` threads (this one and `size - 1` helpers)
/// available to [`run`]. Without effect for `size` < 2 or inside another team.
pub fn with_team<R>(size: usize, body: impl FnOnce() -> R) -> R {
    if size < 2 || !CURRENT.get().is_null() {
        return body();
    }
    let team = Team {
        size,
        epoch: AtomicUsize::new(0),
        done: AtomicUsize::new(0),
        task: UnsafeCell::new(None),
        stop: AtomicBool::new(false),
        panicked: AtomicBool::new(false),
    };
    std::thread::scope(|scope| {
        let mut spawned = 0;
        for index in 1..size {
            let team = &team;
            let helper = std::thread::Builder::new()
                .name(format!("flumecal-team-{index}"))
                .spawn_scoped(scope, move || helper(team, index));
            if helper.is_err() {
                break;
            }
            spawned += 1;
        }
        let result = if spawned == size - 1 {
            CURRENT.set(&team);
            let result = catch_unwind(AssertUnwindSafe(body));
            CURRENT.set(std::ptr::null());
            result
        } else {
            // could not start every helper: run without a team
            catch_unwind(AssertUnwindSafe(body))
        };
        team.stop.store(true, Ordering::Release);
        team.epoch.fetch_add(1, Ordering::Release);
        match result {
            Ok(r) => r,
            Err(panic) => resume_unwind(panic),
        }
    })
}

/// The loop of helper `index`: wait for a pass, do part `index`, report.
fn helper(team: &Team, index: usize) {
    let mut seen = 0;
    loop {
        wait_until(|| team.epoch.load(Ordering::Acquire) != seen);
        seen = team.epoch.load(Ordering::Acquire);
        if team.stop.load(Ordering::Acquire) {
            return;
        }
        // SAFETY: see `Sync for Team`: the leader does not write `task` again until this
        // helper has counted itself in `done`.
        let task = unsafe { *team.task.get() };
        if let Some(task) = task {
            // SAFETY: `run` keeps the task alive until `done` counts this helper.
            let part = catch_unwind(AssertUnwindSafe(|| unsafe { (*task.0)(index) }));
            if part.is_err() {
                team.panicked.store(true, Ordering::Release);
            }
        }
        team.done.fetch_add(1, Ordering::Release);
    }
}

/// Size of the team this thread leads, if any.
pub fn size() -> Option<usize> {
    let team = CURRENT.get();
    // SAFETY: a non-null CURRENT points at the team of the enclosing `with_team`, which
    // outlives this call.
    (!team.is_null()).then(|| unsafe { (*team).size })
}

/// Runs `task(t)` for every member t of this thread's team (t = 0 here) and returns when all
/// have finished; false, without running anything, when this thread leads no team.
pub fn run(task: &(dyn Fn(usize) + Sync)) -> bool {
    let team = CURRENT.get();
    if team.is_null() {
        return false;
    }
    // SAFETY: as in `size`.
    let team = unsafe { &*team };
    // SAFETY: only the lifetime is erased; the pointer is not used after the wait below.
    let erased: *const Task = unsafe { std::mem::transmute(task as *const (dyn Fn(usize) + Sync)) };
    // SAFETY: see `Sync for Team`: every helper counted itself in `done` for the last pass
    // (the wait at the end of the last `run`), and none reads `task` before `epoch` advances.
    unsafe { *team.task.get() = Some(TaskPtr(erased)) };
    team.done.store(0, Ordering::Relaxed);
    team.epoch.fetch_add(1, Ordering::Release);
    // The leader's part runs as the helpers' do, outside the team: a `run` (or
    // `broadcast_parts`) inside it finds no team and does its parts without one, instead of
    // starting a pass that would write `task` while the helpers may still read it.
    CURRENT.set(std::ptr::null());
    let own = catch_unwind(AssertUnwindSafe(|| task(0)));
    CURRENT.set(team);
    wait_until(|| team.done.load(Ordering::Acquire) == team.size - 1);
    // `task` keeps the pointer until the next pass overwrites it; no helper reads it before.
    // The helpers' stores to `panicked` came before their counts in `done`, which the wait
    // above saw; the flag is reset whoever panicked, so that no later pass reports it.
    let helper_panicked = team.panicked.load(Ordering::Relaxed);
    if helper_panicked {
        team.panicked.store(false, Ordering::Relaxed);
    }
    if let Err(panic) = own {
        resume_unwind(panic);
    }
    if helper_panicked {
        panic!("a team thread panicked during a pass");
    }
    true
}

/// A slice that the members of a team share during one pass, each borrowing the pieces it
/// reads or writes. The pass must order the borrows so that no piece is written while another
/// thread borrows any of it (see [`Handover`]); that is the contract of the unsafe methods.
pub struct Shared<'a, T> {
    ptr: *mut T,
    len: usize,
    _borrow: PhantomData<&'a mut [T]>,
}

// SAFETY: `Shared` gives out only what `&mut [T]` would, each piece to one thread at a time
// when written (the contract of `piece_mut`) or to several when read (`piece`).
unsafe impl<T: Send + Sync> Sync for Shared<'_, T> {}
// SAFETY: as above.
unsafe impl<T: Send> Send for Shared<'_, T> {}

impl<'a, T> Shared<'a, T> {
    /// Shares `slice` until this value is dropped.
    pub fn new(slice: &'a mut [T]) -> Self {
        Shared {
            ptr: slice.as_mut_ptr(),
            len: slice.len(),
            _borrow: PhantomData,
        }
    }

    /// The elements `range` to read. Panics if `range` is out of bounds.
    ///
    /// # Safety
    /// No thread may write any element of `range` while the returned slice lives.
    pub unsafe fn piece(&self, range: Range<usize>) -> &[T] {
        assert!(
            range.start <= range.end && range.end <= self.len,
            "piece {range:?} of {}",
            self.len
        );
        // SAFETY: in bounds (checked); not written meanwhile (the contract).
        unsafe { std::slice::from_raw_parts(self.ptr.add(range.start), range.len()) }
    }

    /// The elements `range` to write. Panics if `range` is out of bounds.
    ///
    /// # Safety
    /// No other thread, and no other piece, may read or write any element of `range` while
    /// the returned slice lives.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn piece_mut(&self, range: Range<usize>) -> &mut [T] {
        assert!(
            range.start <= range.end && range.end <= self.len,
            "piece {range:?} of {}",
            self.len
        );
        // SAFETY: in bounds (checked); borrowed by nothing else meanwhile (the contract).
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(range.start), range.len()) }
    }
}

/// A flag per member of a pass: member t raises its flag when it has finished the writes that
/// other members wait for; [`Handover::wait_before`] waits for the flags of all members
/// before t, [`Handover::wait_for`] for one member's. A [`Raised`] guard raises the flag when
/// dropped, also when the member's part panics (the waiting members then go on, and the pass
/// reports the panic).
pub struct Handover {
    done: Vec<AtomicBool>,
}

/// Raises member t's flag of a [`Handover`] when dropped.
pub struct Raised<'h>(&'h AtomicBool);

impl Drop for Raised<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

impl Handover {
    /// Flags for `members` members, all lowered.
    pub fn new(members: usize) -> Self {
        Handover {
            done: (0..members).map(|_| AtomicBool::new(false)).collect(),
        }
    }

    /// A guard that raises member `t`'s flag when dropped.
    pub fn raise_on_drop(&self, t: usize) -> Raised<'_> {
        Raised(&self.done[t])
    }

    /// Waits until the members before `t` have raised their flags; what they wrote before is
    /// then visible to this thread.
    pub fn wait_before(&self, t: usize) {
        for flag in &self.done[..t] {
            wait_until(|| flag.load(Ordering::Acquire));
        }
    }

    /// Waits until member `t` has raised its flag; what it wrote before is then visible to
    /// this thread.
    pub fn wait_for(&self, t: usize) {
        let flag = &self.done[t];
        wait_until(|| flag.load(Ordering::Acquire));
    }
}

/// A range of items that its owner claims from the front, a chunk at a time, while members
/// that have run out of work claim chunks from the back: every item is claimed exactly once,
/// and the two ends meet wherever the work of the step has put them.
pub struct Claims {
    /// The unclaimed items: first (high 32 bits) to end (low 32 bits).
    unclaimed: AtomicU64,
}

impl Claims {
    /// Claims over `range` (none when it is empty or reversed). Panics if its end
    /// is not below 2^32.
    pub fn new(range: Range<usize>) -> Self {
        let end = u32::try_from(range.end).expect("claims over items below 2^32") as u64;
        let start = (range.start as u64).min(end);
        Claims {
            unclaimed: AtomicU64::new((start << 32) | end),
        }
    }

    /// The next `chunk` unclaimed items from the front (fewer if fewer are left); `None`
    /// once all are claimed.
    pub fn front(&self, chunk: usize) -> Option<Range<usize>> {
        self.claim(chunk, true)
    }

    /// The last `chunk` unclaimed items (fewer if fewer are left); `None` once all are
    /// claimed.
    pub fn back(&self, chunk: usize) -> Option<Range<usize>> {
        self.claim(chunk, false)
    }

    /// How many items are unclaimed (or were when this looked).
    pub fn unclaimed(&self) -> usize {
        let now = self.unclaimed.load(Ordering::Relaxed);
        ((now & 0xffff_ffff) as usize).saturating_sub((now >> 32) as usize)
    }

    /// True once every item is claimed (or was when this looked).
    pub fn is_empty(&self) -> bool {
        self.unclaimed() == 0
    }

    fn claim(&self, chunk: usize, front: bool) -> Option<Range<usize>> {
        assert!(chunk > 0, "claims of at least one item");
        let mut now = self.unclaimed.load(Ordering::Relaxed);
        loop {
            let (first, end) = ((now >> 32) as usize, (now & 0xffff_ffff) as usize);
            if first >= end {
                return None;
            }
            let (rest, claimed) = if front {
                let cut = first + chunk.min(end - first);
                (cut..end, first..cut)
            } else {
                let cut = end - chunk.min(end - first);
                (first..cut, cut..end)
            };
            let next = ((rest.start as u64) << 32) | rest.end as u64;
            // one location: its read-modify-writes are totally ordered, so no item is claimed
            // twice; what the claimed items hold is published by the pass's own flags
            match self.unclaimed.compare_exchange_weak(
                now,
                next,
                Ordering::Relaxed,
                Ordering::Relaxed,
            ) {
                Ok(_) => return Some(claimed),
                Err(seen) => now = seen,
            }
        }
    }
}

/// Runs `work` on each of `parts`, part t on member t of this thread's team when it leads
/// one of that size (each thread then gets the same part in every pass of a step and finds its
/// spheres' data in its own core's cache); otherwise with rayon::join, the calling thread
/// taking the first part and idle pool threads stealing the others.
pub(crate) fn broadcast_parts<A: Send>(parts: Vec<A>, work: impl Fn(A) + Sync) {
    if size() == Some(parts.len()) {
        let slots: Vec<std::sync::Mutex<Option<A>>> = parts
            .into_iter()
            .map(|a| std::sync::Mutex::new(Some(a)))
            .collect();
        run(&|t| {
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

/// Splits `v` into consecutive pieces at the slot boundaries `cuts` (first 0, last v.len()
/// or beyond, scaled by `per_slot` items per slot), one piece per part, without allocating
/// (it runs before every pass on more than one thread).
pub(crate) fn split_at_cuts<'a, T>(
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_member_runs_every_pass_once_with_that_pass_task() {
        // many short passes, each with its own task (a closure over the pass number): a
        // helper that ran a stale task, skipped a pass or ran one twice shows in the counts
        for size in [2, 3] {
            with_team(size, || {
                assert_eq!(super::size(), Some(size));
                let runs: Vec<AtomicU64> = (0..size).map(|_| AtomicU64::new(0)).collect();
                for pass in 0..2000u64 {
                    let task = |t: usize| {
                        runs[t].fetch_add(pass + 1, Ordering::Relaxed);
                    };
                    assert!(run(&task));
                    let want = (pass + 1) * (pass + 2) / 2;
                    for (t, r) in runs.iter().enumerate() {
                        assert_eq!(r.load(Ordering::Relaxed), want, "member {t}, pass {pass}");
                    }
                }
            });
        }
        assert!(!run(&|_| ()), "no team outside `with_team`");
    }

    #[test]
    fn inside_a_part_there_is_no_team() {
        // every member's part, the leader's too, sees no team: a nested `run` runs nothing
        // and says so, and the team is there again after the pass
        with_team(2, || {
            let nested = [AtomicBool::new(true), AtomicBool::new(true)];
            assert!(run(&|t| {
                nested[t].store(size().is_some() || run(&|_| ()), Ordering::Relaxed);
            }));
            assert!(
                !nested[0].load(Ordering::Relaxed),
                "the leader's part saw the team"
            );
            assert!(
                !nested[1].load(Ordering::Relaxed),
                "the helper's part saw the team"
            );
            assert_eq!(size(), Some(2));
            assert!(run(&|_| ()));
        });
    }

    #[test]
    fn a_panicking_helper_fails_its_pass_and_the_team_goes_on() {
        with_team(2, || {
            let failed = catch_unwind(AssertUnwindSafe(|| {
                run(&|t| assert!(t != 1, "member 1 fails"));
            }));
            let message = failed.expect_err("the pass reports the helper's panic");
            let text = message.downcast_ref::<&str>().copied().unwrap_or_default();
            assert!(text.contains("a team thread panicked"), "{text}");
            // the next pass runs on both members and reports no stale panic
            let ran = AtomicU64::new(0);
            assert!(run(&|t| {
                ran.fetch_add(1 << (8 * t), Ordering::Relaxed);
            }));
            assert_eq!(ran.into_inner(), 0x101);
            // both members fail: the leader's own panic is the one reported, and the helper's
            // is not carried over to the next pass
            let failed = catch_unwind(AssertUnwindSafe(|| {
                run(&|t| panic!("member {t} fails"));
            }));
            let message = failed.expect_err("the pass reports a panic");
            let text = message
                .downcast_ref::<String>()
                .cloned()
                .unwrap_or_default();
            assert_eq!(text, "member 0 fails");
            assert!(run(&|_| ()), "a clean pass after both failed");
        });
    }

    #[test]
    fn claims_from_both_ends_take_every_item_once() {
        // one owner from the front, two thieves from the back, started together, with chunks
        // that do not divide the range; repeated, since who gets what depends on timing
        let range = 17..10_017;
        for _ in 0..50 {
            let claims = Claims::new(range.clone());
            let start = std::sync::Barrier::new(3);
            let take = |front: bool| {
                start.wait();
                let chunk = if front { 7 } else { 3 };
                std::iter::from_fn(|| {
                    if front {
                        claims.front(chunk)
                    } else {
                        claims.back(chunk)
                    }
                })
                .collect::<Vec<_>>()
            };
            let taken: Vec<Vec<Range<usize>>> = std::thread::scope(|scope| {
                let hands = [true, false, false].map(|front| scope.spawn(move || take(front)));
                hands.map(|h| h.join().expect("no panic")).into()
            });
            let mut seen = vec![0u32; range.end];
            for r in taken.iter().flatten() {
                assert!(!r.is_empty() && r.start >= range.start && r.end <= range.end);
                for k in r.clone() {
                    seen[k] += 1;
                }
            }
            assert!(seen[..range.start].iter().all(|&c| c == 0));
            assert!(
                seen[range.clone()].iter().all(|&c| c == 1),
                "an item claimed twice or never"
            );
            // the owner's chunks follow each other from the front, the thieves' go backwards
            if let Some(r) = taken[0].first() {
                assert_eq!(r.start, range.start);
            }
            assert!(taken[0].windows(2).all(|w| w[0].end == w[1].start));
            for thief in &taken[1..] {
                assert!(thief.windows(2).all(|w| w[1].end <= w[0].start));
            }
            assert!(claims.is_empty());
            assert_eq!(claims.front(1), None);
            assert_eq!(claims.back(1), None);
        }
        let some = Claims::new(5..15);
        assert_eq!(some.unclaimed(), 10);
        assert_eq!(some.front(3), Some(5..8));
        assert_eq!(some.back(4), Some(11..15));
        assert_eq!(some.unclaimed(), 3);
        let empty = Claims::new(5..5);
        assert_eq!(empty.unclaimed(), 0);
        assert!(empty.is_empty());
        assert_eq!(empty.back(1), None);
        assert!(!Claims::new(5..6).is_empty());
    }
}
