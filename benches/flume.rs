//! The full-size flume: 2937 spheres at 19 degrees, 0.2 s after the gate opens, from the
//! bundled packing `data/packings/a19_s1.csv`, with the default contact law (Mindlin k_t).
//! Prints particle-steps per second and wall seconds per simulated second on one and two
//! threads, and the peak resident memory. `cargo bench --bench flume`
//! (FLUMECAL_BENCH_TEND sets the simulated time). On two threads it also prints the
//! core-to-core round trip of a cache line before and after the run (see `common`), and the
//! time of one projected-area measurement of the whole packing.

use flumecal::flume::Scene;
use flumecal::packing;
use flumecal::simulate::{self, AreaProbe};
use std::path::Path;
use std::time::Instant;

mod common;
use common::{core_round_trips, peak_rss_mb, print_round_trips};

fn main() {
    let t_end: f64 = std::env::var("FLUMECAL_BENCH_TEND")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.2);
    let scene = Scene::default();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/packings/a19_s1.csv");
    let packing = packing::read(&path, &scene).expect("bundled packing");
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let (rate, per_second, area) = pool.install(|| {
            let mut sim = simulate::start(&scene, &packing).unwrap();
            let mut probe = AreaProbe::new(&scene, &sim);
            let trip_before = core_round_trips(threads);
            let start = Instant::now();
            sim.run_until(t_end).unwrap();
            let particle_steps = sim.particle_steps;
            let wall = start.elapsed().as_secs_f64();
            print_round_trips("  ", trip_before, core_round_trips(threads));
            println!(
                "  {threads} thread(s), {}; {} rebuilds",
                sim.timings,
                sim.neighbors().rebuilds
            );
            (
                particle_steps as f64 / wall,
                wall / sim.time,
                probe.sample(&sim).area_ratio,
            )
        });
        println!(
            "flume/full-size-19deg {threads} thread(s): {rate:.3e} particle-steps/s, {per_second:.1} wall s per simulated s, A/A0({t_end} s) = {area:.4}"
        );
    }
    // the projected area of the whole packing (the A(t) probe's work at each sample)
    let settings = flumecal::measure::area::AreaSettings::default();
    let calls = 20;
    let start = Instant::now();
    let mut area = 0.0;
    for _ in 0..calls {
        area += flumecal::measure::area::projected_area(
            &packing.centres,
            &packing.diameters,
            &settings,
        );
    }
    println!(
        "measure/projected-area {} discs: {:.3} ms per call (A = {:.4e} m^2)",
        packing.len(),
        start.elapsed().as_secs_f64() * 1e3 / calls as f64,
        area / calls as f64
    );
    println!(
        "peak resident memory: {:.1} MB",
        peak_rss_mb().unwrap_or(f64::NAN)
    );
}
