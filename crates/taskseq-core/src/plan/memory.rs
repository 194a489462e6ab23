//! The memory check before a plan allocates: the largest allocations a schedule drives, and the
//! refusal of one the machine cannot hold (instead of the allocator aborting the process).

use crate::error::{Error, Result};
use crate::plan::schedule::PlanConfig;

/// The largest allocations a plan makes, with the schedule field that drives each: the basis
/// functions Phi (N x O), the exact gradient's per-step storage (N x d^2 per start), the
/// covariance of CMA-ES and PI^BB-CMA (dim^2, dim = O d, three copies) and PI^2's rollouts
/// (L x dim noise per update). In bytes.
pub fn memory_estimate(cfg: &PlanConfig, d: usize) -> Vec<(&'static str, f64)> {
    let o = &cfg.optimizer;
    let n = cfg.time.n_steps() as f64;
    let basis = o.basis.count as f64;
    let dim = basis * d as f64;
    let d2 = (d * d) as f64;
    let mut out = vec![("optimizer.basis.count", 8.0 * n * basis)];
    out.push((
        "time.dt",
        8.0 * n * (d2 + 8.0 * d as f64) * o.repetitions.max(1) as f64,
    ));
    out.push(("optimizer.basis.count", 3.0 * 8.0 * dim * dim));
    out.push(("optimizer.rollouts", 8.0 * o.rollouts as f64 * dim * 2.0));
    out
}

/// Refuses a schedule whose largest allocation exceeds `available` bytes (when known), naming the
/// field that drives it and the estimate, instead of letting the allocator abort the process.
pub(super) fn check_memory(cfg: &PlanConfig, d: usize, available: Option<f64>) -> Result<()> {
    let Some(available) = available else {
        return Ok(());
    };
    let (field, need) = memory_estimate(cfg, d)
        .into_iter()
        .fold(("", 0.0), |a, b| if b.1 > a.1 { b } else { a });
    if need > available {
        return Err(Error::Config {
            path: cfg.source.clone(),
            field: field.to_owned(),
            message: format!(
                "this schedule needs about {:.1} GB for one allocation driven by {field} (N = {} grid steps, {} basis functions, d = {d}), more than the {:.1} GB this machine has available",
                need / 1e9,
                cfg.time.n_steps(),
                cfg.optimizer.basis.count,
                available / 1e9
            ),
        });
    }
    Ok(())
}

/// `MemAvailable` from /proc/meminfo in bytes (Linux); None elsewhere.
pub fn available_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}
