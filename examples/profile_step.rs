//! Profiling driver: the engine bench's packing (cached as JSON at the path in
//! FLUMECAL_PACKING, default /tmp/flumecal_packing.json), then N steps (arg 1, default 1000).
//! Run under `valgrind --tool=callgrind` for repeatable instruction counts.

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

fn main() {
    let steps: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    let path =
        std::env::var("FLUMECAL_PACKING").unwrap_or_else(|_| "/tmp/flumecal_packing.json".into());
    let mut sim: Simulation = match std::fs::read_to_string(&path) {
        Ok(s) => serde_json::from_str(&s).unwrap(),
        Err(_) => {
            let sim = packing();
            std::fs::write(&path, serde_json::to_string(&sim).unwrap()).unwrap();
            sim
        }
    };
    let wall_contacts = |sim: &Simulation| {
        sim.wall_shear
            .iter()
            .filter(|s| s[0] != 0.0 || s[1] != 0.0 || s[2] != 0.0)
            .count()
    };
    println!(
        "{} walls, {} wall contacts with shear",
        sim.walls.len(),
        wall_contacts(&sim)
    );
    let start = Instant::now();
    sim.run_steps(steps).unwrap();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{} spheres, {} steps in {secs:.3} s: {:.3e} particle-steps/s, {} rebuilds, {} pairs, {} contacts",
        sim.len(),
        steps,
        (sim.len() as u64 * steps) as f64 / secs,
        sim.neighbors.rebuilds,
        sim.neighbors.pairs.len(),
        sim.contact_count()
    );
}
