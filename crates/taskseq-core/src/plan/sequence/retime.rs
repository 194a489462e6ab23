//! The mean timing of the states and each task's parts re-timed to it (docs/METHOD.md 12.5,
//! steps 3 and 4).

use std::collections::BTreeMap;

use super::{Base, Demonstration, TaskDuration, on_file};
use crate::demos::recording::demonstration_from_joints;
use crate::error::{Error, Result};

/// The mean timing of the states: per state the mean of its start over the demonstrations (s),
/// and the mean time of the demonstrations' last samples.
pub(super) struct Timing {
    /// Mean start of each state (the first is 0).
    pub(super) starts: Vec<f64>,
    /// Mean time of the last sample: the plan's duration.
    pub(super) duration: f64,
}

impl Timing {
    pub(super) fn of(starts: &[Vec<usize>], demos: &[Demonstration], dt: f64) -> Timing {
        let n = starts.len() as f64;
        let s = starts[0].len();
        let mean: Vec<f64> = (0..s)
            .map(|j| {
                let sum: f64 = starts.iter().zip(demos).map(|(st, d)| d.t[st[j]]).sum();
                sum / n
            })
            .collect();
        let last = demos.iter().map(|d| d.t[d.len() - 1]).sum::<f64>() / n;
        // The plan's grid ends on a sample, at least one step after the last state's mean start
        // (which a last state of one or two samples could otherwise outlast).
        let after_last = (mean[s - 1] / dt - 1e-9).ceil() + 1.0;
        let duration = (last / dt).round().max(after_last) * dt;
        Timing {
            starts: mean,
            duration,
        }
    }

    /// The mean time state `s` starts at (`S` is the end).
    pub(super) fn at(&self, s: usize) -> f64 {
        self.starts.get(s).copied().unwrap_or(self.duration)
    }

    /// The part of `demo` (segmented at `starts`) that `states` cover, from the first sample of
    /// its first state to the first of the next task (or the last sample), re-timed piecewise
    /// linearly so that each state's start falls on its mean start, onto the time step from 0.
    pub(super) fn retime(
        &self,
        base: &Base,
        demo: &Demonstration,
        starts: &[usize],
        states: std::ops::Range<usize>,
        name: &str,
    ) -> Result<Demonstration> {
        let dt = base.dt;
        let last = demo.len() - 1;
        let src: Vec<f64> = states
            .clone()
            .chain([states.end])
            .map(|s| demo.t[starts.get(s).copied().unwrap_or(last).min(last)])
            .collect();
        let dst: Vec<f64> = states
            .clone()
            .chain([states.end])
            .map(|s| self.at(s) - self.at(states.start))
            .collect();
        if src[src.len() - 1] <= src[0] || dst[dst.len() - 1] <= 0.0 {
            return Err(on_file(
                Error::Data(format!(
                    "task '{name}' is a single sample at t = {} s in its segmentation, too little to learn a task from (fewer states per task, or more samples: a smaller time.dt)",
                    src[0]
                )),
                &demo.path,
            ));
        }
        let d = base.chain.dof();
        let end = dst[dst.len() - 1];
        let n = (end / dt + 1e-9).floor() as usize + 1;
        let mut t = Vec::with_capacity(n);
        let mut q = Vec::with_capacity(n * d);
        let mut j = 0;
        for m in 0..n {
            let tau = m as f64 * dt;
            while j + 2 < dst.len() && tau > dst[j + 1] {
                j += 1;
            }
            let w = if dst[j + 1] > dst[j] {
                ((tau - dst[j]) / (dst[j + 1] - dst[j])).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let u = (src[j] + w * (src[j + 1] - src[j])) / dt;
            let a = (u.floor() as usize).min(last);
            let b = (a + 1).min(last);
            let f = u - a as f64;
            t.push(tau);
            q.extend((0..d).map(|i| {
                let (qa, qb) = (demo.q[a * d + i], demo.q[b * d + i]);
                if f <= 0.0 || a == b {
                    qa
                } else {
                    qa + f * (qb - qa)
                }
            }));
        }
        Ok(demonstration_from_joints(&base.chain, &demo.path, t, q))
    }
}

/// Per task, the mean and spread of its duration: from its switch in (0 for the first) to its
/// switch out (`lengths`, one step past the last sample, for the last).
pub(super) fn task_durations(
    names: &[String],
    switches: &[Vec<f64>],
    lengths: &[f64],
) -> BTreeMap<String, TaskDuration> {
    let n = lengths.len() as f64;
    names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let of = |i: usize| {
                let from = if k == 0 { 0.0 } else { switches[i][k - 1] };
                switches[i].get(k).copied().unwrap_or(lengths[i]) - from
            };
            let mean = (0..lengths.len()).map(of).sum::<f64>() / n;
            let var = (0..lengths.len())
                .map(|i| (of(i) - mean).powi(2))
                .sum::<f64>()
                / n;
            (
                name.clone(),
                TaskDuration {
                    mean,
                    std: var.sqrt(),
                },
            )
        })
        .collect()
}
