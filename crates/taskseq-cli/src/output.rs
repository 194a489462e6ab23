//! A plan's outputs, written into a staging folder of the core's [`taskseq_core::atomic`]
//! (which replaces the target only once every file is complete; on any failure, a full disk
//! included, the target is either the old folder or the new one).

use taskseq_core::atomic::Staging;
use taskseq_core::plan::PlanResult;

use crate::failure::{Failure, runtime};
use crate::figures;

/// Writes plan.mcap (in `log`'s format), trajectory.csv and the figures into `staging` (the
/// summary is the caller's: `taskseq plan` writes it, a sweep's store writes it per variant, `tell`
/// its finished plan), and the controller-rate trajectory at `log.rate`, or else at the schedule's
/// `time.controller_rate`.
pub fn write_plan(staging: &Staging, result: &PlanResult, log: LogChoice) -> Result<(), Failure> {
    let log = LogChoice {
        rate: log.rate.or_else(|| schedule_rate(result)),
        ..log
    };
    let mcap_path = staging.path().join("plan.mcap");
    let cannot =
        |what: &str, e: std::io::Error| runtime(format!("{what} {}: {e}", mcap_path.display()));
    let file = std::fs::File::create(&mcap_path).map_err(|e| cannot("cannot create", e))?;
    let rates = match log.rate {
        Some(_) => taskseq_core::log::TrajectoryRates::Spline,
        None => taskseq_core::log::TrajectoryRates::Differences,
    };
    let w = taskseq_core::log::write_log_with(
        result,
        std::io::BufWriter::new(file),
        log.format,
        log.start_time,
        rates,
    )
    .map_err(|e| runtime(format!("{}: {e}", mcap_path.display())))?;
    let file = w
        .into_inner()
        .map_err(|e| cannot("cannot write", e.into_error()))?;
    file.sync_all().map_err(|e| cannot("cannot write", e))?;
    staging.file(
        "trajectory.csv",
        taskseq_core::log::trajectory_csv(result).as_bytes(),
    )?;
    if let Some(rate) = log.rate {
        let (name, csv) = controller_csv(result, rate)?;
        staging.file(&name, csv.as_bytes())?;
    }
    let figures_dir = staging.path().join("figures");
    std::fs::create_dir_all(&figures_dir)
        .map_err(|e| runtime(format!("cannot create {}: {e}", figures_dir.display())))?;
    for (name, svg) in
        figures::all(result).map_err(|e| runtime(format!("drawing the figures: {e}")))?
    {
        staging.file(&format!("figures/{name}"), svg.as_bytes())?;
    }
    Ok(())
}

/// The planned schedule's `time.controller_rate` (checked with the schedule).
fn schedule_rate(result: &PlanResult) -> Option<f64> {
    serde_json::from_str::<taskseq_core::plan::schedule::PlanConfig>(&result.schedule_json)
        .ok()
        .and_then(|cfg| cfg.time.controller_rate)
}

/// `plan --rate`: `trajectory_<rate>hz.csv`, the plan at the controller's rate (speed 1, from
/// and to rest at its first and last posture), named after the rate.
fn controller_csv(result: &PlanResult, rate: f64) -> Result<(String, String), Failure> {
    let spec = taskseq_core::motion::Resample {
        rate,
        ..Default::default()
    };
    let out = result
        .resample(&spec)
        .map_err(|e| runtime(format!("--rate {rate}: {e}")))?;
    let names = result.chain.joint_names();
    crate::cmd::export::warn_stretches(names, &out);
    let header = taskseq_core::ros2::msgs::Header {
        stamp: taskseq_core::ros2::msgs::Time::from_nanos(0),
        frame_id: result.chain.base().to_owned(),
    };
    let traj = crate::cmd::export::controller_trajectory(names, header, &out);
    Ok((
        format!("trajectory_{rate}hz.csv"),
        crate::cmd::export::csv(&traj),
    ))
}

/// The log format and time offset of plan.mcap.
#[derive(Debug, Clone, Copy)]
pub struct LogChoice {
    /// Encoding.
    pub format: taskseq_core::log::LogFormat,
    /// Offset of every log time, seconds.
    pub start_time: f64,
    /// `--rate`: also write the plan at this rate (`trajectory_<rate>hz.csv`), and give
    /// `/joint_trajectory` the spline's velocities and accelerations.
    pub rate: Option<f64>,
}
