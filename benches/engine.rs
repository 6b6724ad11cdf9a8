//! Engine benchmark: about 3000 spheres settled in a box, then tilted by 19 degrees with the
//! downstream wall gone so the packing shears and contacts change. Prints particle-steps per
//! second on one and two threads. Run with `cargo bench --bench engine`.

use flumecal::contact::{ContactModel, ContactTable, Material, PairInput};
use flumecal::engine::walls::closed_box;
use flumecal::engine::{EngineSettings, Particles, Simulation};
use std::time::Instant;

const RADIUS: f64 = 0.008;

fn packing() -> Simulation {
    let (lo, hi) = ([0.0; 3], [0.35, 0.6, 0.15]);
    let mut p = Particles::default();
    let pitch = 2.0 * RADIUS * 1.05;
    let mut k = 0u32;
    'fill: for iy in 0.. {
        for ix in 0..20 {
            for iz in 0..8 {
                if k == 2937 {
                    break 'fill;
                }
                let jitter = ((k as f64 * 0.618_034).fract() - 0.5) * 0.1 * RADIUS;
                let pos = [
                    RADIUS * 1.05 + ix as f64 * pitch + jitter,
                    RADIUS * 1.05 + iy as f64 * pitch,
                    RADIUS * 1.05 + iz as f64 * pitch - jitter,
                ];
                p.push(k, pos, RADIUS, 2540.0);
                k += 1;
            }
        }
    }
    let inputs = [0.3, 0.3, 0.3].map(|f| PairInput {
        restitution: 0.9,
        friction: f,
    });
    let contact = ContactTable::derive(
        &ContactModel::default(),
        &Material::GLASS,
        &Material::ALUMINIUM,
        &Material::GLASS,
        RADIUS,
        inputs,
    );
    let settings = EngineSettings {
        time_step: 2e-6,
        gravity: [0.0, -9.81, 0.0],
        ..Default::default()
    };
    let mut sim = Simulation::new(p, closed_box(lo, hi), contact, settings).unwrap();
    sim.run_until(0.25).unwrap();
    let theta = 19f64.to_radians();
    sim.settings.gravity = [9.81 * theta.sin(), -9.81 * theta.cos(), 0.0];
    sim.walls.retain(|w| w.name != "x_max");
    sim
}

fn time(sim: &Simulation, threads: usize, steps: u64) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut s = sim.clone();
        s.run_steps(200).unwrap();
        let start = Instant::now();
        let before = s.timings;
        s.run_steps(steps).unwrap();
        let rate = (s.len() as u64 * steps) as f64 / start.elapsed().as_secs_f64();
        println!("  {threads} thread(s), {}", s.timings.since(&before));
        rate
    })
}

fn main() {
    let steps: u64 = std::env::var("FLUMECAL_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000);
    let t = Instant::now();
    let sim = packing();
    println!(
        "packing: {} spheres settled for 0.25 s in {:.1} s, {} contacts",
        sim.len(),
        t.elapsed().as_secs_f64(),
        sim.contact_count()
    );
    let one = time(&sim, 1, steps);
    let two = time(&sim, 2, steps);
    println!("engine/dense-shear  1 thread : {one:.3e} particle-steps/s");
    println!(
        "engine/dense-shear  2 threads: {two:.3e} particle-steps/s  (x{:.2})",
        two / one
    );
}
