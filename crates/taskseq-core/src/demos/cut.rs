//! One recording to demonstrations: resampled at a rate, cut by time windows or at rests, each
//! trimmed of its end rests on request ([`cut`]), with the settings checked first
//! ([`CutOptions::check`]) and the memory the rate needs estimated before anything is allocated.
//! `taskseq demos import` and `taskseq.demos_from_joints` both run it.

use std::path::Path;

use crate::demos::file::Demonstration;
use crate::demos::recording::{
    bad, demonstration_from_joints, resample, segments_at_rest, segments_by_windows, trim_rests,
};
use crate::error::{Error, Result, num};
use crate::robot::Chain;

/// The names under which a shell shows the settings of [`CutOptions`] in its errors (`--rate`
/// on the command line, `rate` in Python).
#[derive(Debug, Clone, Copy)]
pub struct CutNames {
    /// The resampling rate.
    pub rate: &'static str,
    /// The time windows.
    pub segments: &'static str,
    /// The rest speed threshold.
    pub rest_speed: &'static str,
    /// The minimum rest duration.
    pub rest_duration: &'static str,
}

/// How [`cut`] turns one recording into demonstrations: resampled at `rate`, then cut by time
/// windows or at rests, each optionally trimmed of its end rests.
#[derive(Debug, Clone, PartialEq)]
pub struct CutOptions {
    /// Resampling rate, Hz (finite, > 0).
    pub rate: f64,
    /// Time windows `(t0, t1)`, seconds from the first sample: finite, `t0 < t1`, and no two
    /// overlapping (they may touch). Empty: no windows.
    pub windows: Vec<(f64, f64)>,
    /// Cut at rests (ignored when `windows` is not empty).
    pub at_rest: bool,
    /// Rest: every joint slower than this, rad/s or m/s (finite, > 0).
    pub rest_speed: f64,
    /// Rest: at least this long, seconds (finite, > 0).
    pub rest_duration: f64,
    /// Drop the rests at the start and end of each demonstration, one rest sample kept.
    pub trim_rests: bool,
}

/// The memory [`cut`] and [`check_dtw_memory`] assume when the machine's is unknown (no
/// `/proc/meminfo`), bytes.
pub const MEMORY_WITHOUT_MEMINFO: f64 = 4e9;

/// Refuses a dynamic time warping of `n` against `m` samples whose cost matrix (`n m` floats)
/// would exceed `available` bytes ([`MEMORY_WITHOUT_MEMINFO`] when unknown), naming `what`.
pub fn check_dtw_memory(n: usize, m: usize, available: Option<f64>, what: &str) -> Result<()> {
    let need = 8.0 * n as f64 * m as f64;
    let available = available.unwrap_or(MEMORY_WITHOUT_MEMINFO);
    if need > available {
        return Err(Error::invalid(
            what,
            format!(
                "aligning {m} samples to {n} by dynamic time warping needs a {n} x {m} cost matrix, about {:.1} GB, more than the {:.1} GB this machine has available; resample at a lower rate first",
                need / 1e9,
                available / 1e9
            ),
        ));
    }
    Ok(())
}

/// Bytes one resampled sample of `d` joints costs on its way to a demonstration CSV: the
/// resampled row and its copy in the demonstration (`(d + 1)` floats each), the FK position (3
/// floats) and about 24 bytes of text per value of the CSV row.
fn bytes_per_sample(d: usize) -> f64 {
    (2 * (d + 1) * 8 + 3 * 8 + (d + 4) * 24) as f64
}

impl CutOptions {
    /// Checks the settings alone (before any recording is read); errors name the setting by its
    /// name in `names` and give its value.
    pub fn check(&self, names: &CutNames) -> Result<()> {
        if !(self.rate.is_finite() && self.rate > 0.0) {
            return Err(Error::invalid(
                names.rate,
                format!("must be a finite number of Hz > 0, got {}", num(self.rate)),
            ));
        }
        for (name, v, unit) in [
            (names.rest_speed, self.rest_speed, "rad/s or m/s"),
            (names.rest_duration, self.rest_duration, "seconds"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(
                    name,
                    format!("must be a finite number > 0 ({unit}), got {}", num(v)),
                ));
            }
        }
        for (i, &(a, b)) in self.windows.iter().enumerate() {
            if !(a.is_finite() && b.is_finite()) {
                return Err(Error::invalid(
                    names.segments,
                    format!("segment {i} ({a}:{b}): t0 and t1 must be finite numbers of seconds"),
                ));
            }
            if !(a < b) {
                return Err(Error::invalid(
                    names.segments,
                    format!("segment {i} ({a}:{b}): t0 must be below t1"),
                ));
            }
        }
        let mut order: Vec<usize> = (0..self.windows.len()).collect();
        order.sort_by(|&i, &j| self.windows[i].0.total_cmp(&self.windows[j].0));
        for w in order.windows(2) {
            // Sorted by start, two windows overlap exactly when some neighbours do.
            let (first, second) = (self.windows[w[0]], self.windows[w[1]]);
            if second.0 < first.1 {
                let (i, j) = (w[0].min(w[1]), w[0].max(w[1]));
                let ((a0, b0), (a1, b1)) = (self.windows[i], self.windows[j]);
                return Err(Error::invalid(
                    names.segments,
                    format!(
                        "segments {i} ({a0}:{b0}) and {j} ({a1}:{b1}) overlap: the samples between {} and {} s would be in two demonstrations (windows may touch, t1 of one = t0 of the next)",
                        second.0,
                        first.1.min(second.1)
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Demonstrations cut from one recording, and what the cut did that its caller should be told.
#[derive(Debug, Clone)]
pub struct Cut {
    /// The demonstrations, clocks from 0, hand positions by FK.
    pub demos: Vec<Demonstration>,
    /// Warnings (a window clipped to the recording), each naming the source.
    pub warnings: Vec<String>,
    /// The memory estimate of the cut, bytes: what a caller cutting several recordings takes
    /// off the `available` of the next.
    pub bytes: f64,
}

/// The memory estimate (bytes) of resampling a recording of `span` seconds and `d` joints at
/// `rate`, or the error when that gives fewer than 2 samples or needs more than `available`.
fn check_sample_count(
    source: &Path,
    span: f64,
    d: usize,
    rate: f64,
    names: &CutNames,
    available: Option<f64>,
) -> Result<f64> {
    let count = (span * rate + 1e-9).floor() + 1.0;
    if count < 2.0 {
        return Err(bad(
            source,
            format!(
                "{} {} Hz gives {count} sample over the recording's {span} s; a demonstration needs at least 2 (a rate of at least {} Hz)",
                names.rate,
                num(rate),
                num(1.0 / span)
            ),
        ));
    }
    let need = count * bytes_per_sample(d);
    let available = available.unwrap_or(MEMORY_WITHOUT_MEMINFO);
    if need > available {
        return Err(bad(
            source,
            format!(
                "{} {} Hz makes {count:.3e} samples of the recording's {span} s, about {:.1} GB, more than the {:.1} GB this machine has available; lower the rate",
                names.rate,
                num(rate),
                need / 1e9,
                available / 1e9
            ),
        ));
    }
    Ok(need)
}

/// Resamples one recording (`t` strictly increasing, `q` rows of the chain's joints) at
/// `options.rate` and cuts it into demonstrations (see the module docs): the pipeline of
/// `taskseq demos import` and `taskseq.demos_from_joints`.
///
/// `available` is the memory (bytes) the resampled recording may take, when known
/// ([`crate::plan::available_memory`]; [`MEMORY_WITHOUT_MEMINFO`] otherwise): a rate that would
/// need more is refused with the estimate before anything is allocated.
///
/// # Errors
///
/// [`Error::InvalidInput`] for settings that fail [`CutOptions::check`]; [`Error::Parse`]
/// naming `source` when the rate gives fewer than 2 samples or more than memory holds, a window
/// holds fewer than 2 samples, or no motion lies between rests.
pub fn cut(
    chain: &Chain,
    source: &Path,
    t: &[f64],
    q: &[f64],
    options: &CutOptions,
    names: &CutNames,
    available: Option<f64>,
) -> Result<Cut> {
    options.check(names)?;
    let d = chain.dof();
    if t.len() < 2 || q.len() != t.len() * d {
        return Err(bad(
            source,
            format!(
                "{} sample(s) of {} value(s); a demonstration needs at least 2 samples of the chain's {d} joints",
                t.len(),
                q.len()
            ),
        ));
    }
    let need = check_sample_count(
        source,
        t[t.len() - 1] - t[0],
        d,
        options.rate,
        names,
        available,
    )?;
    let (t, q) = resample(t, q, d, options.rate);
    let (ranges, warnings) = if !options.windows.is_empty() {
        segments_by_windows(&t, &options.windows, source)?
    } else if options.at_rest {
        let r = segments_at_rest(&t, &q, d, options.rest_speed, options.rest_duration);
        if r.is_empty() {
            return Err(bad(
                source,
                format!(
                    "no motion between rests (joint speed below {} for the whole recording)",
                    options.rest_speed
                ),
            ));
        }
        (r, Vec::new())
    } else {
        (std::iter::once(0..t.len()).collect(), Vec::new())
    };
    let demos = ranges
        .into_iter()
        .map(|mut r| {
            if options.trim_rests {
                let k = trim_rests(
                    &t[r.clone()],
                    &q[r.start * d..r.end * d],
                    d,
                    options.rest_speed,
                );
                r = r.start + k.start..r.start + k.end;
            }
            let t0 = t[r.start];
            let ts: Vec<f64> = t[r.clone()].iter().map(|x| x - t0).collect();
            let qs = q[r.start * d..r.end * d].to_vec();
            demonstration_from_joints(chain, source, ts, qs)
        })
        .collect();
    Ok(Cut {
        demos,
        warnings,
        bytes: need,
    })
}
