//! Tests of the pair pass: the batched kernel against the scalar contact law, the block sums
//! against a plain pair loop, and the pass's parts and springs.

use super::*;
use crate::contact::{ContactModel, ContactTable, PairInput, PairKind, TangentialStiffness};
use crate::engine::forces::{contact_force, sphere_sphere};
use crate::engine::neighbor::{Grid, NeighborList};
use crate::engine::state::{scale, Particles, Records};
use crate::flume::Scene;
use crate::rng::SplitMix64 as Rng;

#[test]
fn reclaiming_remote_entries_leaves_every_entry_as_it_was() {
    let entries: Vec<Cross> = (0..10)
        .map(|k| Cross {
            sphere: 100 + k,
            force: [k as f64, -0.0, 1.5],
            torque: [0.25, k as f64 * 3.0, -2.0],
        })
        .collect();
    let bits = |v: &[Cross]| {
        v.iter()
            .map(|c| {
                (
                    c.sphere,
                    c.force.map(f64::to_bits),
                    c.torque.map(f64::to_bits),
                )
            })
            .collect::<Vec<_>>()
    };
    // none, some, and more than the room (margin included)
    for last_remote in [0, 3, 6, 10, 50] {
        let mut room = entries.clone();
        reclaim_remote(&mut room, last_remote);
        assert_eq!(bits(&room), bits(&entries), "last_remote {last_remote}");
    }
    reclaim_remote(&mut [], 5);
}

fn params(mindlin: bool) -> PairParams {
    let mut model = ContactModel::default();
    if !mindlin {
        model.tangential = TangentialStiffness::Ratio { ratio: 2.0 / 7.0 };
    }
    let input = PairInput {
        restitution: 0.9,
        friction: 0.3,
    };
    let glass = Scene::default().materials.sphere;
    let table = ContactTable::derive(&model, &glass, &glass, &glass, 0.008, [input; 3]);
    *table.get(PairKind::SphereSphere)
}

/// Random touching pairs: overlaps up to 2 % of the diameter, speeds up to `speed` m/s,
/// spins up to 100 `speed` rad/s, springs up to 5 `speed` N (with `speed` 1: from zero to
/// beyond the Coulomb cap; with 0.01 nearly all stick).
fn random_contact(rng: &mut Rng, speed: f64) -> ([[f64; 3]; 7], [f64; 2]) {
    let mut v = |s: f64| [0, 1, 2].map(|_| s * (2.0 * rng.uniform() - 1.0));
    let r = [0.008, 0.0075];
    let dir = v(1.0);
    let len = dot(dir, dir).sqrt().max(1e-3);
    let dist = (r[0] + r[1]) * (1.0 - 0.02 * 0.5 * (1.0 + dir[0]));
    let pj = scale(dir, dist / len);
    (
        [
            [0.0; 3],
            pj,
            v(speed),
            v(speed),
            v(100.0 * speed),
            v(100.0 * speed),
            v(5.0 * speed),
        ],
        r,
    )
}

/// Batches of random contacts through [`kernel`] against the scalar law, bit for bit;
/// returns the number of batches in which every lane stuck (no Coulomb cap).
fn check_kernel<T: Lanes>(mindlin: bool, speed: f64, mostly_stuck: bool) -> usize {
    let p = params(mindlin);
    let dt = 2e-6;
    let mut rng = Rng::new(7);
    let mut all_stuck = 0;
    for _ in 0..500 {
        let cases: Vec<_> = (0..LANES)
            .map(|_| random_contact(&mut rng, speed))
            .collect();
        let lane = |q: usize| V3::<T>::gather(std::array::from_fn(|l| cases[l].0[q]));
        let batch = Batch {
            position_i: lane(0),
            position_j: lane(1),
            velocity_i: lane(2),
            velocity_j: lane(3),
            spin_i: lane(4),
            spin_j: lane(5),
            radius_i: T::from_array(std::array::from_fn(|l| cases[l].1[0])),
            radius_j: T::from_array(std::array::from_fn(|l| cases[l].1[1])),
            shear: lane(6),
        };
        let out = kernel(&batch, &p, dt, mostly_stuck);
        let (force, shear) = (out.force.scatter(), out.shear.scatter());
        let (ti, tj) = (out.torque_i.scatter(), out.torque_j.scatter());
        let mut stuck = 0;
        for (l, (x, r)) in cases.iter().enumerate() {
            let c = sphere_sphere(x[0], x[1], r[0], r[1], x[2], x[3], x[4], x[5]).unwrap();
            let mut s = x[6];
            let f = contact_force(&c, &p, &mut s, dt);
            // stuck: the tangential force below the Coulomb cap (a capped one equals it)
            let normal = dot(f.force, c.normal);
            let tangential = sub(f.force, scale(c.normal, normal));
            let limit = p.friction * (-normal).max(0.0);
            stuck += (dot(tangential, tangential) < 0.99 * limit * limit) as usize;
            let bits = |v: [f64; 3]| v.map(f64::to_bits);
            assert_eq!(bits(force[l]), bits(f.force), "force, lane {l}");
            assert_eq!(bits(shear[l]), bits(s), "spring, lane {l}");
            assert_eq!(bits(ti[l]), bits(f.torque_first), "torque i, lane {l}");
            assert_eq!(bits(tj[l]), bits(f.torque_second), "torque j, lane {l}");
        }
        all_stuck += (stuck == LANES) as usize;
    }
    all_stuck
}

/// [`check_kernel`] for both tangential models, both cap settings, fast contacts (some
/// batches with a sliding lane: the cap is checked) and slow ones (every lane sticks: the
/// skipped cap is checked).
fn check_all<T: Lanes>() {
    for mindlin in [true, false] {
        for mostly_stuck in [false, true] {
            let fast = check_kernel::<T>(mindlin, 1.0, mostly_stuck);
            assert!(fast < 490, "{fast} of 500 fast batches stuck in every lane");
            let slow = check_kernel::<T>(mindlin, 0.01, mostly_stuck);
            assert!(
                slow > 450,
                "only {slow} of 500 slow batches stuck in every lane"
            );
        }
    }
}

#[test]
fn portable_kernel_matches_the_scalar_contact_law_bit_for_bit() {
    check_all::<Portable>();
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn check_avx() {
    check_all::<Avx>();
}

#[test]
fn avx_kernel_matches_the_scalar_contact_law_bit_for_bit() {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        unsafe { check_avx() };
        return;
    }
    eprintln!("skipped: this CPU has no AVX2; only the portable lanes ran");
}

/// 2.75 blocks of spheres in a loose cubic lattice with jitter (three blocks, many cross
/// pairs), moving and spinning at random, with their candidate pairs holding random
/// springs.
fn jittered_lattice() -> (Particles, NeighborList) {
    let mut rng = Rng::new(3);
    let mut particles = Particles::default();
    let spacing = 0.0158;
    for k in 0..(2 * BLOCK + 3 * BLOCK / 4) as u32 {
        let (a, b, c) = (k % 9, (k / 9) % 9, k / 81);
        let jitter = |rng: &mut Rng| 0.0004 * (2.0 * rng.uniform() - 1.0);
        let x = [a, b, c].map(|q| q as f64 * spacing);
        let x = [
            x[0] + jitter(&mut rng),
            x[1] + jitter(&mut rng),
            x[2] + jitter(&mut rng),
        ];
        particles.push(k, x, 0.008, 2500.0);
        let last = particles.len() - 1;
        particles.velocity[last] = [0, 1, 2].map(|_| 2.0 * rng.uniform() - 1.0);
        particles.spin[last] = [0, 1, 2].map(|_| 50.0 * (2.0 * rng.uniform() - 1.0));
    }
    let mut nl = NeighborList::new(0.0016);
    nl.rebuild(&particles, &[], &mut Grid::default());
    for s in nl.shear.iter_mut() {
        *s = [0, 1, 2].map(|_| 0.01 * (2.0 * rng.uniform() - 1.0));
    }
    (particles, nl)
}

#[test]
fn block_sums_equal_a_plain_pair_loop_across_blocks() {
    let (particles, nl) = jittered_lattice();
    let n = particles.len();
    let mut layout = Layout::default();
    layout.update(&nl.pairs, n, nl.rebuilds);
    assert!(
        layout.cross_count() > 100,
        "{} cross pairs",
        layout.cross_count()
    );
    // the slots the pairs of the first b blocks reach
    for b in 0..=layout.blocks() {
        let want = nl.pairs.iter().filter(|p| (p.i as usize) < b * BLOCK);
        let want = want.map(|p| p.j as usize + 1).max().unwrap_or(0);
        assert_eq!(layout.reach_before(b), want, "block {b}");
    }
    let p = params(true);
    let mass: Vec<f64> = (0..n).map(|k| particles.mass(k)).collect();
    let gravity = [0.0, -9.81, 0.0];
    let mut spheres = Records::default();
    spheres.make(&particles);
    let pass = pass_over(&particles, &spheres, &nl, &layout, &p, &mass, gravity);
    // reference: every pair in order, straight into per-sphere totals
    let mut want_f: Vec<[f64; 3]> = mass.iter().map(|&m| gravity_force(gravity, m)).collect();
    let mut want_t = vec![[0.0; 3]; n];
    let mut want_shear = nl.shear.clone();
    let pr = &particles;
    for (k, pair) in nl.pairs.iter().enumerate() {
        let (i, j) = (pair.i as usize, pair.j as usize);
        let c = sphere_sphere(
            pr.position[i],
            pr.position[j],
            pr.radius[i],
            pr.radius[j],
            pr.velocity[i],
            pr.velocity[j],
            pr.spin[i],
            pr.spin[j],
        );
        match c {
            Some(c) => {
                let f = contact_force(&c, &p, &mut want_shear[k], 2e-6);
                want_f[i] = add(want_f[i], f.force);
                want_f[j] = sub(want_f[j], f.force);
                want_t[i] = add(want_t[i], f.torque_first);
                want_t[j] = add(want_t[j], f.torque_second);
            }
            None => want_shear[k] = [0.0; 3],
        }
    }
    let mut two = Vec::new();
    layout.cuts(2, &mut two);
    for cuts in [vec![0, layout.blocks()], two] {
        let mut out = Outputs::new(&layout, &nl.shear, n);
        assert_eq!(out.masks.len(), layout.mask_count());
        pass.run(out.of(&layout, 0..layout.blocks(), 0..n), &cuts);
        let Outputs {
            shear,
            cross,
            cross_len,
            mut force,
            mut torque,
            ..
        } = out;
        let touching_cross: u32 = cross_len.iter().flatten().sum();
        assert!(touching_cross > 100, "{cross_len:?} touching cross pairs");
        // in the parts of the pass, as the threads would add them
        let mut rest = (&mut force[..], &mut torque[..]);
        for w in cuts.windows(2) {
            let len = ((w[1] - w[0]) * BLOCK).min(rest.0.len());
            let (f, f_rest) = rest.0.split_at_mut(len);
            let (t, t_rest) = rest.1.split_at_mut(len);
            let all = CrossLists {
                from: 0,
                entries: &cross,
                len: &cross_len,
            };
            add_cross(all, &layout.cross_start, w[0] * BLOCK, w[0] * BLOCK, f, t);
            rest = (f_rest, t_rest);
        }
        for s in 0..n {
            // the same terms in another order: equal to round-off
            for a in 0..3 {
                let scale_f = 1e-12 * (1.0 + want_f[s][a].abs());
                assert!((force[s][a] - want_f[s][a]).abs() < scale_f, "force {s}");
                let scale_t = 1e-12 * (1e-3 + want_t[s][a].abs());
                assert!((torque[s][a] - want_t[s][a]).abs() < scale_t, "torque {s}");
            }
        }
        for (k, (a, b)) in shear.iter().zip(&want_shear).enumerate() {
            assert_eq!(a.map(|x| x == 0.0), b.map(|x| x == 0.0), "pair {k}");
            for q in 0..3 {
                assert!((a[q] - b[q]).abs() <= 1e-15 * b[q].abs(), "pair {k}");
            }
        }
    }
}

/// [`jittered_lattice`] (its spheres with their records) with its layout, Mindlin contact
/// constants and masses of 20 g.
fn lattice_setup() -> (Lattice, NeighborList, Layout, PairParams, Vec<f64>) {
    let (particles, nl) = jittered_lattice();
    let n = particles.len();
    let mut layout = Layout::default();
    layout.update(&nl.pairs, n, nl.rebuilds);
    let mut spheres = Records::default();
    spheres.make(&particles);
    let lattice = Lattice { particles, spheres };
    (lattice, nl, layout, params(true), vec![0.02; n])
}

/// Gravity of the lattice tests (m/s^2).
const DOWN: [f64; 3] = [0.0, -9.81, 0.0];

/// Spheres and their [x, y, z, r] records.
struct Lattice {
    particles: Particles,
    spheres: Records,
}

/// A pass over the spheres `particles` and the pairs of `nl` with `layout`, contact
/// constants `p`, masses `mass` (kg) and `gravity` (m/s^2), all slots given, dt = 2 us.
fn pass_over<'a>(
    particles: &'a Particles,
    spheres: &'a [[f64; 4]],
    nl: &'a NeighborList,
    layout: &'a Layout,
    p: &'a PairParams,
    mass: &'a [f64],
    gravity: [f64; 3],
) -> PairPass<'a> {
    PairPass {
        base: 0,
        spheres,
        velocity: &particles.velocity,
        spin: &particles.spin,
        mass,
        gravity,
        pairs: &nl.pairs,
        layout,
        params: p,
        dt: 2e-6,
    }
}

/// The outputs of a pair pass over `cuts`.
struct Outputs {
    shear: Vec<[f64; 3]>,
    cross: Vec<Cross>,
    cross_len: Vec<[u32; 2]>,
    force: Vec<[f64; 3]>,
    torque: Vec<[f64; 3]>,
    masks: Vec<u16>,
}

impl Outputs {
    fn new(layout: &Layout, shear: &[[f64; 3]], n: usize) -> Self {
        let mut masks = Vec::new();
        touch_masks(layout, shear, &mut masks);
        Outputs {
            shear: shear.to_vec(),
            cross: vec![Cross::default(); layout.cross_count()],
            cross_len: vec![[0; 2]; layout.blocks()],
            force: vec![[0.0; 3]; n],
            torque: vec![[0.0; 3]; n],
            masks,
        }
    }

    /// The outputs of blocks `blocks` (slots `slots`).
    fn of(&mut self, layout: &Layout, blocks: Range<usize>, slots: Range<usize>) -> PairSums<'_> {
        PairSums {
            shear: &mut self.shear[layout.pair_range(blocks.clone())],
            cross: &mut self.cross[layout.cross_range(blocks.clone())],
            cross_len: &mut self.cross_len[blocks.clone()],
            force: &mut self.force[slots.clone()],
            torque: &mut self.torque[slots],
            masks: &mut self.masks[layout.mask_range(blocks)],
        }
    }
}

#[test]
fn portable_and_avx_lanes_give_the_same_pass_bit_for_bit() {
    if !cpu_has_avx2() {
        eprintln!("skipped: this CPU has no AVX2; only the portable lanes ran");
        return;
    }
    let (lattice, nl, layout, p, mass) = lattice_setup();
    let Lattice { particles, spheres } = &lattice;
    let n = particles.len();
    let pass = pass_over(particles, spheres, &nl, &layout, &p, &mass, DOWN);
    let run = |simd: bool| {
        let mut out = Outputs::new(&layout, &nl.shear, n);
        let blocks = 0..layout.blocks();
        pass.run_part(blocks.clone(), out.of(&layout, blocks, 0..n), n, simd);
        out
    };
    let (portable, avx) = (run(false), run(true));
    let touching = avx.masks.iter().map(|m| m.count_ones()).sum::<u32>();
    assert!(touching > 500, "{touching} touching pairs");
    assert_eq!(portable.force, avx.force);
    assert_eq!(portable.torque, avx.torque);
    assert_eq!(portable.shear, avx.shear);
    assert_eq!(portable.masks, avx.masks);
    assert_eq!(portable.cross_len, avx.cross_len);
}

#[test]
fn parts_given_only_the_slots_they_read_compute_what_the_whole_pass_does() {
    let (lattice, nl, layout, p, mass) = lattice_setup();
    let Lattice { particles, spheres } = &lattice;
    let n = particles.len();
    let pass = pass_over(particles, spheres, &nl, &layout, &p, &mass, DOWN);
    // one part per block: each reads slots of the next block
    let cuts: Vec<usize> = (0..=layout.blocks()).collect();
    let mut whole = Outputs::new(&layout, &nl.shear, n);
    pass.run(whole.of(&layout, 0..layout.blocks(), 0..n), &cuts);
    let mut parts = Outputs::new(&layout, &nl.shear, n);
    for w in cuts.windows(2) {
        let (blocks, first, end) = (w[0]..w[1], w[0] * BLOCK, (w[1] * BLOCK).min(n));
        let reads = first..layout.reach_before(w[1]).max(end).min(n);
        assert!(
            reads.end > end || w[1] == layout.blocks(),
            "block {} reads no later slot",
            w[0]
        );
        let (x, v, s) = (
            &spheres[reads.clone()],
            &particles.velocity[reads.clone()],
            &particles.spin[reads.clone()],
        );
        // one slot short of what the pairs read: refused
        let short = std::panic::catch_unwind(|| {
            let mut copy = Outputs::new(&layout, &nl.shear, n);
            let cut = x.len() - 1;
            pass.with_spheres(first, &x[..cut], &v[..cut], &s[..cut])
                .run_blocks(
                    blocks.clone(),
                    copy.of(&layout, blocks.clone(), first..end),
                    end,
                );
        });
        assert!(short.is_err(), "block {} ran without its last slot", w[0]);
        pass.with_spheres(first, x, v, s).run_blocks(
            blocks.clone(),
            parts.of(&layout, blocks, first..end),
            end,
        );
    }
    assert_eq!(parts.force, whole.force);
    assert_eq!(parts.torque, whole.torque);
    assert_eq!(parts.shear, whole.shear);
    assert_eq!(parts.masks, whole.masks);
    assert_eq!(parts.cross_len, whole.cross_len);
    let entry = |c: &Cross| (c.sphere, c.force, c.torque);
    let touching: u32 = whole.cross_len.iter().flatten().sum();
    assert!(touching > 100, "{touching} touching cross pairs");
    for (a, b) in parts.cross.iter().zip(&whole.cross) {
        assert_eq!(entry(a), entry(b));
    }
}

#[test]
fn a_pass_forgets_the_springs_of_contacts_that_opened_since_the_last() {
    // spheres in a jittered lattice, touching with zero springs: pass 1 sets the springs
    // of the touching pairs; then the lattice is stretched by 0.5 % so that some contacts
    // open, and pass 2 runs with pass 1's masks. Its springs must equal those of a pass 2
    // whose masks are found from the springs (the test every spring used to get): zero
    // where a contact opened, the contact law where it held.
    let mut rng = Rng::new(9);
    let mut particles = Particles::default();
    for k in 0..(2 * BLOCK + BLOCK / 2) as u32 {
        let (a, b, c) = (k % 9, (k / 9) % 9, k / 81);
        let x = [a, b, c].map(|q| q as f64 * 0.0159 + 0.0002 * (2.0 * rng.uniform() - 1.0));
        particles.push(k, x, 0.008, 2500.0);
        let last = particles.len() - 1;
        particles.velocity[last] = [0, 1, 2].map(|_| 0.2 * (2.0 * rng.uniform() - 1.0));
    }
    let mut nl = NeighborList::new(0.0016);
    nl.rebuild(&particles, &[], &mut Grid::default());
    let n = particles.len();
    let mut layout = Layout::default();
    layout.update(&nl.pairs, n, nl.rebuilds);
    let p = params(true);
    let mass: Vec<f64> = (0..n).map(|k| particles.mass(k)).collect();
    let pass = |particles: &Particles, shear: &mut Vec<[f64; 3]>, masks: &mut Vec<u16>| {
        let mut cross = vec![Cross::default(); layout.cross_count()];
        let mut cross_len = vec![[0; 2]; layout.blocks()];
        let (mut force, mut torque) = (vec![[0.0; 3]; n], vec![[0.0; 3]; n]);
        let mut spheres = Records::default();
        spheres.make(particles);
        let run = pass_over(particles, &spheres, &nl, &layout, &p, &mass, [0.0; 3]);
        let out = PairSums {
            shear,
            cross: &mut cross,
            cross_len: &mut cross_len,
            force: &mut force,
            torque: &mut torque,
            masks,
        };
        run.run(out, &[0, layout.blocks()]);
    };
    let touching = |particles: &Particles| -> Vec<bool> {
        let x = &particles.position;
        nl.pairs
            .iter()
            .map(|q| {
                let d = sub(x[q.j as usize], x[q.i as usize]);
                dot(d, d) < 0.016 * 0.016
            })
            .collect()
    };
    let mut shear = nl.shear.clone();
    let mut masks = Vec::new();
    touch_masks(&layout, &shear, &mut masks);
    pass(&particles, &mut shear, &mut masks);
    let before = touching(&particles);
    for x in particles.position.iter_mut() {
        *x = x.map(|c| c * 1.005);
    }
    let after = touching(&particles);
    let opened = before
        .iter()
        .zip(&after)
        .filter(|(b, a)| **b && !**a)
        .count();
    let held = before
        .iter()
        .zip(&after)
        .filter(|(b, a)| **b && **a)
        .count();
    assert!(opened > 50 && held > 50, "{opened} opened, {held} held");
    let mut from_springs = shear.clone();
    let mut masks_from_springs = Vec::new();
    touch_masks(&layout, &from_springs, &mut masks_from_springs);
    pass(&particles, &mut shear, &mut masks);
    pass(&particles, &mut from_springs, &mut masks_from_springs);
    for (k, (a, b)) in shear.iter().zip(&from_springs).enumerate() {
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "pair {k}");
        if before[k] && !after[k] {
            assert_eq!(a.map(f64::to_bits), [0; 3], "pair {k} opened");
        }
        if after[k] {
            assert!(*a != [0.0; 3], "pair {k} touching");
        }
    }
    assert_eq!(masks, masks_from_springs);
}
