//! The flume scene on a reduced reservoir (issue: the flume). Each run takes seconds.

use flumecal::engine::Simulation;
use flumecal::flume::Scene;
use flumecal::packing::{self, Packing};
use flumecal::simulate::{self, AreaProbe};
use std::path::Path;
use std::sync::OnceLock;

fn scene() -> Scene {
    Scene::from_file(Path::new("tests/data/small.toml")).unwrap()
}

/// One packing shared by the tests of this file (filled once, seed 1), with its record.
fn filled() -> &'static (Packing, packing::PackingRecord) {
    static P: OnceLock<(Packing, packing::PackingRecord)> = OnceLock::new();
    P.get_or_init(|| packing::fill(&scene(), 1, true).unwrap())
}

fn packing() -> &'static Packing {
    &filled().0
}

/// A/A0 at `until` for a run at `angle` with friction `f`.
fn area_after(angle: f64, f: [f64; 3], until: f64) -> f64 {
    let mut s = scene().with_friction(f).unwrap();
    s.angle = angle;
    let mut sim = simulate::start(&s, packing()).unwrap();
    let mut probe = AreaProbe::new(&s, &sim);
    sim.run_until(until).unwrap();
    probe.sample(&sim).area_ratio
}

#[test]
fn fill_gives_the_requested_count_inside_the_reservoir_at_rest() {
    let s = scene();
    let p = packing();
    assert_eq!(p.len(), 200);
    p.validate(Path::new("fill"), &s).unwrap();
    let top = p.centres.iter().map(|c| c[1]).fold(0.0, f64::max);
    assert!(top < s.reservoir.height, "top sphere at {top} m");
    // levelled: no sphere above the recorded surface (the extra spheres poured above it were
    // removed), and the top layer spans the reservoir: in each quarter of its length the
    // highest centre lies within 2.5 D of the surface, 1.5 D on average (the resettling under
    // the 24 degree tilt slumps the upstream end by about 1.6 D in this 200-sphere reservoir;
    // an unlevelled pile or a heap stands far above or below)
    let surface = filled().1.surface_height;
    let d = s.spheres.diameter;
    assert!(
        top <= surface + 1e-9,
        "top {top} above the surface {surface}"
    );
    let drops: Vec<f64> = (0..4)
        .map(|q| {
            let (x0, x1) = (
                q as f64 * s.reservoir.length / 4.0,
                (q + 1) as f64 * s.reservoir.length / 4.0,
            );
            let highest = p
                .centres
                .iter()
                .filter(|c| c[0] >= x0 && c[0] < x1)
                .map(|c| c[1])
                .fold(0.0, f64::max);
            (surface - highest) / d
        })
        .collect();
    assert!(
        drops.iter().all(|&x| x < 2.5) && drops.iter().sum::<f64>() / 4.0 < 1.5,
        "the top layer's depth below the surface per quarter, in diameters: {drops:?}"
    );
}

#[test]
fn gate_closed_nothing_leaves_and_the_packing_rests() {
    let s = scene();
    let sim_walls = s.walls(s.reservoir.height);
    let mut sim = Simulation::new(
        packing().particles(s.materials.sphere.density),
        sim_walls,
        s.contact_table(),
        s.engine_settings(),
    )
    .unwrap();
    let speeds = |sim: &Simulation| {
        let v: Vec<f64> = sim
            .particles
            .velocity
            .iter()
            .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
            .collect();
        (
            v.iter().sum::<f64>() / v.len() as f64,
            v.iter().copied().fold(0.0, f64::max),
        )
    };
    sim.run_until(1.5).unwrap();
    assert_eq!(sim.len(), 200);
    for p in &sim.particles.position {
        assert!(
            p[0] < s.reservoir.length,
            "a sphere left the closed reservoir: {p:?}"
        );
    }
    // restarted without contact history the packing shifts a little (a rattler rolls and
    // drops for up to about a second: how long depends chaotically on round-off), then rests:
    // mean speed below 0.1 mm/s, none above 1 mm/s
    let (mean, max) = speeds(&sim);
    assert!(
        mean < 1e-4 && max < 1e-3,
        "still moving: mean {mean} m/s, max {max} m/s"
    );
}

#[test]
fn drains_faster_when_steeper_and_when_smoother() {
    let f = [0.3, 0.3, 0.2];
    let a19 = area_after(19.0, f, 0.3);
    let a29 = area_after(29.0, f, 0.3);
    assert!(a29 < a19 - 0.02, "29 deg {a29} vs 19 deg {a19}");
    let rough = area_after(24.0, [0.5, 0.5, 0.3], 0.3);
    let smooth = area_after(24.0, [0.1, 0.1, 0.05], 0.3);
    assert!(
        smooth < rough - 0.02,
        "low friction {smooth} vs high {rough}"
    );
}

#[test]
fn mass_is_conserved_until_the_flume_end_and_no_sphere_crosses_a_wall() {
    let s = scene().with_friction([0.2, 0.15, 0.1]).unwrap();
    let mut sim = simulate::start(&s, packing()).unwrap();
    let end = s.flume_end();
    let mut removed_seen = false;
    while sim.time < 0.6 {
        sim.run_until(sim.time + 0.01).unwrap();
        // every sphere is either in the simulation or was removed past the flume end
        assert_eq!(sim.len() + sim.removed.len(), 200);
        for p in &sim.particles.position {
            assert!(p[1] > 0.0, "below the base: {p:?}");
            assert!(
                p[2] > 0.0 && p[2] < s.reservoir.width,
                "through a sidewall: {p:?}"
            );
            assert!(p[0] > 0.0, "through the rear wall: {p:?}");
            assert!(p[0] <= end, "past the flume end but not removed: {p:?}");
        }
        removed_seen |= !sim.removed.is_empty();
    }
    assert!(
        removed_seen,
        "the test must see spheres leave the flume end"
    );
}

#[test]
fn a_slowly_lifted_gate_holds_the_material_back_longer_than_an_instant_release() {
    let f = [0.3, 0.2, 0.1];
    let instant = area_after(24.0, f, 0.15);
    let mut s = scene().with_friction(f).unwrap();
    s.gate.lift_speed = Some(0.1); // m/s: the opening is 1.5 cm at 0.15 s, about one diameter
    let mut sim = simulate::start(&s, packing()).unwrap();
    let mut probe = AreaProbe::new(&s, &sim);
    sim.run_until(0.15).unwrap();
    let lifted = probe.sample(&sim).area_ratio;
    assert!(
        lifted > instant + 0.02,
        "lifted gate {lifted} vs instant {instant}"
    );
    // the gate rose by its speed times the time
    let gate = sim.walls.iter().find(|w| w.name == "gate").unwrap();
    assert!((gate.origin[1] - 0.1 * sim.time).abs() < 1e-9);
}
