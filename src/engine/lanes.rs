//! Fixed-width lane types for the batched contact kernel: a [`Lanes`] value holds one `f64` per
//! contact of a batch, a [`V3`] a 3-vector per contact. The same types carry the data moves of
//! the passes around the kernel: the scan's hits ([`Lanes::push_hits`]), the spheres' records
//! ([`Lanes::gather_rows`]), and the kick and drift of four spheres' vectors stored one after
//! the other ([`Lanes::load`], [`Lanes::store`], [`Lanes::spread3`]).
//!
//! Two implementations with identical results: [`Portable`] (plain arrays, any CPU) and, on
//! x86-64, [`Avx`] (AVX intrinsics, used only after the CPU has been checked at run time).
//! Every operation is the plain IEEE operation lane by lane (no fused multiply-add, no
//! reassociation, `max` and the comparisons defined as the x86 instructions define them), so a
//! run gives the same numbers whichever implementation the CPU gets.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Contacts per batch (a multiple of 4: whole AVX registers).
pub const LANES: usize = 4;

/// One `f64` per lane.
pub trait Lanes:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// The same value in every lane.
    fn splat(x: f64) -> Self;
    /// Lane l holds `a[l]`.
    fn from_array(a: [f64; LANES]) -> Self;
    /// The lanes as an array.
    fn to_array(self) -> [f64; LANES];
    /// Square root per lane.
    fn sqrt(self) -> Self;
    /// Per lane: `self` if self > o, else `o` (the x86 `maxpd` rule; `o` when either is NaN).
    fn max(self, o: Self) -> Self;
    /// Per lane: `yes` where a > b, else `no`.
    fn where_gt(a: Self, b: Self, yes: Self, no: Self) -> Self;
    /// True if a > b in any lane (false in a lane where either is NaN).
    fn any_gt(a: Self, b: Self) -> bool;
    /// Bit l set where a > b in lane l (not where either is NaN).
    fn gt_bits(a: Self, b: Self) -> u32;
    /// Per lane: `yes` where a != b (true when either is NaN), else `no`.
    fn where_ne(a: Self, b: Self, yes: Self, no: Self) -> Self;
    /// Per lane: `yes` where a == b, else `no`.
    fn where_eq(a: Self, b: Self, yes: Self, no: Self) -> Self;
    /// Per lane: the initial guess of [`crate::contact::fast_cbrt`] (bit pattern / 3 plus a
    /// magic constant), for x > 0 normal.
    fn cbrt_guess(self) -> Self;
    /// True if any lane is not zero and outside the normal range [MIN_POSITIVE, MAX].
    fn any_abnormal(self) -> bool;
    /// Writes `first + l` for each lane l whose bit is set in `bits` (as [`Lanes::gt_bits`]
    /// gives them) to `out`, in lane order, and returns how many it wrote. It writes at most
    /// [`LANES`] values in all (those after the count mean nothing).
    ///
    /// # Safety
    /// `out` must be valid for writes of [`LANES`] `u32`.
    unsafe fn push_hits(bits: u32, first: u32, out: *mut u32) -> usize;
    /// Lane l of output k holds `rows[l][k]`.
    ///
    /// # Safety
    /// Each pointer must be valid for a read of four `f64`.
    unsafe fn gather_rows(rows: [*const [f64; 4]; LANES]) -> [Self; 4];
    /// The [`LANES`] `f64` from `p` on.
    ///
    /// # Safety
    /// `p` must be valid for reads of [`LANES`] `f64`.
    unsafe fn load(p: *const f64) -> Self;
    /// Writes the lanes to the [`LANES`] `f64` from `p` on.
    ///
    /// # Safety
    /// `p` must be valid for writes of [`LANES`] `f64`.
    unsafe fn store(self, p: *mut f64);
    /// Each lane three times in a row, over three values: lane l of output k is lane
    /// (k * [`LANES`] + l) / 3 (a per-sphere factor spread over the x, y, z of [`LANES`]
    /// spheres' vectors stored one after the other).
    fn spread3(self) -> [Self; 3];
}

/// [`crate::contact::fast_cbrt`] per lane, bit for bit (the same operations in each lane).
#[inline(always)]
pub fn cbrt<T: Lanes>(x: T) -> T {
    let mut y = x.cbrt_guess();
    let two = T::splat(2.0);
    for _ in 0..2 {
        let y3 = y * y * y;
        y = y * ((y3 + two * x) / (two * y3 + x));
    }
    let zero = T::splat(0.0);
    y = T::where_eq(x, zero, x, y);
    if x.any_abnormal() {
        let (xs, mut ys) = (x.to_array(), y.to_array());
        for l in 0..LANES {
            if xs[l] != 0.0 && !(f64::MIN_POSITIVE..=f64::MAX).contains(&xs[l]) {
                ys[l] = xs[l].cbrt();
            }
        }
        y = T::from_array(ys);
    }
    y
}

/// Plain arrays: works on every CPU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Portable(pub [f64; LANES]);

macro_rules! portable_op {
    ($trait:ident, $method:ident, $op:tt) => {
        impl $trait for Portable {
            type Output = Portable;
            #[inline(always)]
            fn $method(self, o: Portable) -> Portable {
                Portable(std::array::from_fn(|l| self.0[l] $op o.0[l]))
            }
        }
    };
}
portable_op!(Add, add, +);
portable_op!(Sub, sub, -);
portable_op!(Mul, mul, *);
portable_op!(Div, div, /);

impl Neg for Portable {
    type Output = Portable;
    #[inline(always)]
    fn neg(self) -> Portable {
        Portable(self.0.map(|x| -x))
    }
}

impl Portable {
    /// Per lane: `yes` where `test(a, b)`, else `no`.
    #[inline(always)]
    fn pick(a: Self, b: Self, yes: Self, no: Self, test: impl Fn(f64, f64) -> bool) -> Self {
        Portable(std::array::from_fn(|l| {
            if test(a.0[l], b.0[l]) {
                yes.0[l]
            } else {
                no.0[l]
            }
        }))
    }
}

impl Lanes for Portable {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        Portable([x; LANES])
    }
    #[inline(always)]
    fn from_array(a: [f64; LANES]) -> Self {
        Portable(a)
    }
    #[inline(always)]
    fn to_array(self) -> [f64; LANES] {
        self.0
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Portable(self.0.map(f64::sqrt))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        Portable::pick(self, o, self, o, |x, y| x > y)
    }
    #[inline(always)]
    fn where_gt(a: Self, b: Self, yes: Self, no: Self) -> Self {
        Portable::pick(a, b, yes, no, |x, y| x > y)
    }
    #[inline(always)]
    fn any_gt(a: Self, b: Self) -> bool {
        (0..LANES).any(|l| a.0[l] > b.0[l])
    }
    #[inline(always)]
    fn gt_bits(a: Self, b: Self) -> u32 {
        (0..LANES).fold(0, |bits, l| bits | ((a.0[l] > b.0[l]) as u32) << l)
    }
    #[inline(always)]
    fn where_ne(a: Self, b: Self, yes: Self, no: Self) -> Self {
        Portable::pick(a, b, yes, no, |x, y| x != y)
    }
    #[inline(always)]
    fn where_eq(a: Self, b: Self, yes: Self, no: Self) -> Self {
        Portable::pick(a, b, yes, no, |x, y| x == y)
    }
    #[inline(always)]
    fn cbrt_guess(self) -> Self {
        Portable(self.0.map(crate::contact::cbrt_guess))
    }
    #[inline(always)]
    fn any_abnormal(self) -> bool {
        self.0
            .iter()
            .any(|&x| x != 0.0 && !(f64::MIN_POSITIVE..=f64::MAX).contains(&x))
    }
    #[inline(always)]
    unsafe fn push_hits(bits: u32, first: u32, out: *mut u32) -> usize {
        let mut count = 0;
        for l in 0..LANES {
            // SAFETY: count <= l < LANES (the contract).
            unsafe { *out.add(count) = first + l as u32 };
            count += ((bits >> l) & 1) as usize;
        }
        count
    }
    #[inline(always)]
    unsafe fn gather_rows(rows: [*const [f64; 4]; LANES]) -> [Self; 4] {
        // SAFETY: the contract.
        let rows = rows.map(|r| unsafe { *r });
        std::array::from_fn(|k| Portable(std::array::from_fn(|l| rows[l][k])))
    }
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        // SAFETY: the contract.
        Portable(std::array::from_fn(|l| unsafe { *p.add(l) }))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f64) {
        for l in 0..LANES {
            // SAFETY: the contract.
            unsafe { *p.add(l) = self.0[l] };
        }
    }
    #[inline(always)]
    fn spread3(self) -> [Self; 3] {
        std::array::from_fn(|k| Portable(std::array::from_fn(|l| self.0[(k * LANES + l) / 3])))
    }
}

#[cfg(target_arch = "x86_64")]
pub use avx::Avx;

#[cfg(target_arch = "x86_64")]
mod avx {
    //! AVX intrinsics. Every function here is `#[inline(always)]` and is only ever inlined into
    //! a function compiled with `#[target_feature(enable = "avx2,popcnt,bmi1")]` (or just
    //! `avx2`) that runs after the CPU has been checked (see `super::super::pairs`); that is what
    //! makes the `unsafe` blocks sound.

    use super::{Lanes, LANES};
    use crate::contact::CBRT_MAGIC;
    use std::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Neg, Sub};

    /// AVX registers per batch.
    const REGS: usize = LANES / 4;

    /// [`LANES`] `f64` lanes in AVX registers of four.
    #[derive(Debug, Clone, Copy)]
    pub struct Avx([__m256d; REGS]);

    /// Applies a two-operand intrinsic register by register.
    macro_rules! both {
        ($f:expr, $a:expr, $b:expr) => {
            Avx(std::array::from_fn(|r| $f($a.0[r], $b.0[r])))
        };
    }

    macro_rules! avx_op {
        ($trait:ident, $method:ident, $intrinsic:ident) => {
            impl $trait for Avx {
                type Output = Avx;
                #[inline(always)]
                fn $method(self, o: Avx) -> Avx {
                    // SAFETY: see the module doc.
                    unsafe { both!($intrinsic, self, o) }
                }
            }
        };
    }
    avx_op!(Add, add, _mm256_add_pd);
    avx_op!(Sub, sub, _mm256_sub_pd);
    avx_op!(Mul, mul, _mm256_mul_pd);
    avx_op!(Div, div, _mm256_div_pd);

    impl Neg for Avx {
        type Output = Avx;
        #[inline(always)]
        fn neg(self) -> Avx {
            // flips the sign bit, as scalar negation does
            // SAFETY: see the module doc.
            unsafe { both!(_mm256_xor_pd, self, Avx::splat(-0.0)) }
        }
    }

    const _: () = assert!(LANES % 4 == 0);

    /// `yes` where the mask lane is all ones, else `no`.
    #[inline(always)]
    fn blend(mask: [__m256d; REGS], yes: Avx, no: Avx) -> Avx {
        // SAFETY: see the module doc.
        unsafe {
            Avx(std::array::from_fn(|r| {
                _mm256_blendv_pd(no.0[r], yes.0[r], mask[r])
            }))
        }
    }

    impl Lanes for Avx {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            // SAFETY: see the module doc.
            unsafe { Avx([_mm256_set1_pd(x); REGS]) }
        }
        #[inline(always)]
        fn from_array(a: [f64; LANES]) -> Self {
            // SAFETY: see the module doc.
            unsafe {
                Avx(std::array::from_fn(|r| {
                    _mm256_setr_pd(a[4 * r], a[4 * r + 1], a[4 * r + 2], a[4 * r + 3])
                }))
            }
        }
        #[inline(always)]
        fn to_array(self) -> [f64; LANES] {
            let mut a = [0.0; LANES];
            // SAFETY: see the module doc; `a` has room for four f64 per register.
            unsafe {
                for r in 0..REGS {
                    _mm256_storeu_pd(a.as_mut_ptr().add(4 * r), self.0[r]);
                }
            }
            a
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            // SAFETY: see the module doc.
            unsafe {
                let mut out = self;
                for r in 0..REGS {
                    out.0[r] = _mm256_sqrt_pd(self.0[r]);
                }
                out
            }
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            // SAFETY: see the module doc.
            unsafe { both!(_mm256_max_pd, self, o) }
        }
        #[inline(always)]
        fn where_gt(a: Self, b: Self, yes: Self, no: Self) -> Self {
            // SAFETY: see the module doc.
            unsafe { blend(both!(_mm256_cmp_pd::<_CMP_GT_OQ>, a, b).0, yes, no) }
        }
        #[inline(always)]
        fn any_gt(a: Self, b: Self) -> bool {
            let mut any = 0;
            for r in 0..REGS {
                // SAFETY: see the module doc.
                any |= unsafe { _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(a.0[r], b.0[r])) };
            }
            any != 0
        }
        #[inline(always)]
        fn gt_bits(a: Self, b: Self) -> u32 {
            let mut bits = 0;
            for r in 0..REGS {
                // SAFETY: see the module doc.
                let m = unsafe { _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(a.0[r], b.0[r])) };
                bits |= (m as u32) << (4 * r);
            }
            bits
        }
        #[inline(always)]
        fn where_ne(a: Self, b: Self, yes: Self, no: Self) -> Self {
            // SAFETY: see the module doc.
            unsafe { blend(both!(_mm256_cmp_pd::<_CMP_NEQ_UQ>, a, b).0, yes, no) }
        }
        #[inline(always)]
        fn where_eq(a: Self, b: Self, yes: Self, no: Self) -> Self {
            // SAFETY: see the module doc.
            unsafe { blend(both!(_mm256_cmp_pd::<_CMP_EQ_OQ>, a, b).0, yes, no) }
        }
        #[inline(always)]
        fn cbrt_guess(self) -> Self {
            let mut out = self;
            for r in 0..REGS {
                out.0[r] = cbrt_guess4(self.0[r]);
            }
            out
        }
        #[inline(always)]
        fn any_abnormal(self) -> bool {
            let mut any = false;
            for r in 0..REGS {
                any |= abnormal4(self.0[r]);
            }
            any
        }
        #[inline(always)]
        unsafe fn push_hits(bits: u32, first: u32, out: *mut u32) -> usize {
            let mut count = 0;
            for r in 0..REGS {
                let set = ((bits >> (4 * r)) & 15) as usize;
                // SAFETY: see the module doc; count + 4 <= 4 (r + 1) <= LANES values are
                // written (the contract).
                unsafe {
                    let lanes = _mm_cvtepu8_epi32(_mm_cvtsi32_si128(SET_LANES[set] as i32));
                    let hits = _mm_add_epi32(lanes, _mm_set1_epi32((first + 4 * r as u32) as i32));
                    _mm_storeu_si128(out.add(count) as *mut __m128i, hits);
                }
                count += set.count_ones() as usize;
            }
            count
        }
        #[inline(always)]
        unsafe fn gather_rows(rows: [*const [f64; 4]; LANES]) -> [Self; 4] {
            let mut out = [Avx::splat(0.0); 4];
            for r in 0..REGS {
                // SAFETY: see the module doc and the contract.
                unsafe {
                    let row = |l: usize| _mm256_loadu_pd(rows[4 * r + l] as *const f64);
                    let (a, b, c, d) = (row(0), row(1), row(2), row(3));
                    // [x0 x1 z0 z1], [y0 y1 w0 w1], [x2 x3 z2 z3], [y2 y3 w2 w3]
                    let (ab_lo, ab_hi) = (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b));
                    let (cd_lo, cd_hi) = (_mm256_unpacklo_pd(c, d), _mm256_unpackhi_pd(c, d));
                    out[0].0[r] = _mm256_permute2f128_pd::<0x20>(ab_lo, cd_lo);
                    out[1].0[r] = _mm256_permute2f128_pd::<0x20>(ab_hi, cd_hi);
                    out[2].0[r] = _mm256_permute2f128_pd::<0x31>(ab_lo, cd_lo);
                    out[3].0[r] = _mm256_permute2f128_pd::<0x31>(ab_hi, cd_hi);
                }
            }
            out
        }
        #[inline(always)]
        unsafe fn load(p: *const f64) -> Self {
            // SAFETY: see the module doc and the contract.
            unsafe { Avx(std::array::from_fn(|r| _mm256_loadu_pd(p.add(4 * r)))) }
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f64) {
            for r in 0..REGS {
                // SAFETY: see the module doc and the contract.
                unsafe { _mm256_storeu_pd(p.add(4 * r), self.0[r]) };
            }
        }
        #[inline(always)]
        fn spread3(self) -> [Self; 3] {
            if REGS != 1 {
                let a = self.to_array();
                return std::array::from_fn(|k| {
                    Avx::from_array(std::array::from_fn(|l| a[(k * LANES + l) / 3]))
                });
            }
            let x = self.0[0];
            // SAFETY: see the module doc.
            unsafe {
                [
                    // lanes 0 0 0 1, 1 1 2 2, 2 3 3 3
                    Avx([_mm256_permute4x64_pd::<0b01_00_00_00>(x); REGS]),
                    Avx([_mm256_permute4x64_pd::<0b10_10_01_01>(x); REGS]),
                    Avx([_mm256_permute4x64_pd::<0b11_11_11_10>(x); REGS]),
                ]
            }
        }
    }

    /// For each 4-bit mask, the positions of its set bits in increasing order, one per byte
    /// from the lowest (the bytes past the count are 0).
    const SET_LANES: [u32; 16] = {
        let mut table = [0u32; 16];
        let mut mask = 0;
        while mask < 16 {
            let (mut bit, mut count) = (0, 0);
            while bit < 4 {
                if mask & (1 << bit) != 0 {
                    table[mask] |= bit << (8 * count);
                    count += 1;
                }
                bit += 1;
            }
            mask += 1;
        }
        table
    };

    /// contact::cbrt_guess of four lanes, with the same steps: (bits >> 11) to f64 exactly
    /// via the 2^52 trick, multiply by 1/3, round to an integer via 2^52 again, shift back,
    /// add the magic constant.
    #[inline(always)]
    fn cbrt_guess4(x: __m256d) -> __m256d {
        // SAFETY: see the module doc.
        unsafe {
            let two52 = _mm256_set1_pd(4_503_599_627_370_496.0);
            let two52_bits = _mm256_castpd_si256(two52);
            let high = _mm256_srli_epi64::<11>(_mm256_castpd_si256(x));
            let as_float = _mm256_sub_pd(
                _mm256_castsi256_pd(_mm256_or_si256(high, two52_bits)),
                two52,
            );
            let third = _mm256_add_pd(_mm256_mul_pd(as_float, _mm256_set1_pd(1.0 / 3.0)), two52);
            let q = _mm256_sub_epi64(_mm256_castpd_si256(third), two52_bits);
            let bits = _mm256_add_epi64(
                _mm256_slli_epi64::<11>(q),
                _mm256_set1_epi64x(CBRT_MAGIC as i64),
            );
            _mm256_castsi256_pd(bits)
        }
    }

    /// True if any of four lanes is neither zero nor a positive normal number.
    #[inline(always)]
    fn abnormal4(x: __m256d) -> bool {
        // SAFETY: see the module doc.
        unsafe {
            let normal = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(x, _mm256_set1_pd(f64::MIN_POSITIVE)),
                _mm256_cmp_pd::<_CMP_LE_OQ>(x, _mm256_set1_pd(f64::MAX)),
            );
            let zero = _mm256_cmp_pd::<_CMP_EQ_OQ>(x, _mm256_setzero_pd());
            _mm256_movemask_pd(_mm256_or_pd(normal, zero)) != 0b1111
        }
    }
}

/// A 3-vector per lane, stored by component.
#[derive(Debug, Clone, Copy)]
pub struct V3<T>(pub [T; 3]);

impl<T: Lanes> Add for V3<T> {
    type Output = V3<T>;
    #[inline(always)]
    fn add(self, o: V3<T>) -> V3<T> {
        V3([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
}

impl<T: Lanes> Sub for V3<T> {
    type Output = V3<T>;
    #[inline(always)]
    fn sub(self, o: V3<T>) -> V3<T> {
        V3([self.0[0] - o.0[0], self.0[1] - o.0[1], self.0[2] - o.0[2]])
    }
}

impl<T: Lanes> V3<T> {
    /// Zero in every lane.
    #[inline(always)]
    pub fn zero() -> Self {
        V3([T::splat(0.0); 3])
    }

    /// Lane l holds `v[l]`.
    #[inline(always)]
    pub fn gather(v: [[f64; 3]; LANES]) -> Self {
        V3(std::array::from_fn(|a| {
            T::from_array(std::array::from_fn(|l| v[l][a]))
        }))
    }

    /// The vectors of all lanes.
    #[inline(always)]
    pub fn scatter(self) -> [[f64; 3]; LANES] {
        let [x, y, z] = self.0.map(T::to_array);
        std::array::from_fn(|l| [x[l], y[l], z[l]])
    }

    /// a . b, summed x + y + z as [`super::state::dot`].
    #[inline(always)]
    pub fn dot(self, o: Self) -> T {
        self.0[0] * o.0[0] + self.0[1] * o.0[1] + self.0[2] * o.0[2]
    }

    /// a x b, as [`super::state::cross`].
    #[inline(always)]
    pub fn cross(self, o: Self) -> Self {
        let (a, b) = (self.0, o.0);
        V3([
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ])
    }

    /// s a per lane.
    #[inline(always)]
    pub fn scale(self, s: T) -> Self {
        V3([self.0[0] * s, self.0[1] * s, self.0[2] * s])
    }

    /// Per lane: `yes` where a > b, else `no`.
    #[inline(always)]
    pub fn where_gt(a: T, b: T, yes: Self, no: Self) -> Self {
        V3(std::array::from_fn(|k| {
            T::where_gt(a, b, yes.0[k], no.0[k])
        }))
    }

    /// Per lane: `yes` where a != b, else `no`.
    #[inline(always)]
    pub fn where_ne(a: T, b: T, yes: Self, no: Self) -> Self {
        V3(std::array::from_fn(|k| {
            T::where_ne(a, b, yes.0[k], no.0[k])
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The data movements of a [`Lanes`] type against their definitions: `push_hits` for
    /// every mask, `gather_rows`, `load`/`store` and `spread3`.
    #[inline(always)]
    fn check_moves<T: Lanes>() {
        for bits in 0..1u32 << LANES {
            let mut out = [u32::MAX; 2 * LANES];
            // SAFETY: `out` has room for LANES values.
            let count = unsafe { T::push_hits(bits, 100, out.as_mut_ptr()) };
            let want: Vec<u32> = (0..LANES as u32)
                .filter(|l| bits >> l & 1 == 1)
                .map(|l| 100 + l)
                .collect();
            assert_eq!(&out[..count], &want[..], "mask {bits:b}");
            assert!(
                out[LANES..].iter().all(|&x| x == u32::MAX),
                "wrote past LANES"
            );
        }
        let rows: Vec<[f64; 4]> = (0..LANES)
            .map(|l| std::array::from_fn(|k| (10 * l + k) as f64))
            .collect();
        // SAFETY: each pointer is to a row of four.
        let cols = unsafe { T::gather_rows(std::array::from_fn(|l| &rows[l] as *const _)) };
        for (k, col) in cols.iter().enumerate() {
            let want: [f64; LANES] = std::array::from_fn(|l| rows[l][k]);
            assert_eq!(col.to_array(), want, "component {k}");
        }
        let values: Vec<f64> = (0..LANES + 1).map(|k| k as f64 * 0.5 - 1.0).collect();
        // SAFETY: `values` holds LANES + 1 values.
        let loaded = unsafe { T::load(values[1..].as_ptr()) };
        assert_eq!(&loaded.to_array()[..], &values[1..]);
        let mut stored = [7.0; LANES + 2];
        // SAFETY: as above.
        unsafe { loaded.store(stored[1..].as_mut_ptr()) };
        assert_eq!((stored[0], stored[LANES + 1]), (7.0, 7.0), "stored outside");
        assert_eq!(&stored[1..=LANES], &values[1..]);
        let spread = loaded.spread3();
        for k in 0..3 {
            let want: [f64; LANES] = std::array::from_fn(|l| values[1 + (k * LANES + l) / 3]);
            assert_eq!(spread[k].to_array(), want, "spread part {k}");
        }
    }

    #[test]
    fn portable_lanes_move_data_as_documented() {
        check_moves::<Portable>();
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,popcnt,bmi1")]
    unsafe fn check_avx() {
        check_moves::<Avx>();
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx_lanes_move_data_as_documented() {
        if !crate::engine::pairs::cpu_has_avx2() {
            eprintln!("skipped: this CPU has no AVX2; only the portable lanes ran");
            return;
        }
        // SAFETY: the CPU has AVX2, POPCNT and BMI1.
        unsafe { check_avx() };
    }
}
