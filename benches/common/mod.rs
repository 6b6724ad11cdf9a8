//! Helpers shared by the benches: the peak resident memory, and the time a cache line takes
//! to go from one core to another and back (which decides what two threads of one run gain).

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Peak resident memory of this process so far (MB, VmHWM), where /proc tells it.
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// A counter alone on its cache line (128 bytes: adjacent-line prefetch pairs them).
#[repr(align(128))]
struct Line(AtomicU64);

/// Spins until `line` holds `value`, yielding now and then so that two threads sharing one
/// CPU still finish.
fn wait_for(line: &Line, value: u64) {
    let mut spins = 0u32;
    while line.0.load(Ordering::Acquire) != value {
        spins += 1;
        if spins % 4096 == 0 {
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Round trip of a cache line between two threads (ns): this one writes a counter, the
/// other sees it and answers on a second line, `rounds` times after a first untimed one;
/// the mean. The threads are not pinned: on a machine with more than two CPUs it measures
/// whichever two the scheduler gives them. None where the
/// process may use fewer than two CPUs.
///
/// On a VM this moves with where the host puts the two virtual CPUs: on a Zen 2 host, 75-130
/// ns when they share an L3 cache and 230-470 ns when they do not, changing within seconds.
/// Every step of a two-thread run hands a few hundred lines from one core to the other, so
/// the two-thread speed-up follows it; the benches print it next to their figures.
pub fn core_round_trip_ns(rounds: u64) -> Option<f64> {
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 {
        return None;
    }
    let (ping, pong) = (Line(AtomicU64::new(0)), Line(AtomicU64::new(0)));
    let secs = std::thread::scope(|s| {
        s.spawn(|| {
            for i in 0..=rounds {
                wait_for(&ping, i + 1);
                pong.0.store(i + 1, Ordering::Release);
            }
        });
        // round 0 waits for the other thread to be running; it is not timed
        let mut start = Instant::now();
        for i in 0..=rounds {
            ping.0.store(i + 1, Ordering::Release);
            wait_for(&pong, i + 1);
            if i == 0 {
                start = Instant::now();
            }
        }
        start.elapsed().as_secs_f64()
    });
    Some(secs / rounds as f64 * 1e9)
}

/// [`core_round_trip_ns`] over five windows of 20000 rounds: (median, lowest, highest) in
/// ns, for a run on `threads` threads (None on one thread, which hands nothing over, and
/// where the process may use fewer than two CPUs).
pub fn core_round_trips(threads: usize) -> Option<(f64, f64, f64)> {
    if threads < 2 {
        return None;
    }
    let mut t: Vec<f64> = (0..5)
        .map(|_| core_round_trip_ns(20_000))
        .collect::<Option<_>>()?;
    t.sort_by(f64::total_cmp);
    Some((t[2], t[0], t[4]))
}

/// Prints the round trips measured before and after a run (median and range, see
/// [`core_round_trips`]) after `indent`, and returns them as ` round_trip_ns=BEFORE,AFTER`
/// for a machine-readable line (empty when either was not measured).
pub fn print_round_trips(
    indent: &str,
    before: Option<(f64, f64, f64)>,
    after: Option<(f64, f64, f64)>,
) -> String {
    let (Some(b), Some(a)) = (before, after) else {
        return String::new();
    };
    println!(
        "{indent}core-to-core round trip of a cache line: {:.0} ns before the run ({:.0}-{:.0}), {:.0} ns after ({:.0}-{:.0})",
        b.0, b.1, b.2, a.0, a.1, a.2
    );
    format!(" round_trip_ns={:.0},{:.0}", b.0, a.0)
}
