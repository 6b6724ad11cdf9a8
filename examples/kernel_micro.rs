//! Micro-benchmark of the batched sphere-sphere contact kernel alone (no gather or scatter):
//! `cargo run --release --example kernel_micro [fixed]` prints nanoseconds per contact for the
//! portable lanes and, where the CPU has AVX2, the AVX lanes; `fixed` uses a fixed k_t instead
//! of Mindlin's.
use flumecal::contact::{PairKind, PairParams};
#[cfg(target_arch = "x86_64")]
use flumecal::engine::lanes::Avx;
use flumecal::engine::lanes::{Lanes, Portable, LANES, V3};
use flumecal::engine::pairs::{kernel, Batch};
use std::time::Instant;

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
fn run<T: Lanes>(b: &mut [Batch<T>], p: &PairParams, n: usize) -> f64 {
    let mut acc = 0.0;
    for _ in 0..n {
        for x in b.iter_mut() {
            let o = kernel(x, p, 2e-6, true);
            x.shear = o.shear;
            acc += o.force.0[0].to_array()[0];
        }
    }
    acc
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_avx(b: &mut [Batch<Avx>], p: &PairParams, n: usize) -> f64 {
    run(b, p, n)
}

fn time(name: &str, f: impl FnOnce() -> f64, contacts: usize) {
    let t = Instant::now();
    let acc = f();
    let dt = t.elapsed().as_secs_f64();
    println!(
        "{name}: {:.2} ns per contact (checksum {acc:e})",
        dt / contacts as f64 * 1e9
    );
}

fn main() {
    let table = flumecal::flume::Scene::default().contact_table();
    let mut p = *table.get(PairKind::SphereSphere);
    if std::env::args().nth(1).as_deref() == Some("fixed") {
        p.fixed_tangential_stiffness = p.normal_stiffness * 2.0 / 7.0;
        p.mindlin_coefficient = 0.0;
    }
    let n = 2000;
    let contacts = n * 1000 * LANES;
    let mut portable = batches::<Portable>();
    time("portable", || run(&mut portable, &p, n), contacts);
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        let mut avx = batches::<Avx>();
        // SAFETY: the CPU has AVX2.
        time("avx2", || unsafe { run_avx(&mut avx, &p, n) }, contacts);
    }
}
