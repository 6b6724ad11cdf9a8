//! Engine physics against known answers (issue: DEM engine core). Tolerances are stated per test.

use flumecal::contact::{ContactModel, ContactTable, Material, PairInput, PairKind};
use flumecal::engine::walls::closed_box;
use flumecal::engine::{EngineSettings, Particles, Simulation, Wall, HOLD_BACK_MEMBER};
use nalgebra::Vector3;

const RADIUS: f64 = 0.008;
const DENSITY: f64 = 2540.0;

fn table(restitution: f64, friction: [f64; 3]) -> ContactTable {
    let inputs = friction.map(|f| PairInput {
        restitution,
        friction: f,
    });
    ContactTable::derive(
        &ContactModel::default(),
        &Material::GLASS,
        &Material::ALUMINIUM,
        &Material::GLASS,
        RADIUS,
        inputs,
    )
}

fn settings(dt: f64, gravity: [f64; 3]) -> EngineSettings {
    EngineSettings {
        time_step: dt,
        gravity,
        ..Default::default()
    }
}

/// Linear interpolation of the time at which `gap` crosses zero between two steps.
fn crossing(t0: f64, g0: f64, t1: f64, g1: f64) -> f64 {
    t0 + (t1 - t0) * g0 / (g0 - g1)
}

/// Runs a head-on collision; returns (restitution, contact duration) measured.
fn head_on(
    mut sim: Simulation,
    gap: impl Fn(&Simulation) -> f64,
    speed: impl Fn(&Simulation) -> f64,
) -> (f64, f64) {
    let v_before = speed(&sim);
    let (mut start, mut end) = (None, None);
    let mut last = (sim.time, gap(&sim));
    while end.is_none() {
        sim.step().unwrap();
        let now = (sim.time, gap(&sim));
        if last.1 >= 0.0 && now.1 < 0.0 {
            start = Some(crossing(last.0, last.1, now.0, now.1));
        }
        if start.is_some() && last.1 < 0.0 && now.1 >= 0.0 {
            end = Some(crossing(last.0, last.1, now.0, now.1));
        }
        last = now;
        assert!(sim.time < 1.0, "contact never ended");
    }
    // a few steps more so nothing touches
    sim.run_steps(5).unwrap();
    (-speed(&sim) / v_before, end.unwrap() - start.unwrap())
}

/// Head-on collision of two spheres at 1 m/s with `steps` steps per contact time; returns
/// (restitution, contact duration, analytic contact time).
fn sphere_sphere_collision(steps: f64) -> (f64, f64, f64) {
    let c = table(0.9, [0.3; 3]);
    let p = *c.get(PairKind::SphereSphere);
    let dt = p.contact_time / steps;
    let mut particles = Particles::default();
    particles.push(0, [0.0, 0.0, 0.0], RADIUS, DENSITY);
    particles.push(1, [2.0 * RADIUS + 1e-4, 0.0, 0.0], RADIUS, DENSITY);
    particles.velocity[0] = [0.5, 0.0, 0.0];
    particles.velocity[1] = [-0.5, 0.0, 0.0];
    let sim = Simulation::new(particles, vec![], c, settings(dt, [0.0; 3])).unwrap();
    let id_gap = |s: &Simulation| {
        let a = s.particles.id.iter().position(|&i| i == 0).unwrap();
        let b = 1 - a;
        (s.particles.position[b][0] - s.particles.position[a][0]).abs() - 2.0 * RADIUS
    };
    let rel_speed = |s: &Simulation| {
        let a = s.particles.id.iter().position(|&i| i == 0).unwrap();
        s.particles.velocity[a][0] - s.particles.velocity[1 - a][0]
    };
    let (e, tau) = head_on(sim, id_gap, rel_speed);
    (e, tau, p.contact_time)
}

/// A sphere dropped head-on on the base at 1 m/s with `steps` steps per contact time; returns
/// (restitution, contact duration, analytic contact time).
fn sphere_wall_collision(steps: f64) -> (f64, f64, f64) {
    let c = table(0.85, [0.3; 3]);
    let p = *c.get(PairKind::SphereBase);
    let dt = p.contact_time / steps;
    let mut particles = Particles::default();
    particles.push(0, [0.05, RADIUS + 1e-4, 0.05], RADIUS, DENSITY);
    particles.velocity[0] = [0.0, -1.0, 0.0];
    let base = Wall::rectangle(
        "base",
        PairKind::SphereBase,
        Vector3::zeros(),
        Vector3::new(0.0, 0.0, 0.1),
        Vector3::new(0.1, 0.0, 0.0),
    );
    let sim = Simulation::new(particles, vec![base], c, settings(dt, [0.0; 3])).unwrap();
    let (e, tau) = head_on(
        sim,
        |s| s.particles.position[0][1] - RADIUS,
        |s| s.particles.velocity[0][1],
    );
    (e, tau, p.contact_time)
}

/// Checks a head-on collision against the linear spring-dashpot's analytic restitution
/// `target` and contact time: the duration within 0.5 % at 50 steps per contact; the
/// restitution within 0.6 % there and within 0.3 % at 100 steps. The dashpots see the
/// half-step velocity (docs/PHYSICS.md "Integration"), which moves the restitution at first
/// order in dt (0.40 % at 50 steps, 0.20 % at 100 for sphere-sphere); where in a step the
/// contact begins and ends adds a part that changes sign with dt (sphere-wall: +0.57 %, -0.04 %).
fn assert_restitution_converges(what: &str, target: f64, collide: impl Fn(f64) -> (f64, f64, f64)) {
    let (e50, tau50, contact_time) = collide(50.0);
    let (e100, _, _) = collide(100.0);
    println!("{what}: restitution {e50} at 50 steps, {e100} at 100 (analytic {target})");
    assert!(
        (e50 / target - 1.0).abs() < 0.006,
        "{what}: restitution {e50} at 50 steps per contact vs {target}"
    );
    assert!(
        (e100 / target - 1.0).abs() < 0.003,
        "{what}: restitution {e100} at 100 steps per contact vs {target}"
    );
    assert!(
        (tau50 / contact_time - 1.0).abs() < 0.005,
        "{what}: duration {tau50} vs {contact_time}"
    );
}

#[test]
fn head_on_sphere_sphere_restitution_converges_and_duration_within_half_percent() {
    assert_restitution_converges("sphere-sphere", 0.9, sphere_sphere_collision);
}

#[test]
fn head_on_sphere_wall_restitution_converges_and_duration_within_half_percent() {
    assert_restitution_converges("sphere-wall", 0.85, sphere_wall_collision);
}

/// A sphere resting on an incline of `theta_deg`, friction `f` with the base; returns the
/// measured (acceleration along the slope, spin acceleration) averaged over 40 ms.
fn incline(theta_deg: f64, f: f64) -> (f64, f64) {
    let c = table(0.9, [0.3, f, 0.3]);
    let g = 9.81;
    let theta = theta_deg.to_radians();
    let gravity = [g * theta.sin(), -g * theta.cos(), 0.0];
    let mut particles = Particles::default();
    let mass = DENSITY * 4.0 / 3.0 * std::f64::consts::PI * RADIUS.powi(3);
    let sag = mass * g * theta.cos() / c.get(PairKind::SphereBase).normal_stiffness;
    particles.push(0, [0.05, RADIUS - sag, 0.05], RADIUS, DENSITY);
    let base = Wall::rectangle(
        "base",
        PairKind::SphereBase,
        Vector3::zeros(),
        Vector3::new(0.0, 0.0, 0.1),
        Vector3::new(1.0, 0.0, 0.0),
    );
    let mut sim = Simulation::new(particles, vec![base], c, settings(2e-6, gravity)).unwrap();
    sim.run_until(0.01).unwrap();
    let (t0, v0, w0) = (
        sim.time,
        sim.particles.velocity[0][0],
        sim.particles.spin[0][2],
    );
    sim.run_until(0.05).unwrap();
    let (t1, v1, w1) = (
        sim.time,
        sim.particles.velocity[0][0],
        sim.particles.spin[0][2],
    );
    ((v1 - v0) / (t1 - t0), (w1 - w0) / (t1 - t0))
}

#[test]
fn incline_rolls_below_threshold_and_slips_above_within_one_percent() {
    let g = 9.81;
    let theta = 19f64.to_radians();
    // tan(19 deg) = 0.344 < (7/2) 0.2 = 0.7: rolls without slip, a = (5/7) g sin(theta),
    // spin acceleration -a/R about z (x downstream, y up: rolling forward spins clockwise).
    let (a, alpha) = incline(19.0, 0.2);
    let expect = 5.0 / 7.0 * g * theta.sin();
    assert!(
        (a / expect - 1.0).abs() < 0.01,
        "rolling a = {a}, expected {expect}"
    );
    assert!(
        (-alpha * RADIUS / expect - 1.0).abs() < 0.01,
        "rolling alpha = {alpha}"
    );
    // tan(19 deg) = 0.344 > (7/2) 0.05 = 0.175: slips, a = g (sin - f cos),
    // spin acceleration from the friction torque: alpha = 5 f g cos / (2 R).
    let f = 0.05;
    let (a, alpha) = incline(19.0, f);
    let expect = g * (theta.sin() - f * theta.cos());
    let expect_alpha = 5.0 * f * g * theta.cos() / (2.0 * RADIUS);
    assert!(
        (a / expect - 1.0).abs() < 0.01,
        "slipping a = {a}, expected {expect}"
    );
    assert!(
        (-alpha / expect_alpha - 1.0).abs() < 0.01,
        "slipping alpha = {alpha}, expected {expect_alpha}"
    );
}

/// Oblique impact on a wall at `angle_deg` from the normal, speed 1 m/s, friction `f`, no
/// gravity; returns (normal impulse, tangential impulse, spin after) per unit mass.
fn oblique(angle_deg: f64, f: f64) -> (f64, f64, f64) {
    let c = table(0.9, [f; 3]);
    let a = angle_deg.to_radians();
    let mut particles = Particles::default();
    particles.push(0, [0.05, RADIUS + 1e-5, 0.05], RADIUS, DENSITY);
    particles.velocity[0] = [a.sin(), -a.cos(), 0.0];
    let base = Wall::rectangle(
        "base",
        PairKind::SphereBase,
        Vector3::zeros(),
        Vector3::new(0.0, 0.0, 0.1),
        Vector3::new(1.0, 0.0, 0.0),
    );
    let dt = c.get(PairKind::SphereBase).contact_time / 100.0;
    let mut sim = Simulation::new(particles, vec![base], c, settings(dt, [0.0; 3])).unwrap();
    let v0 = sim.particles.velocity[0];
    while sim.particles.position[0][1] < RADIUS + 2e-5 || sim.time < 1e-5 {
        sim.step().unwrap();
    }
    let v1 = sim.particles.velocity[0];
    (v1[1] - v0[1], v0[0] - v1[0], sim.particles.spin[0][2])
}

#[test]
fn oblique_impact_sticks_at_small_angles_and_slides_at_large_ones() {
    let f = 0.3;
    // Chung & Ooi (2011) test 4: beyond the gross-sliding angle the tangential impulse is
    // f times the normal impulse (within 1 %), and the spin is 5 J_t / (2 R) per unit mass.
    let (jn, jt, spin) = oblique(80.0, f);
    assert!(
        (jt / (f * jn) - 1.0).abs() < 0.01,
        "sliding: J_t/J_n = {}",
        jt / jn
    );
    assert!(
        (-spin * 2.0 * RADIUS / (5.0 * jt) - 1.0).abs() < 0.01,
        "spin {spin}"
    );
    // a near-normal impact sticks: the tangential impulse stays well below the Coulomb limit
    let (jn, jt, _) = oblique(5.0, f);
    assert!(jt.abs() < 0.8 * f * jn, "sticking: J_t/J_n = {}", jt / jn);
}

fn random_spheres(n: usize, lo: [f64; 3], hi: [f64; 3], seed: u64) -> Particles {
    // a loose lattice with jitter, so nothing overlaps at the start
    let mut rng = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = move || {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    let pitch = 2.0 * RADIUS * 1.25;
    let counts = [0, 1, 2].map(|a| (((hi[a] - lo[a]) - 2.0 * RADIUS) / pitch) as usize + 1);
    let mut p = Particles::default();
    'fill: for iy in 0..counts[1] {
        for ix in 0..counts[0] {
            for iz in 0..counts[2] {
                if p.len() == n {
                    break 'fill;
                }
                let jitter = 0.1 * RADIUS;
                let pos = [
                    lo[0] + RADIUS * 1.1 + ix as f64 * pitch + jitter * (next() - 0.5),
                    lo[1] + RADIUS * 1.1 + iy as f64 * pitch + jitter * (next() - 0.5),
                    lo[2] + RADIUS * 1.1 + iz as f64 * pitch + jitter * (next() - 0.5),
                ];
                p.push(p.len() as u32, pos, RADIUS, DENSITY);
                let k = p.len() - 1;
                p.velocity[k] = [next() - 0.5, next() - 0.5, next() - 0.5];
            }
        }
    }
    assert_eq!(p.len(), n, "box too small for {n} spheres");
    p
}

#[test]
fn frictionless_elastic_box_conserves_energy_to_1e4_over_1e5_steps() {
    let c = table(1.0, [0.0; 3]);
    let (lo, hi) = ([0.0; 3], [0.12, 0.12, 0.12]);
    let particles = random_spheres(60, lo, hi, 7);
    let dt = c.shortest_contact_time() / 50.0;
    let mut sim = Simulation::new(
        particles,
        closed_box(lo, hi),
        c,
        settings(dt, [0.0, -9.81, 0.0]),
    )
    .unwrap();
    sim.step().unwrap();
    let e0 = sim.mechanical_energy() + sim.elastic_energy();
    let mut worst: f64 = 0.0;
    for _ in 0..100 {
        sim.run_steps(1000).unwrap();
        let e = sim.mechanical_energy() + sim.elastic_energy();
        worst = worst.max((e - e0).abs() / e0.abs());
    }
    assert!(
        sim.neighbors().rebuilds > 10,
        "the test must exercise rebuilds"
    );
    assert!(worst < 1e-4, "relative energy drift {worst}");
}

#[test]
fn isolated_cluster_conserves_momentum_to_round_off() {
    let c = table(0.8, [0.4; 3]);
    let particles = random_spheres(200, [0.0; 3], [0.15, 0.15, 0.1], 3);
    let p0 = particles.momentum();
    let scale: f64 = (0..particles.len()).map(|k| particles.mass(k)).sum();
    let mut sim = Simulation::new(particles, vec![], c, settings(2e-6, [0.0; 3])).unwrap();
    // the spheres must collide, or there is nothing to conserve: contacts seen at the checks
    let mut contacts_seen = 0;
    for _ in 0..200 {
        sim.run_steps(100).unwrap();
        contacts_seen += sim.contact_count();
    }
    assert!(contacts_seen >= 20, "{contacts_seen} contacts seen");
    let p1 = sim.particles.momentum();
    for a in 0..3 {
        // round-off: 1e-12 of the total mass times 1 m/s
        assert!(
            (p1[a] - p0[a]).abs() < 1e-12 * scale,
            "axis {a}: {} vs {}",
            p1[a],
            p0[a]
        );
    }
}

#[test]
fn five_hundred_spheres_settle_in_a_box() {
    let c = table(0.9, [0.3; 3]);
    let (lo, hi) = ([0.0; 3], [0.15, 0.4, 0.15]);
    let mut particles = random_spheres(500, lo, [0.15, 0.3, 0.15], 11);
    for v in &mut particles.velocity {
        *v = [0.0; 3];
    }
    let mut sim = Simulation::new(
        particles,
        closed_box(lo, hi),
        c,
        settings(2e-6, [0.0, -9.81, 0.0]),
    )
    .unwrap();
    let mut worst: f64 = 0.0;
    while sim.time < 0.8 {
        sim.run_steps(500).unwrap();
        worst = worst.max(sim.max_overlap().0);
    }
    let speeds: Vec<f64> = sim
        .particles
        .velocity
        .iter()
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .collect();
    let max_speed = speeds.iter().copied().fold(0.0, f64::max);
    let mean_speed = speeds.iter().sum::<f64>() / speeds.len() as f64;
    assert_eq!(sim.len(), 500);
    for p in &sim.particles.position {
        assert!(
            (0..3).all(|a| p[a] > lo[a] && p[a] < hi[a]),
            "escaped: {p:?}"
        );
    }
    assert!(worst < 0.01, "largest overlap {worst} of D");
    // the bulk is at rest (mean speed 1e-4 m/s at 0.8 s), and so is every sphere (at most
    // 0.005 m/s from 0.7 to 0.85 s). A surface sphere rolls off a ledge at 0.9-1.1 s (up to
    // 0.034 m/s), and with 512-slot blocks one still rattled at 0.02 m/s at 0.8 s: which and
    // when depends on the summation order (the settling is chaotic), so a change of that order
    // that fails only the maximum wants its moment looked at, not the check dropped
    assert!(mean_speed < 1e-3, "mean speed {mean_speed} m/s");
    assert!(max_speed < 0.01, "still moving at {max_speed} m/s");
}

/// The worst overlap is the one found by measuring every pair and every sphere against every
/// wall (to 1e-12 of the diameter: the reference sums differently), and the health check's
/// test at limits around it finds it exactly whenever it exceeds the limit, nothing otherwise: 300 spheres of two sizes that have fallen onto the
/// base of a box for 0.05 s, and one sphere sunk 0.1 mm into the base (worst against a wall).
#[test]
fn the_health_checks_overlap_test_agrees_with_the_full_one() {
    let (lo, hi) = ([0.0; 3], [0.2, 0.3, 0.1]);
    let sim = |particles: Particles| {
        Simulation::new(
            particles,
            closed_box(lo, hi),
            table(0.9, [0.3; 3]),
            settings(2e-6, [0.0, -9.81, 0.0]),
        )
        .unwrap()
    };
    // two sizes, so that the smaller radius of a pair sets its fraction
    let mut spheres = random_spheres(300, lo, hi, 3);
    for r in spheres.radius.iter_mut().step_by(3) {
        *r *= 0.75;
    }
    let mut fallen = sim(spheres);
    fallen.run_until(0.05).unwrap();
    let mut one = Particles::default();
    one.push(7, [0.1, 0.0079, 0.05], 0.008, 2500.0);
    for s in [fallen, sim(one)] {
        // the reference: every pair of spheres and every sphere against every wall measured
        let p = &s.particles;
        let dist = |a: [f64; 3], b: [f64; 3]| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        let mut reference = (0.0, None);
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let (ri, rj) = (p.radius[i], p.radius[j]);
                let frac = (ri + rj - dist(p.position[i], p.position[j])) / (2.0 * ri.min(rj));
                if frac > reference.0 {
                    reference = (frac, Some(i));
                }
            }
        }
        for (k, &x) in p.position.iter().enumerate() {
            for w in &s.walls {
                let frac = (p.radius[k] - dist(x, w.closest_point(x))) / (2.0 * p.radius[k]);
                if frac > reference.0 {
                    reference = (frac, Some(k));
                }
            }
        }
        let full = s.max_overlap();
        assert_eq!(full.1, reference.1);
        assert!(
            (full.0 - reference.0).abs() <= 1e-12,
            "{full:?} {reference:?}"
        );
        assert!(full.0 > 1e-4, "worst overlap only {}", full.0);
        let worst = full.0;
        for limit in [
            -0.1,
            0.0,
            0.5 * worst,
            worst * (1.0 - 1e-12),
            worst,
            worst * (1.0 + 1e-12),
            2.0 * worst,
            0.5,
        ] {
            let want = (worst > limit).then_some(full);
            assert_eq!(s.max_overlap_beyond(limit), want, "limit {limit}");
        }
    }
}

/// The particles after `steps` steps of 1500 spheres falling in a box, on `threads` threads,
/// the run's pass times (with the slots handed over or taken between threads) and its number
/// of neighbour-list rebuilds (each split between the threads).
fn box_run(threads: usize, steps: u64) -> (Particles, flumecal::engine::PassTimes, u64) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let c = table(0.9, [0.3; 3]);
        let (lo, hi) = ([0.0; 3], [0.3, 0.4, 0.15]);
        let particles = random_spheres(1500, lo, hi, 5);
        let mut s = Simulation::new(
            particles,
            closed_box(lo, hi),
            c,
            settings(2e-6, [1.0, -9.81, 0.0]),
        )
        .unwrap();
        s.run_steps(steps).unwrap();
        let rebuilds = s.neighbors().rebuilds;
        (s.particles, s.timings, rebuilds)
    })
}

/// 1500 spheres in six blocks, 3000 steps: the same result twice on one thread and on two,
/// three and four, where the pairs of a part reach into the slots of the next, which are
/// handed over (see the engine's fused pass), and the rebuilds are split between threads.
#[test]
fn same_result_on_one_to_four_threads_and_twice() {
    let (one, _, rebuilds) = box_run(1, 3000);
    assert!(rebuilds > 5, "only {rebuilds} rebuilds");
    assert_eq!(one, box_run(1, 3000).0, "two runs on one thread differ");
    for threads in [2, 3, 4] {
        let (many, times, _) = box_run(threads, 3000);
        assert_eq!(one, many, "one and {threads} threads differ");
        assert!(
            times.handed_over > 0,
            "no slot handed over on {threads} threads"
        );
    }
}

/// The bits of every centre, velocity and spin (`==` on f64 would take -0.0 for +0.0).
fn state_bits(p: &Particles) -> Vec<u64> {
    [&p.position, &p.velocity, &p.spin]
        .iter()
        .flat_map(|v| v.iter().flatten().map(|x| x.to_bits()))
        .collect()
}

/// 1500 spheres thrown at 6 m/s at the +x wall of a box while that wall slides up out of the way
/// (a gate opening at 20 m/s) and the -x wall pushes them at 8 m/s, the spheres that pass x =
/// 0.31 m removed: none is left behind the piston, and the bits are the same on one thread
/// and on two. On two threads the members read the walls, their planes and the
/// cuts, which the leader writes only when they change (a moving wall every step, the cuts
/// when the spheres' count or their work changes), and remote cross lists are reclaimed.
#[test]
fn a_moving_gate_and_removed_spheres_give_the_same_bits_on_one_and_two_threads() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (lo, hi) = ([0.0; 3], [0.3, 0.4, 0.15]);
            let mut particles = random_spheres(1500, lo, hi, 9);
            for v in &mut particles.velocity {
                v[0] += 6.0;
            }
            let mut walls = closed_box(lo, hi);
            assert_eq!(walls[3].name, "x_max");
            walls[3].velocity = [0.0, 20.0, 0.0];
            // and the -x wall follows them as a piston, along its normal
            assert_eq!(walls[2].name, "x_min");
            walls[2].velocity = [8.0, 0.0, 0.0];
            let settings = EngineSettings {
                keep_region: Some([[-1.0; 3], [0.31, 1.0, 1.0]]),
                ..settings(2e-6, [0.0, -9.81, 0.0])
            };
            let mut s = Simulation::new(particles, walls, table(0.9, [0.3; 3]), settings).unwrap();
            s.run_steps(6000).unwrap();
            // no sphere left behind the piston (the overlap stays far below a radius)
            let piston = s.walls[2].origin[0];
            let behind = s
                .particles
                .position
                .iter()
                .filter(|p| p[0] < piston + 0.5 * RADIUS);
            assert_eq!(
                behind.count(),
                0,
                "spheres behind the piston at x = {piston}"
            );
            (
                state_bits(&s.particles),
                s.removed.clone(),
                s.walls[3].origin,
            )
        })
    };
    let (one, removed, gate) = run(1);
    assert!(
        removed.len() > 50,
        "only {} spheres left the box",
        removed.len()
    );
    assert!((gate[1] - 0.24).abs() < 1e-9, "the gate is at {gate:?}");
    let (two, removed_two, _) = run(2);
    assert_eq!(removed, removed_two, "removals differ on two threads");
    assert!(one == two, "one and two threads end in different bits");
}

/// A thread that has finished its spheres gathers those another has not got to yet; with
/// one member held back 200 us every step, the other takes its chunks, and the result is
/// that of one thread.
#[test]
fn a_thread_held_back_has_its_spheres_gathered_by_the_other_with_the_same_result() {
    use std::sync::atomic::Ordering;
    struct Release;
    impl Drop for Release {
        fn drop(&mut self) {
            HOLD_BACK_MEMBER.store(usize::MAX, Ordering::Relaxed);
        }
    }
    let (one, ..) = box_run(1, 300);
    let _release = Release;
    HOLD_BACK_MEMBER.store(1, Ordering::Relaxed);
    let (two, times, _) = box_run(2, 300);
    assert_eq!(one, two, "one and two threads differ");
    // member 1 completes its sums before it waits, so member 0 can take all its later
    // chunks (about 600 slots per step when it runs meanwhile; on a loaded machine it may not)
    eprintln!("{} slots gathered by the other thread", times.stolen);
    assert!(times.stolen > 0, "member 0 took none of member 1's slots");
}

/// More than 64 walls (beyond the per-sphere wall masks) take the scalar wall path; far walls
/// that never touch must leave the result as it is with the box alone.
#[test]
fn many_far_walls_change_nothing() {
    let run = |extra: usize| {
        let (lo, hi) = ([0.0; 3], [0.2, 0.3, 0.1]);
        let mut walls = closed_box(lo, hi);
        for k in 0..extra {
            // 1 m below the box, facing up, out of every sphere's reach
            let y = -1.0 - 0.01 * k as f64;
            walls.push(Wall::rectangle(
                &format!("far{k}"),
                PairKind::SphereWall,
                Vector3::new(0.0, y, 0.0),
                Vector3::new(0.0, 0.0, 0.1),
                Vector3::new(0.2, 0.0, 0.0),
            ));
        }
        let mut s = Simulation::new(
            random_spheres(300, lo, hi, 11),
            walls,
            table(0.9, [0.3; 3]),
            settings(2e-6, [0.5, -9.81, 0.0]),
        )
        .unwrap();
        // 0.1 s: the spheres fall about 5 cm and pile on the base and the +x wall
        s.run_until(0.1).unwrap();
        s.particles
    };
    let with_box = run(0);
    let many = run(70);
    assert_eq!(with_box.position, many.position);
    assert_eq!(with_box.velocity, many.velocity);
    assert_eq!(with_box.spin, many.spin);
}

#[test]
fn spheres_leaving_the_keep_region_are_removed_at_the_step_they_cross_it() {
    // free spheres (no walls, no gravity, 5 cm apart: no contacts) flying +x at 0.5-1.6 m/s
    // from 0-0.22 m towards the region's face at x = 0.3 m: most start many skins away (the
    // drift then tests them only once they come near it); each must be removed at the step
    // its centre crosses the face. A removal is recorded with the time at the start of the
    // step whose drift took the centre out: t in (t_cross - dt, t_cross], here with one more
    // step of slack on each side for round-off in the summed positions.
    let c = table(0.8, [0.4; 3]);
    let (end, n, dt) = (0.3, 12, 1e-5);
    let mut particles = Particles::default();
    let mut crossing = Vec::new();
    for k in 0..n {
        let (x, v) = (0.02 * k as f64, 0.5 + 0.1 * k as f64);
        particles.push(k as u32, [x, 0.1, 0.05 * k as f64], RADIUS, DENSITY);
        particles.velocity[k] = [v, 0.0, 0.0];
        crossing.push((end - x) / v);
    }
    let keep = EngineSettings {
        keep_region: Some([[-1.0; 3], [end, 1.0, 1.0]]),
        ..settings(dt, [0.0; 3])
    };
    let mut sim = Simulation::new(particles, vec![], c, keep).unwrap();
    while !sim.is_empty() {
        sim.run_steps(100).unwrap();
        assert!(sim.time < 1.0, "{} spheres never left", sim.len());
    }
    assert_eq!(sim.removed.len(), n);
    for &(id, t) in &sim.removed {
        let t_cross = crossing[id as usize];
        assert!(
            t > t_cross - 2.0 * dt && t <= t_cross + dt,
            "sphere {id} removed at {t} s, crossed at {t_cross} s"
        );
    }
}

/// A sphere moved by hand between two runs, by less than half the skin (so the list is not
/// rebuilt), into contact with another: the next step sees the contact at its new centre.
/// After one step from rest, each sphere has v = dt/2 k_n overlap / m (the second half kick
/// of the force; the first used the old, zero force); within 1e-9 relative.
#[test]
fn centres_changed_between_runs_are_the_ones_the_next_step_sees() {
    let c = table(0.9, [0.3; 3]);
    let k_n = c.get(PairKind::SphereSphere).normal_stiffness;
    let dt = 2e-6;
    let mut particles = Particles::default();
    let gap = 1e-4;
    particles.push(0, [0.05, 0.05, 0.05], RADIUS, DENSITY);
    particles.push(1, [0.05 + 2.0 * RADIUS + gap, 0.05, 0.05], RADIUS, DENSITY);
    let mass = particles.mass(0);
    let mut sim = Simulation::new(particles, Vec::new(), c, settings(dt, [0.0; 3])).unwrap();
    sim.run_steps(10).unwrap();
    assert_eq!(sim.particles.velocity[1], [0.0; 3], "moved before touching");
    let rebuilds = sim.neighbors().rebuilds;
    let overlap = 2e-4;
    let slot = sim.particles.id.iter().position(|&id| id == 1).unwrap();
    sim.particles.position[slot][0] -= gap + overlap;
    sim.run_steps(1).unwrap();
    assert_eq!(sim.neighbors().rebuilds, rebuilds, "the list was rebuilt");
    let expected = 0.5 * dt * k_n * overlap / mass;
    let v = sim.particles.velocity[slot][0];
    assert!(
        (v / expected - 1.0).abs() < 1e-9,
        "moved sphere's velocity {v} m/s, expected {expected}"
    );
    let other = sim.particles.velocity[1 - slot][0];
    assert!((other / -expected - 1.0).abs() < 1e-9, "other {other} m/s");
}

/// `run_steps(n)` does each next step's kick and drift inside the step before (four spheres
/// at a time on SIMD lanes where the CPU has them), `step()` on its own, sphere by sphere:
/// 400 spheres settling in a box for 1500 steps, with rebuilds, end in the same state bit for
/// bit either way.
#[test]
fn steps_one_at_a_time_equal_a_run_of_them() {
    let make = || {
        let c = table(0.9, [0.3; 3]);
        let (lo, hi) = ([0.0; 3], [0.15, 0.3, 0.1]);
        Simulation::new(
            random_spheres(400, lo, hi, 9),
            closed_box(lo, hi),
            c,
            settings(2e-6, [1.0, -9.81, 0.0]),
        )
        .unwrap()
    };
    let mut run = make();
    run.run_steps(1500).unwrap();
    let mut stepped = make();
    for _ in 0..1500 {
        stepped.step().unwrap();
    }
    assert!(
        run.neighbors().rebuilds > 2,
        "{} rebuilds",
        run.neighbors().rebuilds
    );
    assert_eq!(run.particles, stepped.particles);
}

/// What [`tangential_oscillation`] measured against the analytic answers.
struct Oscillation {
    /// Mean period between upward zero crossings of u (s).
    period: f64,
    /// 2 pi / sqrt(w^2 - gamma^2) (s).
    analytic_period: f64,
    /// Decay rate of u's peaks (1/s).
    decay: f64,
    /// Last peak of u over the first.
    amplitude_ratio: f64,
    /// gamma of the contact law, c_t (1/m + r^2/I) / 2 (1/s).
    physical_decay: f64,
}

/// A sphere resting on a horizontal base under gravity, kicked tangentially: the contact
/// point's velocity u = v_x + r w_z (r = R - overlap/2, the lever arm) oscillates like
/// u'' = -w^2 u - 2 gamma u' with w^2 = k_t (1/m + r^2/I) and gamma = c_t (1/m + r^2/I) / 2
/// (translation and rotation coupled through the tangential spring; friction high enough that
/// it sticks). Runs `periods` periods at `steps` steps per period.
fn tangential_oscillation(model: ContactModel, periods: usize, steps: f64) -> Oscillation {
    let g = 9.81;
    let c = ContactTable::derive(
        &model,
        &Material::GLASS,
        &Material::ALUMINIUM,
        &Material::GLASS,
        RADIUS,
        [PairInput {
            restitution: 0.9,
            friction: 1.0,
        }; 3],
    );
    let p = *c.get(PairKind::SphereBase);
    let mut particles = Particles::default();
    particles.push(0, [0.0, 0.0, 0.0], RADIUS, DENSITY);
    let mass = 1.0 / particles.inv_mass[0];
    // at rest on the base: overlap m g / k_n
    let overlap = mass * g / p.normal_stiffness;
    particles.position[0] = [0.0, RADIUS - overlap, 0.0];
    let base = Wall::rectangle(
        "base",
        PairKind::SphereBase,
        Vector3::new(-0.1, 0.0, 0.1),
        Vector3::new(0.2, 0.0, 0.0),
        Vector3::new(0.0, 0.0, -0.2),
    );
    let k_t = p.tangential_stiffness(mass * g);
    let arm = RADIUS - 0.5 * overlap;
    let inertia = 0.4 * mass * RADIUS * RADIUS;
    let coupling = 1.0 / mass + arm * arm / inertia;
    let omega = (k_t * coupling).sqrt();
    let dt = 2.0 * std::f64::consts::PI / omega / steps;
    let physical_decay = 0.5 * p.tangential_damping * coupling;
    // a kick whose spring force stays below a tenth of the friction limit f m g
    let kick = 0.1 * p.friction * mass * g / k_t * omega;
    particles.velocity[0] = [kick, 0.0, 0.0];
    let mut sim = Simulation::new(particles, vec![base], c, settings(dt, [0.0, -g, 0.0])).unwrap();
    let u = |s: &Simulation| s.particles.velocity[0][0] + arm * s.particles.spin[0][2];
    // upward zero crossings of u (interpolated) and the peak of u in each period
    let (mut crossings, mut peaks) = (Vec::new(), Vec::new());
    let (mut last, mut peak) = ((sim.time, u(&sim)), f64::NEG_INFINITY);
    while crossings.len() <= periods {
        sim.step().unwrap();
        let now = (sim.time, u(&sim));
        peak = peak.max(now.1);
        if last.1 < 0.0 && now.1 >= 0.0 {
            crossings.push(crossing(last.0, last.1, now.0, now.1));
            if crossings.len() > 1 {
                peaks.push(peak);
            }
            peak = f64::NEG_INFINITY;
        }
        last = now;
    }
    let period = (crossings[periods] - crossings[0]) / periods as f64;
    Oscillation {
        period,
        analytic_period: 2.0 * std::f64::consts::PI
            / (omega * omega - physical_decay * physical_decay).sqrt(),
        decay: -(peaks[periods - 1] / peaks[0]).ln() / ((periods - 1) as f64 * period),
        amplitude_ratio: peaks[periods - 1] / peaks[0],
        physical_decay,
    }
}

#[test]
fn a_kicked_sphere_resting_on_the_base_oscillates_at_the_coupled_tangential_frequency() {
    // With c_t = 0 the contact law conserves the oscillation: over 100 periods its amplitude
    // stays within 0.5 % and its period within 0.5 % of 2 pi / w. With c_t = 0.5 c_n the decay
    // rate is within 1 % of (c_t / 2) (1/m + r^2/I) over 20 periods. For the fixed-ratio and the
    // Mindlin k_t, at 100 steps per period (the flume's default step gives about 50). The
    // spring's increment uses the half-step velocity (docs/PHYSICS.md "Integration"); with the
    // predicted end-of-step velocity instead it would decay by exp(-pi^2 / N) per period.
    let fixed = ContactModel {
        tangential: flumecal::contact::TangentialStiffness::Ratio { ratio: 2.0 / 7.0 },
        ..Default::default()
    };
    for (name, model) in [("fixed ratio", fixed), ("Mindlin", ContactModel::default())] {
        for (ratio, periods) in [(0.0, 100), (0.5, 20)] {
            let model = ContactModel {
                tangential_damping_ratio: ratio,
                ..model
            };
            let o = tangential_oscillation(model, periods, 100.0);
            let what = format!("{name}, c_t = {ratio} c_n, {periods} periods");
            println!(
                "{what}: period {:.5} of the analytic, amplitude ratio {:.5}, decay {:.4} 1/s (analytic {:.4})",
                o.period / o.analytic_period,
                o.amplitude_ratio,
                o.decay,
                o.physical_decay
            );
            assert!(
                (o.period / o.analytic_period - 1.0).abs() < 0.005,
                "{what}: period {:e} s, analytic {:e} s",
                o.period,
                o.analytic_period
            );
            if ratio == 0.0 {
                assert!(
                    (o.amplitude_ratio - 1.0).abs() < 0.005,
                    "{what}: amplitude after {periods} periods {} of the first",
                    o.amplitude_ratio
                );
            } else {
                assert!(
                    (o.decay / o.physical_decay - 1.0).abs() < 0.01,
                    "{what}: decay {} 1/s, analytic {} 1/s",
                    o.decay,
                    o.physical_decay
                );
            }
        }
    }
}
