//! Eight-lane f64 building blocks for the hot loops of EM and GMR.
//!
//! The kernels are written once, generic over a [`Simd`] register type, `#[inline(always)]`, and
//! compiled three times through [`Isa::run`] and the [`Kernel`] trait: AVX-512 (one zmm register per eight lanes), AVX2+FMA (two
//! ymm registers) and a portable build (plain arrays, no fused multiply-add), chosen at run time
//! ([`Isa::detect`]). Eight lanes on every instruction set keep the summation order the same
//! everywhere; only the fused multiply-add (one rounding instead of two) differs between builds.
//!
//! Pitfall: a closure inside a kernel that calls [`Simd`] methods is compiled without the
//! wrapper's target features, so its intrinsics become function calls (a `lmax.map(|..| ..)` made
//! the EM pass 2x slower). Use loops, or `std::array::from_fn` with one-intrinsic closures, which
//! LLVM inlines.

/// Lanes per vector: 8 doubles (one AVX-512 register, two AVX2 registers).
pub(crate) const LANES: usize = 8;

/// Eight doubles, aligned on a cache line so each is one aligned AVX-512 load.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct V(pub [f64; LANES]);

impl V {
    /// All lanes equal to `v`.
    #[inline(always)]
    pub(crate) fn splat(v: f64) -> V {
        V([v; LANES])
    }
    /// The sum of the lanes, in a fixed pairwise order.
    #[inline(always)]
    pub(crate) fn sum(self) -> f64 {
        let a = self.0;
        ((a[0] + a[4]) + (a[2] + a[6])) + ((a[1] + a[5]) + (a[3] + a[7]))
    }
}

/// The instruction sets a kernel is compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Level {
    /// x86-64 with AVX-512F (and FMA).
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// x86-64 with AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// Whatever the target guarantees (SSE2 on x86-64, NEON on aarch64), without fused multiply-add.
    Baseline,
}

/// Which compiled version of a kernel runs on this CPU, as a capability token (pulp's `Arch`):
/// its field is private to this module, and the only constructors, [`Isa::detect`] and
/// [`Isa::all_available`], check the CPU first. Holding an `Isa` therefore proves that the
/// instruction set it names is available, which is what makes [`Isa::run`]'s calls into
/// `#[target_feature]` code sound; the AVX register types are private to this module, so no kernel
/// can be run with them any other way.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) struct Isa(Level);

impl std::fmt::Debug for Isa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.0)
    }
}

/// A kernel written once over the register type `S` (pulp's `WithSimd`); [`Isa::run`] compiles
/// and calls it for the instruction set of the token. `run` and everything it calls on `S` must be
/// `#[inline(always)]` so that it is compiled inside the `#[target_feature]` wrapper.
pub(crate) trait Kernel {
    /// What the kernel returns.
    type Output;
    /// The kernel body for register type `S`.
    fn run<S: Simd>(self) -> Self::Output;
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn run_avx512<K: Kernel>(k: K) -> K::Output {
    k.run::<Avx512>()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn run_avx2<K: Kernel>(k: K) -> K::Output {
    k.run::<Avx2>()
}

/// Environment variable that caps the instruction set the kernels use: `avx512`, `avx2` or
/// `portable` (for benchmarking a build against another, or ruling a SIMD path out when
/// debugging). A set the CPU lacks is never used; an unknown value is ignored.
pub const SIMD_ENV: &str = "TASKSEQ_SIMD";

impl Isa {
    /// Every version this CPU runs, best first (the tests run every kernel on each).
    #[cfg(test)]
    pub(crate) fn all_available() -> Vec<Isa> {
        Isa::available_levels().into_iter().map(Isa).collect()
    }

    fn available_levels() -> Vec<Level> {
        let mut v = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("fma")
            {
                v.push(Level::Avx512);
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                v.push(Level::Avx2);
            }
        }
        v.push(Level::Baseline);
        v
    }

    /// The best version this CPU runs, capped by [`SIMD_ENV`] if set; decided once per process.
    pub(crate) fn detect() -> Isa {
        static CHOSEN: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *CHOSEN.get_or_init(|| {
            Isa(Isa::choose(
                &Isa::available_levels(),
                std::env::var(SIMD_ENV).ok().as_deref(),
            ))
        })
    }

    /// The first of `available` (best first, never empty), or the one `cap` names if available.
    fn choose(available: &[Level], cap: Option<&str>) -> Level {
        let wanted = match cap {
            #[cfg(target_arch = "x86_64")]
            Some("avx2") => Some(Level::Avx2),
            Some("portable") => Some(Level::Baseline),
            _ => None,
        };
        match wanted {
            Some(w) if available.contains(&w) => w,
            _ => available[0],
        }
    }

    /// Runs `kernel` compiled for this token's instruction set.
    pub(crate) fn run<K: Kernel>(self, kernel: K) -> K::Output {
        match self.0 {
            // SAFETY: an `Isa` holding this level exists only if `available_levels` found the
            // CPU features the wrapper enables (see the type's docs).
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => unsafe { run_avx512(kernel) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => unsafe { run_avx2(kernel) },
            Level::Baseline => kernel.run::<Scalar>(),
        }
    }
}

/// `a * b + c`, fused when `FMA` (the kernel is then compiled with the fma feature).
#[inline(always)]
pub(crate) fn fmadd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// 1.5 * 2^52: adding it rounds a double of magnitude < 2^51 to an integer held in the low bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;
/// ln 2 split so that `k * LN2_HI` is exact for |k| < 2^11 (fdlibm's constants).
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
/// 1/k! for k = 13 down to 0: the Taylor polynomial of e^r used by [`exp_nonpos`].
const EXP_TAYLOR: [f64; 14] = [
    1.0 / 6_227_020_800.0,
    1.0 / 479_001_600.0,
    1.0 / 39_916_800.0,
    1.0 / 3_628_800.0,
    1.0 / 362_880.0,
    1.0 / 40_320.0,
    1.0 / 5_040.0,
    1.0 / 720.0,
    1.0 / 120.0,
    1.0 / 24.0,
    1.0 / 6.0,
    0.5,
    1.0,
    1.0,
];
/// Below this, exp is flushed to 0. The kernels exponentiate differences to the largest term
/// (so the largest is e^0 = 1): a term below e^-460 ~ 1e-200 cannot change any sum it is added to
/// by even one ulp, and its products with the data would reach the subnormal range, where every
/// x86 floating-point instruction takes a microcode assist (~100 cycles; it made EM 1.45x slower).
pub(crate) const EXP_CUTOFF: f64 = -460.0;

/// e^x for x <= 0, within about 1 ulp of `f64::exp`; 0 below [`EXP_CUTOFF`] and for -inf, NaN for
/// NaN. Branch-free, so a loop of it vectorizes.
///
/// Cody-Waite reduction x = k ln 2 + r with |r| <= ln(2)/2, then the Taylor polynomial of e^r to
/// degree 13 (truncation error 4e-18 relative) by Horner, then scaling by 2^k through the exponent
/// bits. Positive arguments are outside the contract (the result is wrong above ~709).
#[inline(always)]
pub(crate) fn exp_nonpos<const FMA: bool>(x: f64) -> f64 {
    const C: [f64; 14] = EXP_TAYLOR;
    let t = fmadd::<FMA>(x, std::f64::consts::LOG2_E, ROUND_MAGIC);
    let k = t - ROUND_MAGIC;
    let r = fmadd::<FMA>(-k, LN2_LO, fmadd::<FMA>(-k, LN2_HI, x));
    let mut p = C[0];
    for &c in &C[1..] {
        p = fmadd::<FMA>(p, r, c);
    }
    let ki = (t.to_bits() as i64).wrapping_sub(ROUND_MAGIC.to_bits() as i64);
    let scale = f64::from_bits((ki.wrapping_add(1023) as u64) << 52);
    if x < EXP_CUTOFF { 0.0 } else { p * scale }
}

/// One 8-lane register type and its operations, per instruction set. The kernels are generic over
/// it and `#[inline(always)]`, so each is compiled into the `#[target_feature]` wrapper that
/// [`Isa::run`] calls with that set's registers. Methods are only called from such wrappers.
pub(crate) trait Simd: Copy {
    /// Eight doubles in registers.
    type R: Copy;
    /// Aligned load.
    fn load(v: &V) -> Self::R;
    /// Aligned store.
    fn store(r: Self::R, v: &mut V);
    /// All lanes `x`.
    fn splat(x: f64) -> Self::R;
    /// a + b.
    fn add(a: Self::R, b: Self::R) -> Self::R;
    /// a - b.
    fn sub(a: Self::R, b: Self::R) -> Self::R;
    /// a * b.
    fn mul(a: Self::R, b: Self::R) -> Self::R;
    /// a / b.
    fn div(a: Self::R, b: Self::R) -> Self::R;
    /// Lane-wise maximum (NaN-propagation unspecified; the kernels check results for NaN).
    fn max(a: Self::R, b: Self::R) -> Self::R;
    /// a * b + c.
    fn fma(a: Self::R, b: Self::R, c: Self::R) -> Self::R;
    /// [`exp_nonpos`] lane-wise.
    fn exp_nonpos(x: Self::R) -> Self::R;
    /// Whether every lane is +0 or -0.
    fn all_zero(a: Self::R) -> bool;
    /// Whether `a < b` in every lane (false where either is NaN).
    fn all_lt(a: Self::R, b: Self::R) -> bool;
}

/// The portable build: lanes as arrays, plain multiply-add.
#[derive(Clone, Copy)]
pub(crate) struct Scalar;

impl Simd for Scalar {
    type R = V;
    #[inline(always)]
    fn load(v: &V) -> V {
        *v
    }
    #[inline(always)]
    fn store(r: V, v: &mut V) {
        *v = r;
    }
    #[inline(always)]
    fn splat(x: f64) -> V {
        V::splat(x)
    }
    #[inline(always)]
    fn add(a: V, b: V) -> V {
        V(std::array::from_fn(|l| a.0[l] + b.0[l]))
    }
    #[inline(always)]
    fn sub(a: V, b: V) -> V {
        V(std::array::from_fn(|l| a.0[l] - b.0[l]))
    }
    #[inline(always)]
    fn mul(a: V, b: V) -> V {
        V(std::array::from_fn(|l| a.0[l] * b.0[l]))
    }
    #[inline(always)]
    fn div(a: V, b: V) -> V {
        V(std::array::from_fn(|l| a.0[l] / b.0[l]))
    }
    #[inline(always)]
    fn max(a: V, b: V) -> V {
        V(std::array::from_fn(|l| a.0[l].max(b.0[l])))
    }
    #[inline(always)]
    fn fma(a: V, b: V, c: V) -> V {
        V(std::array::from_fn(|l| a.0[l] * b.0[l] + c.0[l]))
    }
    #[inline(always)]
    fn exp_nonpos(x: V) -> V {
        V(std::array::from_fn(|l| exp_nonpos::<false>(x.0[l])))
    }
    #[inline(always)]
    fn all_zero(a: V) -> bool {
        a.0.iter().all(|&v| v == 0.0)
    }
    #[inline(always)]
    fn all_lt(a: V, b: V) -> bool {
        a.0.iter().zip(&b.0).all(|(a, b)| a < b)
    }
}

#[cfg(target_arch = "x86_64")]
use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    // The intrinsics are `unsafe` outside a `#[target_feature]` function. These types are private
    // to `simd`; their methods are only inlined into `run_avx512` / `run_avx2`, which only
    // `Isa::run` calls, with a token that proves the CPU check (see `Isa`).
    #![allow(unsafe_op_in_unsafe_fn)]
    use super::{EXP_CUTOFF, LN2_HI, LN2_LO, ROUND_MAGIC, Simd, V};
    use std::arch::x86_64::*;

    /// 1/k! for k = 13 down to 0 (see `exp_nonpos`).
    const EXP_C: [f64; 14] = super::EXP_TAYLOR;

    /// AVX-512F: one zmm register.
    #[derive(Clone, Copy)]
    pub(super) struct Avx512;

    impl Simd for Avx512 {
        type R = __m512d;
        #[inline(always)]
        fn load(v: &V) -> __m512d {
            // SAFETY: V is 64-byte aligned; the CPU has AVX-512F (see the module comment).
            unsafe { _mm512_load_pd(v.0.as_ptr()) }
        }
        #[inline(always)]
        fn store(r: __m512d, v: &mut V) {
            // SAFETY: as in `load`.
            unsafe { _mm512_store_pd(v.0.as_mut_ptr(), r) }
        }
        #[inline(always)]
        fn splat(x: f64) -> __m512d {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_set1_pd(x) }
        }
        #[inline(always)]
        fn add(a: __m512d, b: __m512d) -> __m512d {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_add_pd(a, b) }
        }
        #[inline(always)]
        fn sub(a: __m512d, b: __m512d) -> __m512d {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_sub_pd(a, b) }
        }
        #[inline(always)]
        fn mul(a: __m512d, b: __m512d) -> __m512d {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_mul_pd(a, b) }
        }
        #[inline(always)]
        fn div(a: __m512d, b: __m512d) -> __m512d {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_div_pd(a, b) }
        }
        #[inline(always)]
        fn max(a: __m512d, b: __m512d) -> __m512d {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_max_pd(a, b) }
        }
        #[inline(always)]
        fn fma(a: __m512d, b: __m512d, c: __m512d) -> __m512d {
            // SAFETY: the CPU has AVX-512F (which implies FMA).
            unsafe { _mm512_fmadd_pd(a, b, c) }
        }
        #[inline(always)]
        fn exp_nonpos(x: __m512d) -> __m512d {
            // SAFETY: the CPU has AVX-512F.
            unsafe {
                let magic = _mm512_set1_pd(ROUND_MAGIC);
                let t = _mm512_fmadd_pd(x, _mm512_set1_pd(std::f64::consts::LOG2_E), magic);
                let k = _mm512_sub_pd(t, magic);
                let r = _mm512_fnmadd_pd(k, _mm512_set1_pd(LN2_HI), x);
                let r = _mm512_fnmadd_pd(k, _mm512_set1_pd(LN2_LO), r);
                let mut p = _mm512_set1_pd(EXP_C[0]);
                for &c in &EXP_C[1..] {
                    p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(c));
                }
                let ki = _mm512_sub_epi64(_mm512_castpd_si512(t), _mm512_castpd_si512(magic));
                let bits = _mm512_slli_epi64::<52>(_mm512_add_epi64(ki, _mm512_set1_epi64(1023)));
                let v = _mm512_mul_pd(p, _mm512_castsi512_pd(bits));
                let low = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(x, _mm512_set1_pd(EXP_CUTOFF));
                _mm512_mask_blend_pd(low, v, _mm512_setzero_pd())
            }
        }
        #[inline(always)]
        fn all_zero(a: __m512d) -> bool {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(a, _mm512_setzero_pd()) == 0 }
        }
        #[inline(always)]
        fn all_lt(a: __m512d, b: __m512d) -> bool {
            // SAFETY: the CPU has AVX-512F.
            unsafe { _mm512_cmp_pd_mask::<_CMP_LT_OQ>(a, b) == 0xff }
        }
    }

    /// AVX2 + FMA: two ymm registers.
    #[derive(Clone, Copy)]
    pub(super) struct Avx2;

    /// Applies a two-operand ymm operation to both halves.
    macro_rules! both {
        ($f:ident, $a:expr, $b:expr) => {
            [$f($a[0], $b[0]), $f($a[1], $b[1])]
        };
    }

    impl Simd for Avx2 {
        type R = [__m256d; 2];
        #[inline(always)]
        fn load(v: &V) -> [__m256d; 2] {
            // SAFETY: V is 64-byte aligned (so both halves are 32-byte aligned); the CPU has AVX2.
            unsafe {
                [
                    _mm256_load_pd(v.0.as_ptr()),
                    _mm256_load_pd(v.0.as_ptr().add(4)),
                ]
            }
        }
        #[inline(always)]
        fn store(r: [__m256d; 2], v: &mut V) {
            // SAFETY: as in `load`.
            unsafe {
                _mm256_store_pd(v.0.as_mut_ptr(), r[0]);
                _mm256_store_pd(v.0.as_mut_ptr().add(4), r[1]);
            }
        }
        #[inline(always)]
        fn splat(x: f64) -> [__m256d; 2] {
            // SAFETY: the CPU has AVX2.
            unsafe { [_mm256_set1_pd(x); 2] }
        }
        #[inline(always)]
        fn add(a: [__m256d; 2], b: [__m256d; 2]) -> [__m256d; 2] {
            // SAFETY: the CPU has AVX2.
            unsafe { both!(_mm256_add_pd, a, b) }
        }
        #[inline(always)]
        fn sub(a: [__m256d; 2], b: [__m256d; 2]) -> [__m256d; 2] {
            // SAFETY: the CPU has AVX2.
            unsafe { both!(_mm256_sub_pd, a, b) }
        }
        #[inline(always)]
        fn mul(a: [__m256d; 2], b: [__m256d; 2]) -> [__m256d; 2] {
            // SAFETY: the CPU has AVX2.
            unsafe { both!(_mm256_mul_pd, a, b) }
        }
        #[inline(always)]
        fn div(a: [__m256d; 2], b: [__m256d; 2]) -> [__m256d; 2] {
            // SAFETY: the CPU has AVX2.
            unsafe { both!(_mm256_div_pd, a, b) }
        }
        #[inline(always)]
        fn max(a: [__m256d; 2], b: [__m256d; 2]) -> [__m256d; 2] {
            // SAFETY: the CPU has AVX2.
            unsafe { both!(_mm256_max_pd, a, b) }
        }
        #[inline(always)]
        fn fma(a: [__m256d; 2], b: [__m256d; 2], c: [__m256d; 2]) -> [__m256d; 2] {
            // SAFETY: the CPU has FMA.
            unsafe {
                [
                    _mm256_fmadd_pd(a[0], b[0], c[0]),
                    _mm256_fmadd_pd(a[1], b[1], c[1]),
                ]
            }
        }
        #[inline(always)]
        fn exp_nonpos(x: [__m256d; 2]) -> [__m256d; 2] {
            [exp4(x[0]), exp4(x[1])]
        }
        #[inline(always)]
        fn all_zero(a: [__m256d; 2]) -> bool {
            // SAFETY: the CPU has AVX2.
            unsafe {
                let z = _mm256_setzero_pd();
                let ne = _mm256_or_pd(
                    _mm256_cmp_pd::<_CMP_NEQ_UQ>(a[0], z),
                    _mm256_cmp_pd::<_CMP_NEQ_UQ>(a[1], z),
                );
                _mm256_movemask_pd(ne) == 0
            }
        }
        #[inline(always)]
        fn all_lt(a: [__m256d; 2], b: [__m256d; 2]) -> bool {
            // SAFETY: the CPU has AVX2.
            unsafe {
                let lt = _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_LT_OQ>(a[0], b[0]),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(a[1], b[1]),
                );
                _mm256_movemask_pd(lt) == 0xf
            }
        }
    }

    /// `exp_nonpos` on four lanes (a function, not a closure: a closure would not inherit the
    /// target features of the wrapper it is inlined into, and its intrinsics would become calls).
    #[inline(always)]
    fn exp4(x: __m256d) -> __m256d {
        // SAFETY: only reached from AVX2+FMA wrappers (see the module comment).
        unsafe {
            let magic = _mm256_set1_pd(ROUND_MAGIC);
            let t = _mm256_fmadd_pd(x, _mm256_set1_pd(std::f64::consts::LOG2_E), magic);
            let k = _mm256_sub_pd(t, magic);
            let r = _mm256_fnmadd_pd(k, _mm256_set1_pd(LN2_HI), x);
            let r = _mm256_fnmadd_pd(k, _mm256_set1_pd(LN2_LO), r);
            let mut p = _mm256_set1_pd(EXP_C[0]);
            for &c in &EXP_C[1..] {
                p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(c));
            }
            let ki = _mm256_sub_epi64(_mm256_castpd_si256(t), _mm256_castpd_si256(magic));
            let bits = _mm256_slli_epi64::<52>(_mm256_add_epi64(ki, _mm256_set1_epi64x(1023)));
            let v = _mm256_mul_pd(p, _mm256_castsi256_pd(bits));
            let low = _mm256_cmp_pd::<_CMP_LT_OQ>(x, _mm256_set1_pd(EXP_CUTOFF));
            _mm256_blendv_pd(v, _mm256_setzero_pd(), low)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_std_within_two_ulp_on_its_domain() {
        let mut worst = 0.0f64;
        let mut x = EXP_CUTOFF;
        while x <= 0.0 {
            for v in [x, x * 0.999_999_7, x / 3.0] {
                let std = v.exp();
                for ours in [exp_nonpos::<true>(v), exp_nonpos::<false>(v)] {
                    worst = worst.max(((ours - std) / std).abs());
                }
            }
            x += 0.013_7;
        }
        assert!(worst < 4.5e-16, "worst relative error {worst:e}");
        assert_eq!(exp_nonpos::<true>(0.0), 1.0);
        assert_eq!(exp_nonpos::<true>(EXP_CUTOFF - 1e-9), 0.0);
        assert_eq!(exp_nonpos::<true>(-709.0), 0.0);
        assert_eq!(exp_nonpos::<true>(f64::NEG_INFINITY), 0.0);
        assert!(exp_nonpos::<true>(f64::NAN).is_nan());
        assert_eq!(exp_nonpos::<false>(-1e-300), 1.0);
    }

    /// The explicit-SIMD `exp_nonpos` and lane tests of every build this CPU runs.
    struct ExpWorst<'a>(&'a [V]);

    impl Kernel for ExpWorst<'_> {
        type Output = f64;
        #[inline(always)]
        fn run<S: Simd>(self) -> f64 {
            simd_exp_worst::<S>(self.0)
        }
    }

    #[inline(always)]
    fn simd_exp_worst<S: Simd>(xs: &[V]) -> f64 {
        let mut worst = 0.0f64;
        for x in xs {
            let mut out = V::default();
            S::store(S::exp_nonpos(S::load(x)), &mut out);
            for l in 0..LANES {
                let std = if x.0[l] < EXP_CUTOFF {
                    0.0
                } else {
                    x.0[l].exp()
                };
                let err = if std == 0.0 {
                    out.0[l].abs()
                } else {
                    ((out.0[l] - std) / std).abs()
                };
                worst = worst.max(err);
            }
            let (a, b) = (S::load(x), S::splat(-1.0));
            assert_eq!(S::all_lt(a, b), x.0.iter().all(|&v| v < -1.0));
            assert_eq!(S::all_zero(a), x.0.iter().all(|&v| v == 0.0));
        }
        worst
    }

    #[test]
    fn every_simd_build_computes_the_same_exp_and_lane_tests() {
        let mut xs: Vec<V> = (0..4000)
            .map(|i| V(std::array::from_fn(|l| -((i * LANES + l) as f64) * 0.0161)))
            .collect();
        xs.push(V([-2.0; LANES]));
        xs.push(V([0.0; LANES]));
        xs.push(V([0.0, -0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -3.0]));
        for isa in Isa::all_available() {
            let xs = xs.as_slice();
            let worst = isa.run(ExpWorst(xs));
            assert!(worst < 4.5e-16, "{isa:?}: worst relative error {worst:e}");
        }
    }

    #[test]
    fn the_environment_caps_the_instruction_set_but_never_beyond_the_cpu() {
        assert_eq!(Isa::choose(&[Level::Baseline], None), Level::Baseline);
        assert_eq!(
            Isa::choose(&[Level::Baseline], Some("avx2")),
            Level::Baseline
        );
        assert_eq!(
            Isa::choose(&[Level::Baseline], Some("nonsense")),
            Level::Baseline
        );
        #[cfg(target_arch = "x86_64")]
        {
            let all = [Level::Avx512, Level::Avx2, Level::Baseline];
            assert_eq!(Isa::choose(&all, None), Level::Avx512);
            assert_eq!(Isa::choose(&all, Some("avx512")), Level::Avx512);
            assert_eq!(Isa::choose(&all, Some("avx2")), Level::Avx2);
            assert_eq!(Isa::choose(&all, Some("portable")), Level::Baseline);
            assert_eq!(
                Isa::choose(&[Level::Avx2, Level::Baseline], Some("avx512")),
                Level::Avx2
            );
        }
    }

    #[test]
    fn lane_sum_and_vector_exp_agree_with_scalars() {
        let v = V([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.5]);
        assert_eq!(v.sum(), 36.5);
        let e = V(std::array::from_fn(|l| {
            exp_nonpos::<true>([0.0, -1.0, -2.0, -3.0, -10.0, -100.0, -800.0, -0.5][l])
        }));
        for (l, x) in [0.0f64, -1.0, -2.0, -3.0, -10.0, -100.0].iter().enumerate() {
            assert!((e.0[l] / x.exp() - 1.0).abs() < 4.5e-16);
        }
        assert_eq!(e.0[6], 0.0);
    }
}
