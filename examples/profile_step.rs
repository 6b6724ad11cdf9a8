//! Profiling driver: the full-size flume from the bundled packing `data/packings/a19_s1.csv`
//! at 19 degrees (or argument 2: 24 or 29, from `a24_s101.csv`, `a29_s101.csv`), then N steps
//! (argument 1, default 1000) on the current rayon pool.
//! Prints the time per pass, the speed, the kernel (`avx2`, or `portable` without AVX2 or
//! with `FLUMECAL_SIMD=portable`) and a digest of the final state (equal digests, equal
//! states: for checking that a change leaves results bit for bit the same).
//! For repeatable instruction counts:
//! `RAYON_NUM_THREADS=1 valgrind --tool=callgrind target/release/examples/profile_step 500`.

use flumecal::flume::Scene;
use flumecal::{packing, simulate};
use std::path::Path;
use std::time::Instant;

fn main() {
    let steps: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    // argument 2: the angle (19 by default: packing a19_s1; 24 or 29: a24_s101, a29_s101)
    let angle: u32 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(19);
    let scene = Scene {
        angle: angle as f64,
        ..Scene::default()
    };
    let name = match angle {
        19 => "a19_s1.csv".to_string(),
        a => format!("a{a}_s101.csv"),
    };
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/packings")
        .join(name);
    let packing = packing::read(&path, &scene).expect("bundled packing");
    let mut sim = simulate::start(&scene, &packing).expect("scene");
    let before = sim.timings;
    let start = Instant::now();
    sim.run_steps(steps).expect("run");
    let wall = start.elapsed().as_secs_f64();
    let times = sim.timings.since(&before);
    println!("{times}");
    if times.handed_over > 0 {
        println!(
            "slots per step: {:.0} gathered after a hand-over, {:.0} by another thread",
            times.handed_over as f64 / steps as f64,
            times.stolen as f64 / steps as f64
        );
    }
    println!(
        "{steps} steps of {} spheres in {wall:.2} s: {:.3e} particle-steps/s; at the end {} candidate pairs, {} touching, {} rebuilds",
        sim.len(),
        (steps * sim.len() as u64) as f64 / wall,
        sim.neighbors().pairs.len(),
        sim.contact_count(),
        sim.neighbors().rebuilds,
    );
    // FNV-1a over the bits of every centre and velocity: equal digests, equal states
    let mut digest = 0xcbf2_9ce4_8422_2325u64;
    let p = &sim.particles;
    for v in p.position.iter().chain(&p.velocity).flatten() {
        digest = (digest ^ v.to_bits()).wrapping_mul(0x100_0000_01b3);
    }
    println!("kernel: {}", flumecal::engine::kernel_bench::kernel_name());
    println!("state digest {digest:016x}");
}
