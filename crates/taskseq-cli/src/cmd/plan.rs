//! `taskseq plan`: a schedule to its plan, written atomically into one folder (plan.mcap,
//! trajectory.csv, summary.json, figures/).

use std::path::{Path, PathBuf};

use taskseq_core::atomic::Staging;
use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::plan::{PlanOptions, PlanResult, plan};

use crate::failure::{Failure, runtime, usage};
use crate::guard::{Output, refuse_overwriting};
use crate::output::{LogChoice, write_plan};
use crate::terminal::{print_json, progress_bar};

/// `plan`'s options.
pub struct PlanArgs {
    /// The schedule file.
    pub schedule: PathBuf,
    /// The output folder (default `taskseq-out/<schedule stem>`).
    pub out: Option<PathBuf>,
    /// Rollout threads (default: every core).
    pub threads: Option<usize>,
    /// Overrides `optimizer.seed`.
    pub seed: Option<u64>,
    /// Also print summary.json on stdout.
    pub json: bool,
    /// No progress bar.
    pub quiet: bool,
    /// plan.mcap's format and time shift.
    pub log: LogChoice,
    /// Sets `robot.allow_fk_mismatch`.
    pub allow_fk_mismatch: bool,
}

/// Plans the schedule and writes its folder; nothing is left in it when the run fails.
pub fn run(args: &PlanArgs) -> Result<(), Failure> {
    if !(0.0..=2e9).contains(&args.log.start_time) {
        return Err(usage(format!(
            "--start-time must be finite, >= 0 and <= 2e9 seconds, got {}",
            args.log.start_time
        )));
    }
    if let Some(r) = args.log.rate {
        crate::cmd::export::check_rate(r)?;
    }
    let schedule = &args.schedule;
    let mut cfg = PlanConfig::from_file(schedule)?;
    cfg.robot.allow_fk_mismatch |= args.allow_fk_mismatch;
    let cfg = cfg.check()?;
    if args.log.rate.is_some() && cfg.robot.acceleration_limits.is_none() {
        return Err(usage(format!(
            "--rate needs the joints' acceleration limits: {} sets no robot.acceleration_limits",
            schedule.display()
        )));
    }
    let out = args.out.clone().unwrap_or_else(|| default_out(schedule));
    // The output folder is replaced whole: it may not hold the schedule or a file it reads.
    // (Inputs that cannot be listed are the plan's error to report, in its order.)
    let mut inputs = vec![schedule.to_owned()];
    if let Ok((urdf, demos)) = taskseq_core::plan::input_files(&cfg) {
        inputs.push(urdf);
        inputs.extend(demos.into_iter().flatten());
    }
    refuse_overwriting("--out", Output::Folder(&out), &inputs)?;
    // Fail fast on an unusable output folder, before the (possibly long) plan.
    let staging = Staging::new(&out)?;
    tracing::info!(
        "planning {} task(s) from {}",
        cfg.tasks.len(),
        schedule.display()
    );
    let total = (cfg.optimizer.repetitions * cfg.optimizer.updates) as u64;
    let bar = progress_bar("optimizing", total, args.quiet);
    let options = PlanOptions {
        threads: args.threads.unwrap_or(0),
        seed: args.seed,
        ..Default::default()
    };
    let result = plan(&cfg, &options, &|p| {
        bar.set_length(p.total as u64);
        bar.set_position(p.done as u64);
        bar.set_message(format!(
            "(repetition or start {}: cost {:.1})",
            p.repetition + 1,
            p.cost
        ));
    });
    bar.finish_and_clear();
    let result = result?;
    for w in &result.warnings {
        tracing::warn!("{w}");
    }
    let text = summary_text(&result)?;
    staging.file("summary.json", text.as_bytes())?;
    write_plan(&staging, &result, args.log)?;
    staging.commit()?;
    report(&result, &out);
    if args.json {
        let summary: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| runtime(format!("encoding the summary: {e}")))?;
        print_json(&summary)?;
    }
    Ok(())
}

/// summary.json's text (pretty-printed).
pub fn summary_text(result: &PlanResult) -> Result<String, Failure> {
    serde_json::to_value(result.summary())
        .and_then(|v| serde_json::to_string_pretty(&v))
        .map_err(|e| runtime(format!("encoding the summary: {e}")))
}

/// `taskseq-out/<schedule file stem>`.
fn default_out(schedule: &Path) -> PathBuf {
    let stem = schedule
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "plan".into());
    PathBuf::from("taskseq-out").join(stem)
}

/// The one line that says how the plan went.
fn report(result: &PlanResult, out: &Path) {
    tracing::info!(
        "cost {:.1} -> {:.1} (best: repetition {}, update {}); tracking error {:.2} mm; {} joint-limit violation(s); wrote {}",
        result.plain_ik.cost,
        result.optimized.cost,
        result.optimizer.best_repetition + 1,
        result.optimizer.best_update,
        result.optimized.tracking_error_max * 1e3,
        result.optimized.limits.count,
        out.display()
    );
}
