//! One fused, vectorized EM iteration for mixtures of dimension D <= [`MAX_DIM`].
//!
//! A single pass over the data computes, per block of eight samples, every component's
//! log-probability (scikit-learn's `|P_k'(x - mu_k)|^2` with the upper-triangular precision
//! Cholesky factor P_k), the responsibilities, the log-likelihood, and the M-step sums
//! `N_k = sum r`, `S1_k = sum r d` and `S2_k = sum r d d'` of the deviations `d = x - mu_k` from the
//! *current* means. The new mean is `mu_k + S1_k / N_k` and the new covariance
//! `S2_k / N_k - delta delta'` (exactly rewritten in [`crate::mixture::gmm`] with scikit-learn's `+ 10 eps`):
//! the same quantities as scikit-learn's two-pass M-step, without a second pass over the data.
//! Centering on the current means keeps the one-pass formula free of cancellation: `delta` is the
//! mean's change in one iteration, small next to the component's spread.
//!
//! D is a const generic (1..=16) and the triangular loop nests are unrolled by `seq!`, so the data
//! and the Cholesky products live in registers; samples go across the eight lanes. The
//! exponentials are [`crate::simd::exp_nonpos`], flushed to 0 below e^-460 (see
//! `lanes::EXP_CUTOFF`); the log-likelihood `sum_n ln s_n` is taken as the log of running products
//! of the `s_n` (each in [1, H]), renormalized before they can overflow, so there is one `ln` per
//! lane every few hundred blocks instead of one per sample.
//!
//! Two exact shortcuts: a component that, after half of its Mahalanobis columns, is already more
//! than [`FLUSH`] nats below the best component in all eight lanes would be flushed to 0 whatever
//! the remaining (non-negative) terms, so the rest is skipped; and a component with no
//! responsibility in a whole chunk adds nothing to the M-step sums, so they are skipped. Both pay
//! off on separated components (demonstrations), not on overlapping ones (BENCHMARKS.md).

use nalgebra::DMatrix;

use seq_macro::seq;

use crate::simd::{Isa, Kernel, LANES, Simd, V};

/// Expands `$e` with `$D` bound to the runtime dimension `$d` as a const, for 1..=MAX_DIM.
macro_rules! with_dim {
    ($d:expr, $D:ident => $e:expr) => {
        match $d {
            1 => { const $D: usize = 1; $e }
            2 => { const $D: usize = 2; $e }
            3 => { const $D: usize = 3; $e }
            4 => { const $D: usize = 4; $e }
            5 => { const $D: usize = 5; $e }
            6 => { const $D: usize = 6; $e }
            7 => { const $D: usize = 7; $e }
            8 => { const $D: usize = 8; $e }
            9 => { const $D: usize = 9; $e }
            10 => { const $D: usize = 10; $e }
            11 => { const $D: usize = 11; $e }
            12 => { const $D: usize = 12; $e }
            13 => { const $D: usize = 13; $e }
            14 => { const $D: usize = 14; $e }
            15 => { const $D: usize = 15; $e }
            16 => { const $D: usize = 16; $e }
            other => unreachable!("no EM kernel for D = {other}"),
        }
    };
}

/// Margin below the best component's log-probability past which a component is skipped: one
/// more than `-lanes::EXP_CUTOFF`, so rounding cannot bring a skipped term back above the cutoff.
const FLUSH: f64 = 461.0;

/// Largest dimension with a compiled kernel; larger mixtures use the blocked matrix products of
/// [`crate::mixture::gmm`].
pub(crate) const MAX_DIM: usize = 16;

/// Blocks of [`LANES`] samples handled together by the M-step accumulation (see [`pass_body`]).
const CHUNK: usize = 4;

/// Samples regrouped in blocks of eight: block b holds, for each dimension i, the eight values
/// `x[8b..8b+8, i]`. The block count is padded to a multiple of [`CHUNK`] by repeating the last
/// sample (padding is masked out of every sum).
pub(crate) struct Blocks {
    v: Vec<V>,
    n: usize,
    d: usize,
}

impl Blocks {
    /// Regroups the rows of `x` (n x D, n >= 1).
    pub(crate) fn new(x: &DMatrix<f64>) -> Self {
        let (n, d) = x.shape();
        let nb = n.div_ceil(LANES * CHUNK) * CHUNK;
        let mut v = vec![V::default(); nb * d];
        for b in 0..nb {
            for i in 0..d {
                let col = x.column(i);
                for l in 0..LANES {
                    v[b * d + i].0[l] = col[(b * LANES + l).min(n - 1)];
                }
            }
        }
        Blocks { v, n, d }
    }
}

/// The M-step sums of one pass, per component, around the means the pass was given.
#[derive(Debug, Clone)]
pub(crate) struct Moments {
    /// `sum_n r_nk` (H).
    pub(crate) nk: Vec<f64>,
    /// `sum_n r_nk d_nk` (H x D row-major).
    pub(crate) s1: Vec<f64>,
    /// `sum_n r_nk d_nk d_nk'`, upper triangle row by row (H x D(D+1)/2).
    pub(crate) s2: Vec<f64>,
}

/// Index of (i, j), i <= j, in a row-by-row packed upper triangle of a D x D matrix.
pub(crate) fn packed_upper(d: usize, i: usize, j: usize) -> usize {
    i * d - i * (i + 1) / 2 + j
}

/// A reusable EM pass for one (H, D): chosen instruction set and scratch.
pub(crate) struct EmKernel {
    isa: Isa,
    h: usize,
    d: usize,
    acc: Vec<V>,
    lp: Vec<V>,
    dev: Vec<V>,
}

/// Everything one pass reads and writes, bundled so one signature serves every compiled copy.
struct Job<'a> {
    x: &'a [V],
    n: usize,
    h: usize,
    means: &'a [f64],
    chol: &'a [f64],
    consts: &'a [f64],
    /// `mu_k' P_k` (H x D), the constant part of `X P_k - mu_k' P_k`.
    offsets: &'a [f64],
    acc: &'a mut [V],
    /// Per block of a chunk and component: the log-probabilities, then the responsibilities.
    lp: &'a mut [V],
    /// Per block of a chunk: the deviations from one component's mean.
    dev: &'a mut [V],
}

impl EmKernel {
    /// A kernel for H components in D dimensions, or `None` when D > [`MAX_DIM`] or D = 0.
    pub(crate) fn new(h: usize, d: usize) -> Option<Self> {
        if d == 0 || d > MAX_DIM || h == 0 {
            return None;
        }
        let f = 1 + d + d * (d + 1) / 2;
        Some(EmKernel {
            isa: Isa::detect(),
            h,
            d,
            acc: vec![V::default(); h * f],
            lp: vec![V::default(); CHUNK * h],
            dev: vec![V::default(); CHUNK * d],
        })
    }

    /// Forces the baseline (no FMA) build; for tests.
    #[cfg(test)]
    pub(crate) fn with_isa(mut self, isa: Isa) -> Self {
        self.isa = isa;
        self
    }

    /// One E+M pass. `means` is H x D row-major; `chol` holds each component's upper-triangular
    /// precision Cholesky factor packed column by column (`P_0j .. P_jj` for j = 0..D);
    /// `consts[k] = ln w_k + sum ln diag P_k - D/2 ln 2 pi`. Returns `sum_n ln p(x_n)` and fills
    /// `out` with the sums around `means`.
    pub(crate) fn pass(
        &mut self,
        blocks: &Blocks,
        means: &[f64],
        chol: &[f64],
        consts: &[f64],
        out: &mut Moments,
    ) -> f64 {
        let (h, d) = (self.h, self.d);
        assert!(blocks.d == d && means.len() == h * d && consts.len() == h);
        assert!(chol.len() == h * d * (d + 1) / 2);
        let isa = self.isa;
        let t = d * (d + 1) / 2;
        let mut offsets = vec![0.0; h * d];
        for k in 0..h {
            for j in 0..d {
                offsets[k * d + j] = (0..=j)
                    .map(|i| means[k * d + i] * chol[k * t + j * (j + 1) / 2 + i])
                    .sum();
            }
        }
        let mut job = Job {
            x: &blocks.v,
            n: blocks.n,
            h,
            means,
            chol,
            consts,
            offsets: &offsets,
            acc: &mut self.acc,
            lp: &mut self.lp,
            dev: &mut self.dev,
        };
        let job = &mut job;
        let total = with_dim!(d, D => isa.run(Pass::<D> { job }));
        // Lane sums, in the kernel's fixed order.
        let f = 1 + d + t;
        out.nk.resize(h, 0.0);
        out.s1.resize(h * d, 0.0);
        out.s2.resize(h * t, 0.0);
        for k in 0..h {
            let a = &self.acc[k * f..(k + 1) * f];
            out.nk[k] = a[0].sum();
            for i in 0..d {
                out.s1[k * d + i] = a[1 + i].sum();
            }
            for (o, v) in out.s2[k * t..(k + 1) * t].iter_mut().zip(&a[1 + d..]) {
                *o = v.sum();
            }
        }
        total
    }
}

/// The two triangular loops of the pass, fully unrolled for one D (generated by `seq!` for
/// 1..=MAX_DIM, because LLVM does not reliably unroll triangular loop nests by itself, and
/// unrolled they keep every operand in registers).
trait Triangles<const D: usize> {
    /// `|y|^2` with `y_j = sum_{i <= j} P_ij x_i - c_j` (scikit-learn's `X P - mu P`), P packed
    /// column by column in `u`, `c = mu' P`; or `None` as soon as the partial sum over the first
    /// half of the columns exceeds `bound` in every lane (y_j depends on x_0..x_j only, so the
    /// partial sum is a lower bound of the whole).
    fn mahalanobis<S: Simd>(x: &[S::R; D], u: &[f64], c: &[f64], bound: S::R) -> Option<S::R>;
    /// Adds `sum_cb r_cb dev_cb,i dev_cb,j` to the packed upper triangle `acc[1 + D..]`, for the
    /// [`CHUNK`] blocks of deviations `dev` (block-major, D each).
    fn outer<S: Simd>(r: &[S::R; CHUNK], dev: &[V], acc: &mut [V]);
}

/// The dimension D as a type, for [`Triangles`].
struct Dim<const D: usize>;

seq!(D in 1..=16 {
    // The index arithmetic is on literals, and trivial for the first rows and columns.
    #[allow(clippy::identity_op, clippy::erasing_op, clippy::eq_op)]
    impl Triangles<D> for Dim<D> {
        #[inline(always)]
        fn mahalanobis<S: Simd>(x: &[S::R; D], u: &[f64], c: &[f64], bound: S::R) -> Option<S::R> {
            let u: &[f64; D * (D + 1) / 2] = u.try_into().expect("packed factor of D(D+1)/2");
            let c: &[f64; D] = c.try_into().expect("offset of length D");
            // Two partial sums of y_j^2 (even and odd j) halve the dependency chain.
            let mut m = [S::splat(0.0); 2];
            seq!(J in 0..D {
                let mut y = S::splat(-c[J]);
                seq!(I in 0..=J {
                    y = S::fma(S::splat(u[J * (J + 1) / 2 + I]), x[I], y);
                });
                m[J % 2] = S::fma(y, y, m[J % 2]);
                if J + 1 == (D + 1) / 2 && S::all_lt(bound, S::add(m[0], m[1])) {
                    return None;
                }
            });
            Some(S::add(m[0], m[1]))
        }
        #[inline(always)]
        fn outer<S: Simd>(r: &[S::R; CHUNK], dev: &[V], acc: &mut [V]) {
            let dev: &[V; CHUNK * D] = dev.try_into().expect("CHUNK blocks of D deviations");
            let acc: &mut [V; 1 + D + D * (D + 1) / 2] =
                acc.try_into().expect("accumulators of one component");
            seq!(I in 0..D {
                let rd: [S::R; CHUNK] =
                    std::array::from_fn(|cb| S::mul(r[cb], S::load(&dev[cb * D + I])));
                seq!(J in I..D {
                    let p = 1 + D + I * D - I * (I + 1) / 2 + J;
                    let mut a = S::load(&acc[p]);
                    for cb in 0..CHUNK {
                        a = S::fma(rd[cb], S::load(&dev[cb * D + J]), a);
                    }
                    S::store(a, &mut acc[p]);
                });
            });
        }
    }
});

/// [`pass_body`] as a [`Kernel`] for [`Isa::run`].
struct Pass<'j, 'a, const D: usize> {
    job: &'j mut Job<'a>,
}

impl<const D: usize> Kernel for Pass<'_, '_, D>
where
    Dim<D>: Triangles<D>,
{
    type Output = f64;
    #[inline(always)]
    fn run<S: Simd>(self) -> f64 {
        pass_body::<D, S>(self.job)
    }
}

/// The pass, for one D and one instruction set (see the module docs).
///
/// Long on purpose: it is one fused loop nest (E-step, responsibilities, log-likelihood and the
/// M-step sums of a chunk of blocks) whose locals must stay in registers; split into functions,
/// the pieces would pass eight-lane accumulators through memory, which measured slower.
///
/// Blocks go in chunks of [`CHUNK`]: the E-step of each block, then the M-step sums of the whole
/// chunk, so each accumulator is loaded and stored once per chunk instead of once per block (the
/// accumulators do not fit in registers; one store per multiply-add was the bottleneck).
#[inline(always)]
fn pass_body<const D: usize, S: Simd>(job: &mut Job) -> f64
where
    Dim<D>: Triangles<D>,
{
    let t = D * (D + 1) / 2;
    let f = 1 + D + t;
    let h = job.h;
    let nb = job.x.len() / D;
    job.acc.iter_mut().for_each(|a| *a = V::default());
    // s_n <= H, so a product of `renorm` of them stays below 1e280.
    let renorm = if h > 1 {
        ((645.0 / (h as f64).ln()) as usize).max(1)
    } else {
        usize::MAX
    };
    let mut best = 0;
    let mut prod = S::splat(1.0);
    let mut log_prod = 0.0;
    let mut max_sum = S::splat(0.0);
    let lanes_ln = |p: S::R| {
        let mut v = V::default();
        S::store(p, &mut v);
        v.0.iter().map(|p| p.ln()).sum::<f64>()
    };
    for c in 0..nb / CHUNK {
        for cb in 0..CHUNK {
            let b = c * CHUNK + cb;
            let x: [S::R; D] = std::array::from_fn(|i| S::load(&job.x[b * D + i]));
            let lp = &mut job.lp[cb * h..(cb + 1) * h];
            let mut lmax = S::splat(f64::NEG_INFINITY);
            // Start with the component that won the first lane of the previous block: once lmax
            // is known, a component whose partial Mahalanobis sum already puts it more than
            // FLUSH below lmax in every lane would get exp(..) = 0 (see `lanes::EXP_CUTOFF`)
            // whatever its remaining terms: it is skipped, with the same result.
            for kk in 0..h {
                let k = (best + kk) % h;
                let bound = if kk == 0 {
                    S::splat(f64::INFINITY)
                } else {
                    // c_k - maha/2 < lmax - FLUSH  <=>  maha > 2 (c_k - lmax + FLUSH).
                    S::mul(
                        S::splat(2.0),
                        S::add(S::sub(S::splat(job.consts[k]), lmax), S::splat(FLUSH)),
                    )
                };
                let Some(maha) = <Dim<D>>::mahalanobis::<S>(
                    &x,
                    &job.chol[k * t..(k + 1) * t],
                    &job.offsets[k * D..(k + 1) * D],
                    bound,
                ) else {
                    S::store(S::splat(f64::NEG_INFINITY), &mut lp[k]);
                    continue;
                };
                let v = S::fma(S::splat(-0.5), maha, S::splat(job.consts[k]));
                lmax = S::max(lmax, v);
                S::store(v, &mut lp[k]);
            }
            best = (0..h).fold(best, |b, k| if lp[k].0[0] > lp[b].0[0] { k } else { b });
            let mut s = S::splat(0.0);
            for k in 0..h {
                let e = S::exp_nonpos(S::sub(S::load(&lp[k]), lmax));
                s = S::add(s, e);
                S::store(e, &mut lp[k]);
            }
            let mut inv = S::div(S::splat(1.0), s);
            if (b + 1) * LANES > job.n {
                // Padding lanes: no responsibility, no log-likelihood.
                let (mut vi, mut vs, mut vm) = (V::default(), V::default(), V::default());
                S::store(inv, &mut vi);
                S::store(s, &mut vs);
                S::store(lmax, &mut vm);
                for l in job.n.saturating_sub(b * LANES)..LANES {
                    vi.0[l] = 0.0;
                    vs.0[l] = 1.0;
                    vm.0[l] = 0.0;
                }
                inv = S::load(&vi);
                s = S::load(&vs);
                lmax = S::load(&vm);
            }
            for k in 0..h {
                S::store(S::mul(S::load(&lp[k]), inv), &mut lp[k]);
            }
            prod = S::mul(prod, s);
            max_sum = S::add(max_sum, lmax);
            if (b + 1).is_multiple_of(renorm) {
                log_prod += lanes_ln(prod);
                prod = S::splat(1.0);
            }
        }
        for k in 0..h {
            let mu = &job.means[k * D..(k + 1) * D];
            let a = &mut job.acc[k * f..(k + 1) * f];
            let r: [S::R; CHUNK] = std::array::from_fn(|cb| S::load(&job.lp[cb * h + k]));
            // A component with no responsibility for any sample of the chunk (exp underflowed,
            // common once components separate) would add exact zeros: skip it.
            if r.iter().all(|&v| S::all_zero(v)) {
                continue;
            }
            let mut n_k = S::load(&a[0]);
            let mut s1: [S::R; D] = std::array::from_fn(|i| S::load(&a[1 + i]));
            for cb in 0..CHUNK {
                let b = c * CHUNK + cb;
                n_k = S::add(n_k, r[cb]);
                for i in 0..D {
                    let dv = S::sub(S::load(&job.x[b * D + i]), S::splat(mu[i]));
                    s1[i] = S::fma(r[cb], dv, s1[i]);
                    S::store(dv, &mut job.dev[cb * D + i]);
                }
            }
            S::store(n_k, &mut a[0]);
            for i in 0..D {
                S::store(s1[i], &mut a[1 + i]);
            }
            <Dim<D>>::outer::<S>(&r, job.dev, a);
        }
    }
    log_prod += lanes_ln(prod);
    let mut m = V::default();
    S::store(max_sum, &mut m);
    log_prod + m.sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    /// Straightforward per-sample E-step and centered sums, for comparison.
    fn reference(
        x: &DMatrix<f64>,
        means: &[f64],
        chol: &[f64],
        consts: &[f64],
        h: usize,
    ) -> (f64, Moments) {
        let (n, d) = x.shape();
        let t = d * (d + 1) / 2;
        let mut m = Moments {
            nk: vec![0.0; h],
            s1: vec![0.0; h * d],
            s2: vec![0.0; h * t],
        };
        let mut total = 0.0;
        for s in 0..n {
            let lp: Vec<f64> = (0..h)
                .map(|k| {
                    let mut idx = 0;
                    let mut maha = 0.0;
                    for j in 0..d {
                        let mut y = 0.0;
                        for i in 0..=j {
                            y += chol[k * t + idx] * (x[(s, i)] - means[k * d + i]);
                            idx += 1;
                        }
                        maha += y * y;
                    }
                    consts[k] - 0.5 * maha
                })
                .collect();
            let lse = crate::math::log_sum_exp(&lp);
            total += lse;
            for k in 0..h {
                let r = (lp[k] - lse).exp();
                m.nk[k] += r;
                for i in 0..d {
                    let di = x[(s, i)] - means[k * d + i];
                    m.s1[k * d + i] += r * di;
                    for j in i..d {
                        let dj = x[(s, j)] - means[k * d + j];
                        m.s2[k * t + packed_upper(d, i, j)] += r * di * dj;
                    }
                }
            }
        }
        (total, m)
    }

    /// Every SIMD build's pass equals [`reference`] to 1e-11 relative.
    fn assert_pass_matches_reference(
        x: &DMatrix<f64>,
        means: &[f64],
        chol: &[f64],
        consts: &[f64],
        h: usize,
    ) {
        let (want, m_ref) = reference(x, means, chol, consts, h);
        let blocks = Blocks::new(x);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-11 * (1.0 + b.abs());
        let shape = x.shape();
        for isa in Isa::all_available() {
            let mut kernel = EmKernel::new(h, shape.1).unwrap().with_isa(isa);
            let mut m = Moments {
                nk: vec![],
                s1: vec![],
                s2: vec![],
            };
            let got = kernel.pass(&blocks, means, chol, consts, &mut m);
            assert!(close(got, want), "{shape:?} h {h} {isa:?}: {got} vs {want}");
            let pairs = m.nk.iter().zip(&m_ref.nk);
            let pairs = pairs.chain(m.s1.iter().zip(&m_ref.s1));
            for (a, b) in pairs.chain(m.s2.iter().zip(&m_ref.s2)) {
                assert!(close(*a, *b), "{shape:?} h {h} {isa:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn packed_upper_enumerates_the_triangle_row_by_row() {
        let d = 5;
        let mut expect = 0;
        for i in 0..d {
            for j in i..d {
                assert_eq!(packed_upper(d, i, j), expect);
                expect += 1;
            }
        }
    }

    #[test]
    fn pass_matches_the_per_sample_reference_for_every_dimension_and_isa() {
        let mut rng = StdRng::seed_from_u64(11);
        for d in 1..=MAX_DIM {
            for (n, h) in [(1, 1), (13, 3), (64, 2), (101, 5), (37, 17)] {
                let x = DMatrix::from_fn(n, d, |_, _| rng.random::<f64>() * 4.0 - 2.0);
                let t = d * (d + 1) / 2;
                let means: Vec<f64> = (0..h * d).map(|_| rng.random::<f64>() - 0.5).collect();
                let chol: Vec<f64> = (0..h)
                    .flat_map(|_| {
                        let mut v = Vec::with_capacity(t);
                        for j in 0..d {
                            for i in 0..=j {
                                v.push(if i == j {
                                    0.5 + rng.random::<f64>()
                                } else {
                                    0.3 * rng.random::<f64>() - 0.15
                                });
                            }
                        }
                        v
                    })
                    .collect();
                let consts: Vec<f64> = (0..h).map(|_| -rng.random::<f64>() * 3.0).collect();
                assert_pass_matches_reference(&x, &means, &chol, &consts, h);
            }
        }
    }

    /// Two clusters 40 standard deviations apart: most components get skipped in most blocks,
    /// and the sums must still be the reference's.
    #[test]
    fn skipped_components_give_the_reference_sums() {
        let mut rng = StdRng::seed_from_u64(5);
        for d in [1, 4, 11, 16] {
            let n = 203;
            let x = DMatrix::from_fn(n, d, |i, _| {
                (if i % 3 == 0 { 40.0 } else { 0.0 }) + rng.random::<f64>() - 0.5
            });
            let t = d * (d + 1) / 2;
            let h = 3;
            let centers = [0.0, 40.0, 20.0];
            let means: Vec<f64> = (0..h * d).map(|i| centers[i / d]).collect();
            let chol: Vec<f64> = (0..h)
                .flat_map(|_| {
                    (0..d).flat_map(move |j| (0..=j).map(move |i| if i == j { 1.0 } else { 0.0 }))
                })
                .collect();
            assert_eq!(chol.len(), h * t);
            let consts = vec![-1.0; h];
            assert_pass_matches_reference(&x, &means, &chol, &consts, h);
        }
    }

    /// With many components the running product of the per-sample sums is renormalized
    /// (every 121 blocks for H = 200; 376 blocks here would overflow it otherwise).
    #[test]
    fn many_components_renormalize_the_log_likelihood_product() {
        let mut rng = StdRng::seed_from_u64(2);
        let (n, d, h) = (3001, 2, 200);
        let x = DMatrix::from_fn(n, d, |_, _| rng.random::<f64>() * 2.0 - 1.0);
        let means: Vec<f64> = (0..h * d).map(|_| rng.random::<f64>() - 0.5).collect();
        let chol: Vec<f64> = (0..h).flat_map(|_| [2.0, 0.3, 1.5]).collect();
        let consts: Vec<f64> = (0..h).map(|_| -(h as f64).ln()).collect();
        assert_pass_matches_reference(&x, &means, &chol, &consts, h);
    }

    #[test]
    fn no_kernel_above_the_largest_compiled_dimension() {
        assert!(EmKernel::new(3, MAX_DIM + 1).is_none());
        assert!(EmKernel::new(3, 0).is_none());
    }
}
