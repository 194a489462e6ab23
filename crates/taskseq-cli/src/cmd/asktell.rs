//! `taskseq ask` / `taskseq tell`: a plan's optimization run through files, one batch at a time,
//! for robot programs in any language (dmpbbo's step-by-step workflow; docs/METHOD.md 11.7).
//!
//! The state folder DIR holds:
//! - `state.json`: the schedule, the seed and every cost told (written atomically after each
//!   `tell`: a crash loses at most the batch being run);
//! - `batch/`: written by `ask` (and replaced whole), the batch to run: `batch.json` (its
//!   number, and per Theta its file, the model's cost of it, `null` where the rollout leaves the
//!   tracking tolerance, and its limit violations on the grid) and one `rollout_<i>.csv` per
//!   Theta (`t` then the joints, in the plan's time); `tell` removes it;
//! - `plan/`: once the optimizer finished, the plan's folder as `taskseq plan` writes it.

use std::path::{Path, PathBuf};

use serde_json::{Value, json};
use taskseq_core::atomic::Staging;
use taskseq_core::plan::schedule::{OptimizerMethod, PlanConfig};
use taskseq_core::plan::{AskTell, AskTellState};

use crate::failure::{Failure, bad_data, runtime, usage};
use crate::output::{LogChoice, write_plan};

/// `ask`'s options.
pub struct AskArgs {
    /// The state folder.
    pub state: PathBuf,
    /// The schedule of a new optimization (only when DIR holds none).
    pub schedule: Option<PathBuf>,
    /// Overrides `optimizer.method` of a new optimization.
    pub method: Option<OptimizerMethod>,
    /// Overrides `optimizer.seed` of a new optimization.
    pub seed: Option<u64>,
    /// Write the trajectories at this rate instead of the plan's grid.
    pub rate: Option<f64>,
}

/// `tell`'s options.
pub struct TellArgs {
    /// The state folder.
    pub state: PathBuf,
    /// A JSON file of costs, one per Theta of the batch.
    pub costs: Option<PathBuf>,
    /// A folder of measured trajectories, one CSV per rollout file of the batch.
    pub measured: Option<PathBuf>,
}

/// Writes the batch to run into `DIR/batch/` (starting the optimization from `--schedule` when
/// DIR holds none); once the optimizer finished, says so and writes `DIR/plan/` if missing.
pub fn ask(args: &AskArgs) -> Result<(), Failure> {
    if let Some(r) = args.rate {
        crate::cmd::export::check_rate(r)?;
        if r < 1.0 {
            return Err(usage(format!("--rate {r}: must be at least 1 Hz")));
        }
    }
    let state_file = args.state.join("state.json");
    let a = if state_file.exists() {
        if args.schedule.is_some() || args.method.is_some() || args.seed.is_some() {
            return Err(usage(format!(
                "{} already holds an optimization: drop --schedule, --method and --seed to go on with it, or choose another --state",
                args.state.display()
            )));
        }
        load(&state_file)?
    } else {
        let Some(schedule) = &args.schedule else {
            return Err(usage(format!(
                "{} holds no optimization (no state.json): start one with --schedule FILE",
                args.state.display()
            )));
        };
        for leftover in ["batch", "plan"] {
            if args.state.join(leftover).exists() {
                return Err(usage(format!(
                    "{} has a {leftover}/ folder but no state.json (another optimization's?): choose an empty --state",
                    args.state.display()
                )));
            }
        }
        let cfg = PlanConfig::from_file(schedule)?.check()?;
        std::fs::create_dir_all(&args.state)
            .map_err(|e| runtime(format!("cannot create {}: {e}", args.state.display())))?;
        let a = AskTell::new(&cfg, args.method, args.seed)?;
        save(&a, &state_file)?;
        tracing::info!(
            "started a {} optimization of {} parameters from {} in {}",
            a.method().name(),
            a.n_params(),
            schedule.display(),
            args.state.display()
        );
        a
    };
    if a.done() {
        finished(&a, &args.state)?;
        return remove_batch(&args.state);
    }
    write_batch(&a, &args.state, args.rate)
}

/// Tells the costs of `DIR/batch/` (from COSTS.json or the measured trajectories), saves the
/// state, and writes `DIR/plan/` when that was the last batch.
pub fn tell(args: &TellArgs) -> Result<(), Failure> {
    let state_file = args.state.join("state.json");
    if !state_file.exists() {
        return Err(usage(format!(
            "{} holds no optimization (no state.json): start one with `taskseq ask --state {} --schedule FILE`",
            args.state.display(),
            args.state.display()
        )));
    }
    let mut a = load(&state_file)?;
    if a.done() {
        finished(&a, &args.state)?;
        return Err(usage(format!(
            "the optimization in {} is finished: there is no batch to tell (its plan is in {})",
            args.state.display(),
            args.state.join("plan").display()
        )));
    }
    let rollouts = asked_batch(&a, &args.state)?;
    let costs = match (&args.costs, &args.measured) {
        (Some(file), None) => read_costs(file, a.batches_told())?,
        (None, Some(dir)) => measured_costs(&a, dir, &rollouts)?,
        _ => return Err(usage("give either COSTS.json or --measured DIR")),
    };
    a.tell(&costs).map_err(|e| match &args.costs {
        Some(file) => bad_data(file, e),
        None => Failure::from(e),
    })?;
    save(&a, &state_file)?;
    // The batch told is gone: its files cannot be told again by mistake.
    remove_batch(&args.state)?;
    let best = a.best().map_or(f64::NAN, |b| b.1);
    tracing::info!(
        "told batch {} ({} costs); best cost so far {best:.1}",
        a.batches_told() - 1,
        costs.len()
    );
    if a.done() {
        finished(&a, &args.state)?;
    } else {
        tracing::info!(
            "run `taskseq ask --state {}` for the next batch",
            args.state.display()
        );
    }
    Ok(())
}

/// The optimization saved in `state_file`.
fn load(state_file: &Path) -> Result<AskTell, Failure> {
    let text = std::fs::read_to_string(state_file)
        .map_err(|e| runtime(format!("cannot read {}: {e}", state_file.display())))?;
    let state = AskTellState::from_json(&text, &state_file.display().to_string())?;
    AskTell::load(&state).map_err(|e| match e {
        taskseq_core::Error::InvalidInput { .. } => bad_data(state_file, e),
        other => other.into(),
    })
}

fn save(a: &AskTell, state_file: &Path) -> Result<(), Failure> {
    taskseq_core::atomic::write_file(state_file, a.state().to_json().as_bytes())?;
    Ok(())
}

/// `DIR/batch/`, replaced whole: batch.json and one trajectory CSV per Theta.
fn write_batch(a: &AskTell, dir: &Path, rate: Option<f64>) -> Result<(), Failure> {
    let batch = a.ask().expect("a running optimization asks");
    let staging = Staging::new(&dir.join("batch"))?;
    let names = a.joint_names();
    let mut rollouts = Vec::with_capacity(batch.len());
    for (i, theta) in batch.iter().enumerate() {
        let grid = match a.trajectory(theta) {
            Ok(g) => g,
            Err(e) => {
                tracing::warn!("rollout {i} is not written ({e}); tell null (+inf) as its cost");
                rollouts.push(json!({"file": null, "error": e.to_string(), "theta": theta}));
                continue;
            }
        };
        let (t, q) = match rate {
            None => grid.clone(),
            Some(r) => a.trajectory_at(theta, r)?,
        };
        let file = rollout_file(i);
        staging.file(&file, trajectory_csv(names, &t, &q).as_bytes())?;
        let model = a.cost(&grid.0, &grid.1)?;
        let [position, velocity, acceleration] = a.limit_violations(&grid.1);
        rollouts.push(json!({
            "file": file,
            "model_cost": model.is_finite().then_some(model),
            "limit_violations": {
                "position": position.count,
                "velocity": velocity.count,
                "acceleration": acceleration.count,
            },
            "theta": theta,
        }));
    }
    let (repetition, update) = a.progress().map_or((Value::Null, Value::Null), |p| {
        (p.repetition.into(), p.update.into())
    });
    let doc = json!({
        "batch": a.batches_told(),
        "method": a.method().name(),
        "repetition": repetition,
        "update": update,
        "n_params": a.n_params(),
        "joint_names": names,
        "rollouts": rollouts,
    });
    let text = serde_json::to_string_pretty(&doc).map_err(|e| runtime(e.to_string()))?;
    staging.file("batch.json", text.as_bytes())?;
    staging.commit()?;
    tracing::info!(
        "batch {}: {} trajector{} to run in {}; then `taskseq tell --state {} COSTS.json` (or --measured DIR)",
        a.batches_told(),
        batch.len(),
        if batch.len() == 1 { "y" } else { "ies" },
        dir.join("batch").display(),
        dir.display()
    );
    Ok(())
}

/// The rollouts of `DIR/batch/batch.json`, which must be the batch asked: a tell without it
/// (no `ask` since the last tell) or with another batch's (a stale folder) is refused, so that
/// a batch is never told twice.
fn asked_batch(a: &AskTell, dir: &Path) -> Result<Vec<Value>, Failure> {
    let marker = dir.join("batch").join("batch.json");
    let asked = a.batches_told();
    let Ok(text) = std::fs::read_to_string(&marker) else {
        return Err(usage(format!(
            "{} holds no batch to tell (batch {asked} is asked): run `taskseq ask --state {}` first, then run its trajectories",
            dir.display(),
            dir.display()
        )));
    };
    let doc: Value = serde_json::from_str(&text)
        .map_err(|e| bad_data(&marker, format!("line {}: {e}", e.line())))?;
    let number = doc.get("batch").and_then(Value::as_u64);
    if number != Some(asked as u64) {
        return Err(usage(format!(
            "{} is batch {}, but batch {asked} is asked (it was told already): run `taskseq ask --state {}` for the batch asked",
            marker.display(),
            number.map_or("?".into(), |n| n.to_string()),
            dir.display()
        )));
    }
    match doc.get("rollouts") {
        Some(Value::Array(r)) => Ok(r.clone()),
        _ => Err(bad_data(&marker, "no \"rollouts\" list")),
    }
}

/// The name of rollout `i`'s CSV.
fn rollout_file(i: usize) -> String {
    format!("rollout_{i:03}.csv")
}

/// `t` then the joints, each value as its shortest exact decimal.
fn trajectory_csv(names: &[String], t: &[f64], q: &[f64]) -> String {
    use std::fmt::Write;
    let d = names.len();
    let mut s = format!("t,{}\n", names.join(","));
    for (n, row) in q.chunks(d).enumerate() {
        let _ = write!(s, "{}", t[n]);
        for v in row {
            let _ = write!(s, ",{v}");
        }
        s.push('\n');
    }
    s
}

/// COSTS.json: a list of costs (`null` for a failed run), or `{"batch": k, "costs": [...]}`
/// whose `batch` must be the one asked (so that a batch is never told twice).
fn read_costs(file: &Path, asked: usize) -> Result<Vec<f64>, Failure> {
    let text = std::fs::read_to_string(file).map_err(|e| Failure {
        code: if e.kind() == std::io::ErrorKind::NotFound {
            crate::failure::EXIT_NOINPUT
        } else {
            1
        },
        message: format!("cannot read {}: {e}", file.display()),
    })?;
    let doc: Value = serde_json::from_str(&text)
        .map_err(|e| bad_data(file, format!("line {}: {e}", e.line())))?;
    let list = match &doc {
        Value::Array(list) => list,
        Value::Object(o) => {
            if let Some(k) = o.get("batch")
                && k.as_u64() != Some(asked as u64)
            {
                return Err(bad_data(
                    file,
                    format!(
                        "the costs are of batch {k}, but batch {asked} is asked (batches before it were told already)"
                    ),
                ));
            }
            match o.get("costs") {
                Some(Value::Array(list)) => list,
                _ => {
                    return Err(bad_data(
                        file,
                        "expected \"costs\": [numbers, or null for a failed run]",
                    ));
                }
            }
        }
        _ => {
            return Err(bad_data(
                file,
                "expected a list of costs or {\"batch\": k, \"costs\": [...]}",
            ));
        }
    };
    list.iter()
        .enumerate()
        .map(|(i, c)| match c {
            Value::Null => Ok(f64::INFINITY),
            Value::Number(x) => x
                .as_f64()
                .ok_or_else(|| bad_data(file, format!("cost {i}: {x} is not a number"))),
            other => Err(bad_data(
                file,
                format!("cost {i}: expected a number or null (a failed run), got {other}"),
            )),
        })
        .collect()
}

/// The costs of the measured trajectories in `dir`: one CSV per rollout of the batch, named as
/// `ask` named them, with a `t` column (the plan's time) and a column per joint. A rollout
/// `ask` could not write (`"file": null`) costs +inf.
fn measured_costs(a: &AskTell, dir: &Path, rollouts: &[Value]) -> Result<Vec<f64>, Failure> {
    let names = a.joint_names();
    rollouts
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let Some(file) = r.get("file").and_then(Value::as_str) else {
                return Ok(f64::INFINITY);
            };
            let path = dir.join(file);
            let text = std::fs::read_to_string(&path).map_err(|e| Failure {
                code: crate::failure::EXIT_NOINPUT,
                message: format!(
                    "cannot read {} (the measured trajectory of rollout {i} of {}): {e}",
                    path.display(),
                    rollouts.len()
                ),
            })?;
            let table = taskseq_core::demos::file::parse_table(&text, &path)?;
            let column = |name: &str| {
                table.names.iter().position(|n| n == name).ok_or_else(|| {
                    bad_data(
                        &path,
                        format!("no column '{name}' (columns: {})", table.names.join(", ")),
                    )
                })
            };
            let tc = column("t")?;
            let cols = names
                .iter()
                .map(|n| column(n))
                .collect::<Result<Vec<_>, _>>()?;
            let t: Vec<f64> = table.rows.iter().map(|r| r[tc]).collect();
            let q: Vec<f64> = table
                .rows
                .iter()
                .flat_map(|r| cols.iter().map(|&c| r[c]))
                .collect();
            a.cost(&t, &q).map_err(|e| bad_data(&path, e))
        })
        .collect()
}

/// Writes `DIR/plan/` (as `taskseq plan` writes its folder) unless it exists.
fn finished(a: &AskTell, dir: &Path) -> Result<(), Failure> {
    let out = dir.join("plan");
    if !out.exists() {
        let result = a.result()?;
        for w in &result.warnings {
            tracing::warn!("{w}");
        }
        let staging = Staging::new(&out)?;
        let summary = crate::cmd::plan::summary_text(&result)?;
        staging.file("summary.json", summary.as_bytes())?;
        let log = LogChoice {
            format: taskseq_core::log::LogFormat::Ros2,
            start_time: 0.0,
            rate: None,
        };
        write_plan(&staging, &result, log)?;
        staging.commit()?;
    }
    let best = a.best().map_or(f64::NAN, |b| b.1);
    tracing::info!(
        "the optimization is finished after {} batches (best cost {best:.1}); its plan is in {}",
        a.batches_told(),
        out.display()
    );
    Ok(())
}

/// Removes `DIR/batch/` (nothing is left to run).
fn remove_batch(dir: &Path) -> Result<(), Failure> {
    let batch = dir.join("batch");
    if batch.exists() {
        std::fs::remove_dir_all(&batch)
            .map_err(|e| runtime(format!("cannot remove {}: {e}", batch.display())))?;
    }
    Ok(())
}
