//! The LAMMPS peer's avalanche scene (benches/lammps-peer, a copy of its inputs:
//! `in.avalanche` + `in.model`) run in flumecal's engine with the peer's contact constants,
//! for a side-by-side timing.
//!
//! Frames: LAMMPS x downstream, y across, z up; ours x downstream, y normal to the base (LAMMPS
//! z), z across (LAMMPS y). Swapping two axes is a reflection, so spins (pseudovectors) also
//! change sign.
//!
//! Env: FLUMECAL_LAMMPS_DIR (folder with settled.data; default benches/lammps-peer),
//! FLUMECAL_LAMMPS_TEND (simulated seconds, default 0.2), FLUMECAL_THREADS (rayon threads,
//! default 1), FLUMECAL_LAMMPS_SKIN (Verlet skin as a fraction of D; default our
//! engine's, 0.05; the peer's input uses 0.1, `neighbor 0.0016 bin`), FLUMECAL_INTERLEAVE (a
//! thread count T: run the scene on one thread and on T side by side in one process, in turns
//! of 1000 steps, and print both rates and their ratio instead), FLUMECAL_LAMMPS_XGT (tangential
//! dashpot as a fraction of the normal one, LAMMPS's `xgt`; default the input's 0.5),
//! FLUMECAL_LAMMPS_PERTURB (moves every sphere of the packing by a random displacement of up
//! to this many metres in each axis, seeded by FLUMECAL_LAMMPS_SEED, default 1; default 0: the
//! packing as read), for the chaos spread that `benches/lammps_fidelity.sh` puts beside the
//! difference between the codes. On more than one thread it
//! also prints the core-to-core round trip of a cache line before and after the run (see
//! `common`). Run with `cargo bench --bench lammps`.

use flumecal::contact::{
    damping_ratio, oscillator_contact_time, ContactTable, PairKind, PairParams, PerKind,
};
use flumecal::engine::{EngineSettings, Particles, Simulation, Wall};
use nalgebra::Vector3;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod common;
use common::{core_round_trips, peak_rss_mb, print_round_trips};

/// LAMMPS `in.model`: k_n (N/m), pair and wall gamma_n (1/s), k_t / k_n, gamma_t / gamma_n, mu.
const KN: f64 = 1.05515e7;
const GAMMA_PAIR: f64 = 4172.43;
const GAMMA_WALL: f64 = 2950.354;
const KT_RATIO: f64 = 2.0 / 7.0;
/// LAMMPS's default `xgt`, gamma_t / gamma_n (FLUMECAL_LAMMPS_XGT overrides it).
const GT_RATIO: f64 = 0.5;
const MU: f64 = 0.3;
const DT: f64 = 2e-6;
const GATE_X: f64 = 0.35;

/// Reads the Atoms (id type diameter density x y z ...) and Velocities (id vx vy vz wx wy wz)
/// sections of a LAMMPS data file, converted to our frame.
fn read_data(path: &Path) -> Particles {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut section = "";
    let mut atoms: Vec<(u32, f64, f64, [f64; 3])> = Vec::new();
    let mut vel: HashMap<u32, ([f64; 3], [f64; 3])> = HashMap::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        if line.starts_with("Atoms") || line.starts_with("Velocities") {
            section = if line.starts_with("Atoms") {
                "atoms"
            } else {
                "vel"
            };
            continue;
        }
        if line.chars().next().is_some_and(|c| c.is_alphabetic()) {
            section = "";
            continue;
        }
        let f: Vec<f64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        match section {
            "atoms" if f.len() >= 7 => {
                atoms.push((f[0] as u32, f[2], f[3], [f[4], f[6], f[5]]));
            }
            "vel" if f.len() >= 7 => {
                vel.insert(f[0] as u32, ([f[1], f[3], f[2]], [-f[4], -f[6], -f[5]]));
            }
            _ => {}
        }
    }
    atoms.sort_by_key(|a| a.0);
    let mut p = Particles::default();
    for (id, diameter, density, x) in atoms {
        p.push(id, x, 0.5 * diameter, density);
        let k = p.len() - 1;
        if let Some((v, w)) = vel.get(&id) {
            p.velocity[k] = *v;
            p.spin[k] = *w;
        }
    }
    p
}

/// Constants of one contact kind as LAMMPS gran/hooke/history uses them (effective mass m*).
fn hooke(kind: PairKind, effective_mass: f64, gamma_n: f64, xgt: f64) -> PairParams {
    let c_n = gamma_n * effective_mass;
    let contact_time = oscillator_contact_time(effective_mass, KN, c_n);
    PairParams {
        kind,
        effective_mass,
        contact_time,
        restitution: 0.9,
        normal_stiffness: KN,
        normal_damping: c_n,
        damping_ratio: damping_ratio(effective_mass, KN, c_n),
        mindlin_coefficient: 0.0,
        fixed_tangential_stiffness: KT_RATIO * KN,
        tangential_damping: xgt * c_n,
        friction: MU,
    }
}

/// A number from the environment variable `name`, or `default` when it is not set; a value
/// that does not parse stops the bench naming it.
fn env_number<T: std::str::FromStr>(name: &str, default: T) -> T {
    match std::env::var(name) {
        Ok(text) => text
            .parse()
            .unwrap_or_else(|_| panic!("{name}: not a number: {text:?}")),
        Err(_) => default,
    }
}

fn scene(dir: &Path, skin_fraction: f64) -> Simulation {
    let mut particles = read_data(&dir.join("settled.data"));
    let perturb = env_number("FLUMECAL_LAMMPS_PERTURB", 0.0);
    if perturb > 0.0 {
        let mut rng = flumecal::rng::SplitMix64::new(env_number("FLUMECAL_LAMMPS_SEED", 1u64));
        for x in particles.position.iter_mut() {
            for c in x.iter_mut() {
                *c += perturb * (2.0 * rng.uniform() - 1.0);
            }
        }
    }
    let xgt = env_number("FLUMECAL_LAMMPS_XGT", GT_RATIO);
    let mass = particles.mass(0);
    let contact = ContactTable {
        kinds: PerKind::new(
            hooke(PairKind::SphereSphere, 0.5 * mass, GAMMA_PAIR, xgt),
            hooke(PairKind::SphereBase, mass, GAMMA_WALL, xgt),
            hooke(PairKind::SphereWall, mass, GAMMA_WALL, xgt),
        ),
    };
    // LAMMPS walls are infinite planes: make ours comfortably larger than the domain.
    let (x0, x1, h, w) = (-0.1, 1.2, 1.0, 0.15);
    let v = Vector3::new;
    let walls = vec![
        // floor (LAMMPS z = 0), normal +y
        Wall::rectangle(
            "floor",
            PairKind::SphereBase,
            v(x0, 0.0, -0.1),
            v(0.0, 0.0, w + 0.2),
            v(x1 - x0, 0.0, 0.0),
        ),
        // back wall x = 0, normal +x
        Wall::rectangle(
            "back",
            PairKind::SphereWall,
            v(0.0, -0.1, -0.1),
            v(0.0, h, 0.0),
            v(0.0, 0.0, w + 0.2),
        ),
        // side LAMMPS y = 0 (our z = 0), normal +z
        Wall::rectangle(
            "side_0",
            PairKind::SphereWall,
            v(x0, -0.1, 0.0),
            v(x1 - x0, 0.0, 0.0),
            v(0.0, h, 0.0),
        ),
        // side LAMMPS y = 0.15 (our z = 0.15), normal -z
        Wall::rectangle(
            "side_1",
            PairKind::SphereWall,
            v(x0, -0.1, w),
            v(0.0, h, 0.0),
            v(x1 - x0, 0.0, 0.0),
        ),
    ];
    let theta = 19f64.to_radians();
    let settings = EngineSettings {
        time_step: DT,
        gravity: [9.81 * theta.sin(), -9.81 * theta.cos(), 0.0],
        skin_fraction,
        // the LAMMPS box (boundary f f f): atoms past x = 1.0 are lost
        keep_region: Some([[-0.02, -0.005, -0.005], [1.0, 0.8, 0.155]]),
        ..Default::default()
    };
    Simulation::new(particles, walls, contact, settings).expect("valid settings")
}

fn fraction_in_reservoir(sim: &Simulation, n0: usize) -> f64 {
    let n = sim
        .particles
        .position
        .iter()
        .filter(|p| p[0] < GATE_X)
        .count();
    n as f64 / n0 as f64
}

/// Runs the scene on one thread and on `threads` side by side in one process, in turns of
/// 1000 steps, so that both see the same spells of a noisy machine; checks that they end in
/// the same state and prints both rates and their ratio.
fn interleaved(dir: &Path, skin: f64, t_end: f64, threads: usize) {
    let pools = [1, threads].map(|t| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .expect("thread pool")
    });
    let mut sims = [scene(dir, skin), scene(dir, skin)];
    let mut secs = [0.0; 2];
    let trip_before = core_round_trips(threads);
    let turn = 1000.0 * DT;
    let mut until = 0.0;
    while until < t_end - 0.5 * DT {
        until = (until + turn).min(t_end);
        for k in 0..2 {
            let start = Instant::now();
            pools[k].install(|| sims[k].run_until(until).expect("healthy run"));
            secs[k] += start.elapsed().as_secs_f64();
        }
    }
    let trip_after = core_round_trips(threads);
    assert!(
        sims[0].particles == sims[1].particles,
        "1 and {threads} threads ended in different states"
    );
    let rate = |k: usize| sims[k].particle_steps as f64 / secs[k];
    println!(
        "interleaved turns of 1000 steps, t_end = {t_end} s: 1 thread {:.4e}, {threads} threads {:.4e} particle-steps/s = {:.2}x (the same final state)",
        rate(0),
        rate(1),
        rate(1) / rate(0)
    );
    let trips = print_round_trips("", trip_before, trip_after);
    println!(
        "FLUMECAL_LAMMPS_INTERLEAVED threads={threads} wall_s={:.3},{:.3} ratio={:.3}{trips}",
        secs[0],
        secs[1],
        rate(1) / rate(0)
    );
}

fn main() {
    let dir = std::env::var("FLUMECAL_LAMMPS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/lammps-peer"));
    let t_end: f64 = env_number("FLUMECAL_LAMMPS_TEND", 0.2);
    let threads: usize = env_number("FLUMECAL_THREADS", 1);
    let skin: f64 = env_number(
        "FLUMECAL_LAMMPS_SKIN",
        EngineSettings::default().skin_fraction,
    );
    if let Ok(t) = std::env::var("FLUMECAL_INTERLEAVE") {
        let threads = t.parse().expect("FLUMECAL_INTERLEAVE: a thread count");
        interleaved(&dir, skin, t_end, threads);
        return;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let mut sim = scene(&dir, skin);
        let n0 = sim.len();
        println!(
            "lammps scene: {n0} spheres from {}, dt = {DT:e} s, t_end = {t_end} s, skin {skin} D, {threads} thread(s)",
            dir.join("settled.data").display()
        );
        let mut checkpoints = vec![0.1, 0.2, 0.3, 0.4];
        checkpoints.retain(|&t| t <= t_end + 0.5 * DT);
        // the two-thread figure follows how far apart the host put the two cores
        let trip_before = core_round_trips(threads);
        let start = Instant::now();
        let mut fractions = Vec::new();
        let step = |sim: &mut Simulation, until: f64| {
            sim.run_until(until).expect("healthy run");
        };
        for &t in &checkpoints {
            step(&mut sim, t);
            fractions.push((t, fraction_in_reservoir(&sim, n0)));
        }
        step(&mut sim, t_end);
        let secs = start.elapsed().as_secs_f64();
        let trip_after = core_round_trips(threads);
        let particle_steps = sim.particle_steps;
        let lammps = [(0.1, 0.926), (0.2, 0.799), (0.4, 0.587)];
        for (t, f) in &fractions {
            println!("FLUMECAL_LAMMPS_FRACTION t={t:.1} f={f:.4}");
            let peer = lammps.iter().find(|l| (l.0 - t).abs() < 1e-9).map(|l| l.1);
            match peer {
                Some(p) => println!(
                    "fraction in reservoir (x < {GATE_X}) at t = {t:.1} s: {f:.3}  (LAMMPS granular: {p:.3}, diff {:+.3})",
                    f - p
                ),
                None => println!("fraction in reservoir (x < {GATE_X}) at t = {t:.1} s: {f:.3}"),
            }
        }
        println!(
            "{} steps, {} spheres at the end, {} rebuilds, {} removed",
            sim.steps,
            sim.len(),
            sim.neighbors().rebuilds,
            sim.removed.len()
        );
        println!("wall seconds per simulated second: {:.1}", secs / sim.time);
        println!("{}", sim.timings);
        if let Some(mb) = peak_rss_mb() {
            println!("peak resident memory (VmHWM): {mb:.1} MB");
        }
        let trips = print_round_trips("", trip_before, trip_after);
        println!(
            "FLUMECAL_LAMMPS_SCENE threads={threads} wall_s={secs:.3} particle_steps={particle_steps} particle_steps_per_s={:.4e}{trips}",
            particle_steps as f64 / secs
        );
    });
}
