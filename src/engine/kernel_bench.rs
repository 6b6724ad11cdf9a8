//! Micro-benchmark of the batched sphere-sphere contact kernel alone (no gather or scatter),
//! for `examples/kernel_micro.rs`: the lane types stay inside the crate, and the AVX2 build
//! runs only where [`kernel_name`] says the engine would run it.

use super::forces::{kernel, Batch};
use super::lanes::{Lanes, Portable, LANES, V3};
use super::pairs::simd_available;
use crate::contact::{PairKind, PairParams};
use std::time::Instant;

/// The kernel the engine runs on this machine: `"avx2"`, or `"portable"` (no AVX2, or
/// `FLUMECAL_SIMD=portable`).
pub fn kernel_name() -> &'static str {
    if simd_available() {
        "avx2"
    } else {
        "portable"
    }
}

/// One kernel's timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelTiming {
    /// Which lanes: `"portable"` or `"avx2"`.
    pub lanes: &'static str,
    /// Wall time per contact (ns).
    pub ns_per_contact: f64,
    /// Sum of a force component over the runs (the same for both lanes: the same bits).
    pub checksum: f64,
}

fn batches<T: Lanes>() -> Vec<Batch<T>> {
    (0..1000)
        .map(|k| {
            let e = 1e-5 * (k % 7) as f64;
            let v = |x: f64, y: f64| V3([T::splat(x), T::splat(y), T::splat(0.0)]);
            Batch {
                position_i: v(0.0, 0.0),
                position_j: V3([
                    T::from_array(std::array::from_fn(|l| 0.0159 - e - 1e-4 * l as f64)),
                    T::splat(0.001),
                    T::splat(0.0),
                ]),
                velocity_i: v(0.1, 0.01),
                velocity_j: v(0.0, 0.0),
                spin_i: v(0.0, 0.0),
                spin_j: v(1.0, 2.0),
                radius_i: T::splat(0.008),
                radius_j: T::splat(0.008),
                shear: v(0.0, 0.0),
            }
        })
        .collect()
}

#[inline(always)]
fn run<T: Lanes>(p: &PairParams, rounds: usize) -> f64 {
    let mut b = batches::<T>();
    let mut acc = 0.0;
    for _ in 0..rounds {
        for x in b.iter_mut() {
            let o = kernel(x, p, 2e-6, true);
            x.shear = o.shear;
            acc += o.force.0[0].to_array()[0];
        }
    }
    acc
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt,bmi1")]
unsafe fn run_avx(p: &PairParams, rounds: usize) -> f64 {
    run::<super::lanes::Avx>(p, rounds)
}

/// Times `rounds` x 1000 batches of `LANES` contacts of the default sphere-sphere
/// constants (a fixed k_t = 2/7 k_n instead of Mindlin's with `fixed`): the portable lanes,
/// and the AVX2 lanes where the engine runs them.
pub fn kernel_micro(fixed: bool, rounds: usize) -> Vec<KernelTiming> {
    let table = crate::flume::Scene::default().contact_table();
    let mut p = *table.get(PairKind::SphereSphere);
    if fixed {
        p.fixed_tangential_stiffness = p.normal_stiffness * 2.0 / 7.0;
        p.mindlin_coefficient = 0.0;
    }
    let contacts = (rounds * 1000 * LANES).max(1) as f64;
    let time = |lanes: &'static str, f: &dyn Fn() -> f64| {
        let t = Instant::now();
        let checksum = f();
        KernelTiming {
            lanes,
            ns_per_contact: t.elapsed().as_secs_f64() / contacts * 1e9,
            checksum,
        }
    };
    let mut out = vec![time("portable", &|| run::<Portable>(&p, rounds))];
    #[cfg(target_arch = "x86_64")]
    if simd_available() {
        // SAFETY: the CPU has AVX2, POPCNT and BMI1 (`simd_available`).
        out.push(time("avx2", &|| unsafe { run_avx(&p, rounds) }));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_lanes_give_the_same_checksum() {
        let t = kernel_micro(false, 2);
        assert_eq!(t[0].lanes, "portable");
        assert!(t[0].checksum.is_finite() && t[0].checksum != 0.0);
        match t.get(1) {
            Some(avx) => assert_eq!(avx.checksum.to_bits(), t[0].checksum.to_bits()),
            None => eprintln!("skipped the AVX2 lanes: {} kernel here", kernel_name()),
        }
    }
}
