//! `taskseq sweep`: one schedule planned for every variant of a grid, on local cores.
//!
//! The variants come from the core (`taskseq_core::plan::sweep`), which also builds the rows, so
//! this table matches `taskseq.sweep`'s in Python column for column. Each worker thread plans one
//! variant at a time on one rollout thread; a plan is deterministic, so a variant's row does not
//! depend on `--jobs` or on which variants ran next to it.
//!
//! OUT holds `results.csv`, `results.json`, `best_cost.svg` and `variants/<id>/` per variant:
//! `variant.json` (id, overrides, error, wall time) and `summary.json` (or, with
//! `--full-outputs`, everything `taskseq plan` writes). A variant's folder appears whole (it is
//! staged and renamed), so after an interrupted sweep `--resume` reruns exactly the variants that
//! have no folder.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use serde_json::Value;
use taskseq_core::Error;
use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::plan::sweep::{self, Variant, store};
use taskseq_core::plan::{PlanOptions, plan};

use crate::failure::{Failure, bad_data, runtime, usage};
use crate::guard::{Output, refuse_overwriting};
use crate::output::{LogChoice, write_plan};
use crate::terminal::progress_bar;

/// What `taskseq sweep` was asked to do.
pub struct SweepArgs {
    /// The schedule every variant starts from.
    pub schedule: PathBuf,
    /// The grid or variant list (JSON).
    pub grid: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// Plans run at once.
    pub jobs: usize,
    /// Keep the variants OUT already holds.
    pub resume: bool,
    /// Write every plan output per variant, not just its summary.
    pub full_outputs: bool,
    /// No progress bar.
    pub quiet: bool,
    /// plan.mcap's format with `full_outputs`.
    pub log: LogChoice,
}

/// What a finished sweep reports.
pub struct SweepReport {
    /// Variants in the sweep.
    pub total: usize,
    /// Variants whose plan failed (their row carries the error).
    pub failed: usize,
    /// Variants taken from an earlier run (`--resume`).
    pub resumed: usize,
}

fn read_json(path: &Path) -> Result<Value, Failure> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| {
        Error::Parse {
            path: path.to_owned(),
            position: Some((e.line(), e.column())),
            message: e.to_string(),
        }
        .into()
    })
}

/// A finished variant: its row (without position) as the table wants it.
struct Done {
    index: usize,
    row: Vec<(String, Value)>,
    error: bool,
    cost: Option<f64>,
}

/// A variant an earlier run finished (`--resume`), read back by the core's sweep store.
fn load_finished(variants_dir: &Path, v: &Variant) -> Option<Done> {
    let f = store::load_finished(variants_dir, v)?;
    Some(match (&f.summary, &f.error) {
        (Some(summary), _) => Done {
            index: v.index,
            row: sweep::row(v, Ok(summary), f.wall_s),
            error: false,
            cost: summary.get("cost_final").and_then(Value::as_f64),
        },
        (None, e) => Done {
            index: v.index,
            row: sweep::row(v, Err(e.as_deref().unwrap_or_default()), f.wall_s),
            error: true,
            cost: None,
        },
    })
}

/// Plans one variant and writes its folder; a failure of the plan is the row's error, a failure
/// to write the folder fails the sweep.
fn run_variant(
    base: &Value,
    v: &Variant,
    args: &SweepArgs,
    base_dir: &Path,
    variants_dir: &Path,
) -> Result<Done, Failure> {
    let start = Instant::now();
    let outcome = (|| -> Result<_, Error> {
        let schedule = sweep::apply_overrides(base, &v.overrides)?;
        let text = serde_json::to_string(&schedule)
            .map_err(|e| Error::config("schedule", format!("cannot encode: {e}")))?;
        let cfg = PlanConfig::from_json(&text, Some(&args.schedule), base_dir)?.check()?;
        let options = PlanOptions {
            threads: 1,
            ..Default::default()
        };
        let result = plan(&cfg, &options, &|_| {})?;
        let summary = serde_json::to_value(result.summary())
            .map_err(|e| Error::Data(format!("encoding the summary: {e}")))?;
        Ok((result, summary))
    })();
    let wall = start.elapsed().as_secs_f64();
    Ok(match outcome {
        Ok((result, summary)) => {
            store::write_variant(variants_dir, v, Ok(&summary), wall, |staging| {
                if args.full_outputs {
                    write_plan(staging, &result, args.log)
                        .map_err(|f| Error::Runtime(f.message))?;
                }
                Ok(())
            })?;
            Done {
                index: v.index,
                row: sweep::row(v, Ok(&summary), wall),
                error: false,
                cost: Some(result.optimized.cost),
            }
        }
        Err(e) => {
            let message = e.to_string();
            store::write_variant(variants_dir, v, Err(&message), wall, |_| Ok(()))?;
            Done {
                index: v.index,
                row: sweep::row(v, Err(&message), wall),
                error: true,
                cost: None,
            }
        }
    })
}

/// Plans `pending` on `args.jobs` threads, one plan each, and returns their outcomes as they
/// finish; a failure to write a variant's folder stops the sweep after the running plans.
fn plan_pending(
    args: &SweepArgs,
    base: &Value,
    base_dir: &Path,
    variants_dir: &Path,
    pending: &[&Variant],
) -> Result<Vec<Done>, Failure> {
    let mut done = Vec::new();
    let bar = progress_bar("sweeping", pending.len() as u64, args.quiet);
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<Result<Done, Failure>>();
    let mut write_failure = None;
    std::thread::scope(|s| {
        for _ in 0..args.jobs.min(pending.len()).max(1) {
            let tx = tx.clone();
            let next = &next;
            s.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(v) = pending.get(i) else { break };
                    let r = run_variant(base, v, args, base_dir, variants_dir);
                    let stop = r.is_err();
                    if tx.send(r).is_err() || stop {
                        // Claim the rest so every worker stops after its current plan.
                        next.store(pending.len(), Ordering::Relaxed);
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut best = f64::INFINITY;
        for r in rx {
            match r {
                Ok(d) => {
                    if let Some(c) = d.cost {
                        best = best.min(c);
                        bar.set_message(format!("best cost {best:.1}"));
                    }
                    done.push(d);
                    bar.inc(1);
                }
                Err(f) => write_failure = Some(f),
            }
        }
    });
    bar.finish_and_clear();
    if let Some(f) = write_failure {
        return Err(f);
    }

    Ok(done)
}

/// `results.csv`, `results.json` and `best_cost.svg` of the finished variants (in order).
fn write_tables(out: &Path, variants: &[Variant], done: &[Done]) -> Result<(), Failure> {
    let rows: Vec<Vec<(String, Value)>> = done.iter().map(|d| d.row.clone()).collect();
    taskseq_core::atomic::write_file(&out.join("results.csv"), sweep::table_csv(&rows).as_bytes())?;
    taskseq_core::atomic::write_file(
        &out.join("results.json"),
        sweep::table_json(&rows).as_bytes(),
    )?;
    let costs: Vec<(usize, f64)> = done
        .iter()
        .filter_map(|d| d.cost.map(|c| (d.index, c)))
        .collect();
    let svg = crate::figures::sweep::best_cost(variants, &costs)
        .map_err(|e| runtime(format!("drawing best_cost.svg: {e}")))?;
    taskseq_core::atomic::write_file(&out.join("best_cost.svg"), svg.as_bytes())?;
    if let Some(best) = done
        .iter()
        .filter_map(|d| d.cost.map(|c| (c, d.index)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
    {
        tracing::info!(
            "best cost {:.1}: variant {} {}",
            best.0,
            variants[best.1].id,
            variants[best.1].overrides_json()
        );
    }
    tracing::info!("wrote {}", out.display());
    Ok(())
}

/// Refuses an `--out` whose table, figure or variant folders would replace the schedule, the
/// grid or a file the schedule reads.
fn refuse_overwriting_inputs(
    args: &SweepArgs,
    base: &Value,
    base_dir: &Path,
    variants_dir: &Path,
) -> Result<(), Failure> {
    let mut inputs = vec![args.schedule.clone(), args.grid.clone()];
    if let Ok(cfg) = PlanConfig::from_json(&base.to_string(), Some(&args.schedule), base_dir)
        && let Ok((urdf, demos)) = taskseq_core::plan::input_files(&cfg)
    {
        inputs.push(urdf);
        inputs.extend(demos.into_iter().flatten());
    }
    for name in ["results.csv", "results.json", "best_cost.svg"] {
        refuse_overwriting("--out", Output::File(&args.out.join(name)), &inputs)?;
    }
    refuse_overwriting("--out", Output::Folder(variants_dir), &inputs)
}

/// Runs the sweep and warns with the count of failed variants.
pub fn run(args: &SweepArgs) -> Result<(), Failure> {
    let r = sweep(args)?;
    if r.failed > 0 {
        tracing::warn!(
            "{} of {} variant(s) failed: their error is in the error column of results.csv",
            r.failed,
            r.total
        );
    }
    if r.resumed > 0 {
        tracing::info!("{} variant(s) resumed from the earlier run", r.resumed);
    }
    Ok(())
}

/// The sweep itself; see the module documentation.
fn sweep(args: &SweepArgs) -> Result<SweepReport, Failure> {
    let base = read_json(&args.schedule)?;
    if !base.is_object() {
        return Err(Error::config("schedule", "expected a JSON object").into());
    }
    let spec = read_json(&args.grid)?;
    let variants = sweep::variants(&spec)
        .and_then(|vs| sweep::check_variants(&base, &vs).map(|()| vs))
        .map_err(|e| bad_data(&args.grid, e))?;
    let base_dir = args
        .schedule
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    refuse_overwriting_inputs(args, &base, &base_dir, &store::variants_dir(&args.out))?;
    store::refuse_occupied(&args.out, args.resume, "--resume", "--out")
        .map_err(|e| usage(e.to_string()))?;
    let variants_dir = store::open(&args.out)?;

    let mut done: Vec<Done> = Vec::new();
    let mut pending: Vec<&Variant> = Vec::new();
    for v in &variants {
        match load_finished(&variants_dir, v) {
            Some(d) if args.resume => done.push(d),
            _ => pending.push(v),
        }
    }
    let resumed = done.len();
    tracing::info!(
        "sweeping {} variant(s) of {} ({} to plan, {} resumed) on {} job(s)",
        variants.len(),
        args.schedule.display(),
        pending.len(),
        resumed,
        args.jobs
    );

    let planned = plan_pending(args, &base, &base_dir, &variants_dir, &pending)?;
    done.extend(planned);
    done.sort_by_key(|d| d.index);
    let failed = done.iter().filter(|d| d.error).count();
    write_tables(&args.out, &variants, &done)?;
    Ok(SweepReport {
        total: variants.len(),
        failed,
        resumed,
    })
}
