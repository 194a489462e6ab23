//! `taskseq sequence learn`: a schedule learned from demonstrations of the whole sequence
//! (the core's `plan::sequence`), written with its re-timed demonstrations, its segmentation and
//! the segmentation's figure into one folder that appears whole or not at all.

use std::path::{Path, PathBuf};

use taskseq_core::atomic::Staging;
use taskseq_core::demos::file::expand_patterns;
use taskseq_core::mixture::sequence::SequenceConfig;
use taskseq_core::plan::sequence::{Base, SequenceSettings, learn};

use crate::failure::{Failure, runtime, usage};
use crate::figures::segmentation::segmentation;
use crate::guard::{Output, refuse_overwriting};

/// `sequence learn`'s options.
pub struct LearnArgs {
    /// The base schedule.
    pub schedule: PathBuf,
    /// Demonstrations of the whole sequence: files, folders or glob patterns.
    pub demos: Vec<String>,
    /// The output folder.
    pub out: PathBuf,
    /// The tasks' names (empty: task_1 .. task_K).
    pub names: Vec<String>,
    /// Joint-state topic of bags and MCAP files.
    pub topic: String,
    /// The learned tasks' space (default: from the demonstrations).
    pub space: Option<taskseq_core::plan::schedule::Space>,
    /// The model's settings.
    pub model: SequenceConfig,
}

/// Learns the sequence and writes OUT.
pub fn learn_sequence(args: &LearnArgs) -> Result<(), Failure> {
    let settings = SequenceSettings {
        model: args.model.clone(),
        names: args.names.clone(),
        space: args.space,
    };
    // The flags alone are a usage error, before anything is read.
    settings
        .check()
        .map_err(|e| usage(flag_error(&e.to_string())))?;
    let base = Base::from_file(&args.schedule)?;
    let files = expand_patterns(&args.demos, Path::new("."), "--demos")?;
    let mut inputs = files.clone();
    inputs.extend([args.schedule.clone(), base.urdf().to_owned()]);
    refuse_overwriting("--out", Output::Folder(&args.out), &inputs)?;
    // Fail on an unwritable OUT before the work.
    let staging = Staging::new(&args.out)?;
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    let (demos, warnings) = base.read_demos(&names, Path::new("."), &args.topic, "--demos")?;
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let learned = learn(&base, &demos, &settings)?;
    for w in &learned.warnings {
        tracing::warn!("{w}");
    }
    let svg = segmentation(&learned).map_err(|e| runtime(format!("drawing the figure: {e}")))?;
    for (name, bytes) in learned.files(base.chain())? {
        staging.file(&name, &bytes)?;
    }
    staging.file("segmentation.svg", svg.as_bytes())?;
    staging.commit()?;
    report(&learned, &args.out);
    Ok(())
}

/// A settings error in the flags' names (`names` is `--names`, `n_tasks` `--tasks`, ...).
fn flag_error(message: &str) -> String {
    fn flag(field: &str) -> &str {
        match field {
            "names" => "--names",
            "n_tasks" => "--tasks",
            "states_per_task" => "--states-per-task",
            "reg_covar" => "--reg-covar",
            "max_iter" => "--max-iter",
            "tol" => "--tol",
            other => other,
        }
    }
    match message.split_once(": ") {
        Some((field, rest)) => format!("{}: {rest}", flag(field)),
        None => message.to_owned(),
    }
}

/// The one-line summary: the switch times learned and where the schedule is.
fn report(learned: &taskseq_core::plan::sequence::LearnedSequence, out: &Path) {
    let s = &learned.segmentation;
    let switches: Vec<String> = s
        .switch_times_mean
        .iter()
        .zip(&s.switch_times_std)
        .map(|(m, sd)| format!("{m:.3} ± {sd:.3} s"))
        .collect();
    tracing::info!(
        "learned {} tasks from {} demonstration(s) (EM: {} iterations{}); switch times {}; wrote {}; plan it with: taskseq plan --schedule {}",
        s.tasks.len(),
        s.demos.len(),
        s.n_iter,
        if s.converged { "" } else { ", not converged" },
        if switches.is_empty() {
            "none".to_owned()
        } else {
            switches.join(", ")
        },
        out.display(),
        out.join("schedule.json").display()
    );
}
