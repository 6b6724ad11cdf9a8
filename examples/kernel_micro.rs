//! Micro-benchmark of the batched sphere-sphere contact kernel alone (no gather or scatter):
//! `cargo run --release --example kernel_micro [fixed]` prints nanoseconds per contact for the
//! portable lanes and, where the engine runs them (AVX2, and no `FLUMECAL_SIMD=portable`), the
//! AVX2 lanes; `fixed` uses a fixed k_t instead of Mindlin's.
use flumecal::engine::kernel_bench::kernel_micro;

fn main() {
    let fixed = std::env::args().nth(1).as_deref() == Some("fixed");
    for t in kernel_micro(fixed, 2000) {
        println!(
            "{}: {:.2} ns per contact (checksum {:e})",
            t.lanes, t.ns_per_contact, t.checksum
        );
    }
}
