//! A team of threads that stay awake for the length of a run and execute the parts of every
//! pass together.
//!
//! A pass of a step takes tens of microseconds; a rayon worker that has gone to sleep between
//! two passes takes about as long to wake, so with rayon alone the second thread mostly arrives
//! after the first has done all the work. [`with_team`] starts `size - 1` helper threads that
//! spin between passes (yielding after a while), and [`run`] hands part t of a pass to member t
//! and waits for all of them. Which thread computes what never changes a result.

use std::cell::Cell;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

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
    /// The current pass.
    task: Mutex<Option<TaskPtr>>,
    /// Set when the team is to stop.
    stop: AtomicBool,
    /// Set when a helper's part panicked.
    panicked: AtomicBool,
}

thread_local! {
    /// The team the current thread leads, if any.
    static CURRENT: Cell<*const Team> = const { Cell::new(std::ptr::null()) };
}

/// Spins (then yields) until `cond` holds.
#[inline]
fn wait_until(cond: impl Fn() -> bool) {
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
        task: Mutex::new(None),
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
        let task = team.task.lock().map(|t| *t).unwrap_or(None);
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
    if let Ok(mut slot) = team.task.lock() {
        *slot = Some(TaskPtr(erased));
    }
    team.done.store(0, Ordering::Relaxed);
    team.epoch.fetch_add(1, Ordering::Release);
    let own = catch_unwind(AssertUnwindSafe(|| task(0)));
    wait_until(|| team.done.load(Ordering::Acquire) == team.size - 1);
    if let Ok(mut slot) = team.task.lock() {
        *slot = None;
    }
    if let Err(panic) = own {
        resume_unwind(panic);
    }
    if team.panicked.swap(false, Ordering::AcqRel) {
        panic!("a team thread panicked during a pass");
    }
    true
}
