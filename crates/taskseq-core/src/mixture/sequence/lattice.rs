//! The dynamic programs of a strictly left-to-right hidden semi-Markov model, in the log domain
//! (docs/METHOD.md 12.2).
//!
//! The S states are visited once each, in order, and cover a demonstration of T samples with
//! consecutive segments: state s covers `[τ_s, τ_{s+1})`, `τ_0 = 0`, `τ_S = T`, each of at
//! least one sample. A segment of duration d has probability `p_s(d)` and emits its samples
//! independently with log-densities `e_s(u)`, whose prefix sums `C_s[t] = Σ_{u<t} e_s(u)` make a
//! segment's emission `C_s[t] - C_s[τ]`.
//!
//! - forward `α_s(t) = ln P(x_{<t}, state s ends at t)`:
//!   `α_s(t) = C_s[t] + ln Σ_d exp(α_{s-1}(t - d) - C_s[t - d] + ln p_s(d))`, `α_{-1}(τ) = 0` at
//!   `τ = 0` only; `ln L = α_{S-1}(T)`;
//! - backward `β_s(t) = ln P(x_{≥t} | state s ended at t)`: `β_{S-1}(T) = 0` (and `-∞` before),
//!   `β_s(t) = -C_{s+1}[t] + ln Σ_d exp(ln p_{s+1}(d) + C_{s+1}[t + d] + β_{s+1}(t + d))`;
//! - posteriors: state s ends at t with probability `exp(α_s(t) + β_s(t) - ln L)` and starts
//!   where s - 1 ends, so its occupancy is the difference of the two cumulative sums; its
//!   duration posterior `η_s(d)` sums the segments' probabilities over their starts;
//! - Viterbi: the same recursion with max for the sum.
//!
//! Terms more than [`CUTOFF`] nats below the largest of a sum are left out of it (a relative
//! change below 1e-20 per term), as are duration values more than [`CUTOFF`] below the mode's.

/// Terms this many nats below the largest of a log-sum are dropped (e^-46 ~ 1e-20).
pub(crate) const CUTOFF: f64 = 46.0;

/// A state's duration distribution over whole samples: `ln p(d)` for `d` in `lo .. lo +
/// logp.len()` (the values within [`CUTOFF`] of the mode; `-∞` outside).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DurationTable {
    /// The shortest duration kept, in samples (>= 1).
    pub(crate) lo: usize,
    /// `ln p(d)` for `d = lo, lo + 1, ...`, normalized over `1..=d_max`.
    pub(crate) logp: Vec<f64>,
}

impl DurationTable {
    /// The table of the log-density `logf(d)` over `1..=d_max`, normalized over that range and
    /// cut to the values within [`CUTOFF`] of its largest.
    pub(crate) fn from_log_density(d_max: usize, logf: impl Fn(usize) -> f64) -> DurationTable {
        let all: Vec<f64> = (1..=d_max).map(logf).collect();
        let norm = crate::math::log_sum_exp(&all);
        let top = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let keep = |v: &f64| *v >= top - CUTOFF;
        let first = all.iter().position(keep).unwrap_or(0);
        let last = all.iter().rposition(keep).unwrap_or(0);
        DurationTable {
            lo: first + 1,
            logp: all[first..=last].iter().map(|v| v - norm).collect(),
        }
    }

    /// The longest duration kept.
    pub(crate) fn hi(&self) -> usize {
        self.lo + self.logp.len() - 1
    }
}

/// One demonstration's lattice: the emission prefix sums `C_s[t]` (S rows of T + 1) and the
/// states' duration tables.
pub(crate) struct Lattice<'a> {
    /// Samples T.
    pub(crate) t_len: usize,
    /// `C_s[t]`, row s at `s (T + 1)`.
    pub(crate) prefix: &'a [f64],
    /// One table per state.
    pub(crate) durations: &'a [DurationTable],
}

/// The forward and backward variables of a lattice and its log-likelihood.
#[derive(Debug, Clone, Default)]
pub(crate) struct Passes {
    /// `α_s(t)`, row s at `s (T + 1)`.
    pub(crate) alpha: Vec<f64>,
    /// `β_s(t)`, same layout.
    pub(crate) beta: Vec<f64>,
    /// `ln L`.
    pub(crate) log_likelihood: f64,
}

/// `ln Σ_i exp(a_i + b_i)`, leaving out the terms [`CUTOFF`] below the largest; `buf` is
/// scratch of their length.
#[inline]
fn log_sum(a: &[f64], b: &[f64], buf: &mut [f64]) -> f64 {
    let mut m = [f64::NEG_INFINITY; 4];
    for (i, ((x, y), v)) in a.iter().zip(b).zip(buf.iter_mut()).enumerate() {
        *v = x + y;
        m[i % 4] = if *v > m[i % 4] { *v } else { m[i % 4] };
    }
    let m = m[0].max(m[1]).max(m[2].max(m[3]));
    if m == f64::NEG_INFINITY {
        return m;
    }
    let floor = m - CUTOFF;
    let mut s = 0.0;
    for &v in buf.iter() {
        if v > floor {
            s += (v - m).exp();
        }
    }
    m + s.ln()
}

impl Lattice<'_> {
    fn states(&self) -> usize {
        self.durations.len()
    }

    fn row<'b>(&self, v: &'b [f64], s: usize) -> &'b [f64] {
        let w = self.t_len + 1;
        &v[s * w..(s + 1) * w]
    }

    /// The ends state s can have: `s + 1 ..= T - (S - 1 - s)`.
    fn ends(&self, s: usize) -> std::ops::RangeInclusive<usize> {
        s + 1..=self.t_len + s + 1 - self.states()
    }

    /// `g_s(τ) = α_{s-1}(τ) - C_s[τ]` (with `α_{-1}` = 0 at 0 only), into `g`.
    fn entry(&self, alpha: &[f64], s: usize, g: &mut [f64]) {
        let c = self.row(self.prefix, s);
        for (tau, gv) in g.iter_mut().enumerate() {
            let prev = if s == 0 {
                if tau == 0 { 0.0 } else { f64::NEG_INFINITY }
            } else {
                self.row(alpha, s - 1)[tau]
            };
            *gv = prev - c[tau];
        }
    }

    /// The forward and backward passes.
    pub(crate) fn passes(&self, out: &mut Passes, g: &mut Vec<f64>) {
        let (n, states) = (self.t_len, self.states());
        let w = n + 1;
        out.alpha.clear();
        out.alpha.resize(states * w, f64::NEG_INFINITY);
        out.beta.clear();
        out.beta.resize(states * w, f64::NEG_INFINITY);
        g.resize(w, 0.0);
        let longest = self
            .durations
            .iter()
            .map(|d| d.logp.len())
            .max()
            .unwrap_or(0);
        let (mut rev, mut buf) = (vec![0.0; w], vec![0.0; longest]);
        for s in 0..states {
            self.entry(&out.alpha, s, g);
            // g reversed, so that a window's terms g[t - d], d = lo..=hi, are contiguous.
            for (r, v) in rev.iter_mut().zip(g.iter().rev()) {
                *r = *v;
            }
            let (dur, c) = (&self.durations[s], self.row(self.prefix, s));
            for t in self.ends(s) {
                if dur.lo > t {
                    continue;
                }
                let len = dur.hi().min(t) - dur.lo + 1;
                let from = n - t + dur.lo;
                let v = log_sum(&rev[from..from + len], &dur.logp[..len], &mut buf[..len]);
                out.alpha[s * w + t] = v + c[t];
            }
        }
        out.log_likelihood = out.alpha[(states - 1) * w + n];
        out.beta[(states - 1) * w + n] = 0.0;
        let mut next = vec![0.0; w];
        for s in (0..states.saturating_sub(1)).rev() {
            let (dur, c) = (&self.durations[s + 1], self.row(self.prefix, s + 1));
            // h(u) = C_{s+1}[u] + β_{s+1}(u).
            for (u, h) in next.iter_mut().enumerate() {
                *h = c[u] + out.beta[(s + 1) * w + u];
            }
            for t in self.ends(s) {
                if dur.lo > n - t {
                    continue;
                }
                let len = dur.hi().min(n - t) - dur.lo + 1;
                let from = t + dur.lo;
                let v = log_sum(&next[from..from + len], &dur.logp[..len], &mut buf[..len]);
                out.beta[s * w + t] = v - c[t];
            }
        }
    }

    /// Adds this lattice's posteriors to `occupancy` (T rows of S: `P(state s at u | x)`) and
    /// `eta` (per state, `P(duration d)` at `d - lo` of its table).
    pub(crate) fn posteriors(
        &self,
        p: &Passes,
        g: &mut Vec<f64>,
        occupancy: &mut [f64],
        eta: &mut [Vec<f64>],
    ) {
        let (n, states, ll) = (self.t_len, self.states(), p.log_likelihood);
        let w = n + 1;
        g.resize(w, 0.0);
        let end = |s: usize, t: usize| (p.alpha[s * w + t] + p.beta[s * w + t] - ll).exp();
        for s in 0..states {
            // Occupancy: started by u minus ended by u (ends are exclusive).
            let mut running = if s == 0 { 1.0 } else { 0.0 };
            for u in 0..n {
                if s > 0 {
                    running += end(s - 1, u);
                }
                running -= end(s, u);
                occupancy[u * states + s] = running.max(0.0);
            }
            // Durations: the segments [τ, τ + d) of the starts τ that carry mass.
            self.entry(&p.alpha, s, g);
            let (dur, c) = (&self.durations[s], self.row(self.prefix, s));
            let beta = self.row(&p.beta, s);
            for tau in 0..n {
                let start = if s == 0 {
                    if tau == 0 { 1.0 } else { 0.0 }
                } else {
                    end(s - 1, tau)
                };
                if !(start > 1e-20) {
                    continue;
                }
                let hi = dur.hi().min(n - tau);
                for d in dur.lo..=hi {
                    let v = g[tau] + dur.logp[d - dur.lo] + c[tau + d] + beta[tau + d] - ll;
                    if v > -700.0 {
                        eta[s][d - dur.lo] += v.exp();
                    }
                }
            }
        }
    }

    /// The most probable segmentation: each state's first sample (S values, the first 0), and
    /// its log-probability; None when no segmentation has a finite probability.
    pub(crate) fn viterbi(&self, g: &mut Vec<f64>) -> Option<(Vec<usize>, f64)> {
        let (n, states) = (self.t_len, self.states());
        let w = n + 1;
        let mut v = vec![f64::NEG_INFINITY; states * w];
        let mut back = vec![0usize; states * w];
        g.resize(w, 0.0);
        for s in 0..states {
            self.entry(&v, s, g);
            let (dur, c) = (&self.durations[s], self.row(self.prefix, s));
            for t in self.ends(s) {
                let mut best = (f64::NEG_INFINITY, 0);
                for d in dur.lo..=dur.hi().min(t) {
                    let x = g[t - d] + dur.logp[d - dur.lo];
                    if x > best.0 {
                        best = (x, d);
                    }
                }
                v[s * w + t] = best.0 + c[t];
                back[s * w + t] = best.1;
            }
        }
        let score = v[(states - 1) * w + n];
        if !score.is_finite() {
            return None;
        }
        let mut starts = vec![0; states];
        let mut t = n;
        for s in (0..states).rev() {
            t -= back[s * w + t];
            starts[s] = t;
        }
        Some((starts, score))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every segmentation of a tiny lattice, enumerated: its log-likelihood, the occupancies and
    /// the duration posteriors equal the passes', and Viterbi finds the best.
    #[test]
    fn the_passes_equal_brute_force_enumeration() {
        let (n, states) = (9usize, 3usize);
        let e = |s: usize, u: usize| -0.3 * ((u as f64) - 3.0 * s as f64 - 1.0).powi(2);
        let mut prefix = vec![0.0; states * (n + 1)];
        for s in 0..states {
            for u in 0..n {
                prefix[s * (n + 1) + u + 1] = prefix[s * (n + 1) + u] + e(s, u);
            }
        }
        let durations: Vec<DurationTable> = (0..states)
            .map(|s| {
                DurationTable::from_log_density(n, |d| {
                    -0.5 * ((d as f64 - 3.0 - s as f64 * 0.3) / 1.5).powi(2)
                })
            })
            .collect();
        let lat = Lattice {
            t_len: n,
            prefix: &prefix,
            durations: &durations,
        };
        let mut p = Passes::default();
        let mut g = Vec::new();
        lat.passes(&mut p, &mut g);
        // Enumerate every (d_0, d_1, d_2) summing to n.
        let logp = |s: usize, d: usize| {
            let t = &durations[s];
            if d < t.lo || d > t.hi() {
                f64::NEG_INFINITY
            } else {
                t.logp[d - t.lo]
            }
        };
        let mut paths = Vec::new();
        for d0 in 1..n {
            for d1 in 1..n - d0 {
                let d2 = n - d0 - d1;
                let cuts = [0, d0, d0 + d1, n];
                let mut lp = 0.0;
                for s in 0..states {
                    lp += logp(s, cuts[s + 1] - cuts[s]);
                    lp += (cuts[s]..cuts[s + 1]).map(|u| e(s, u)).sum::<f64>();
                }
                paths.push((cuts, lp, [d0, d1, d2]));
            }
        }
        let lps: Vec<f64> = paths.iter().map(|p| p.1).collect();
        let ll = crate::math::log_sum_exp(&lps);
        assert!(
            (p.log_likelihood - ll).abs() < 1e-12,
            "{} vs {ll}",
            p.log_likelihood
        );
        let mut occ = vec![0.0; n * states];
        let mut eta: Vec<Vec<f64>> = durations.iter().map(|t| vec![0.0; t.logp.len()]).collect();
        lat.posteriors(&p, &mut g, &mut occ, &mut eta);
        let mut occ_bf = vec![0.0; n * states];
        let mut eta_bf: Vec<Vec<f64>> = durations.iter().map(|t| vec![0.0; t.logp.len()]).collect();
        for (cuts, lp, ds) in &paths {
            let w = (lp - ll).exp();
            for s in 0..states {
                for u in cuts[s]..cuts[s + 1] {
                    occ_bf[u * states + s] += w;
                }
                let t = &durations[s];
                if ds[s] >= t.lo && ds[s] <= t.hi() {
                    eta_bf[s][ds[s] - t.lo] += w;
                }
            }
        }
        for (a, b) in occ.iter().zip(&occ_bf) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        for (a, b) in eta.iter().flatten().zip(eta_bf.iter().flatten()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        let (starts, score) = lat.viterbi(&mut g).unwrap();
        let best = paths.iter().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
        assert_eq!(starts, best.0[..3].to_vec());
        assert!((score - best.1).abs() < 1e-12);
    }
}
