//! `taskseq`: the command-line shell around taskseq-core.
//!
//! It parses arguments, sets up logging and the progress bar, calls the core, writes outputs
//! atomically and turns errors into one line and an exit code:
//! 0 success, 2 usage error, 65 bad input content (schedule, CSV, URDF), 66 missing input file,
//! 1 any other failure. It never panics on bad input.

mod demos;
mod export;
mod figures;
mod guard;
mod output;
mod sweep;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use nalgebra::DMatrix;
use serde_json::{Value, json};

use taskseq_core::Error;
use taskseq_core::log::LogFormat;
use taskseq_core::mixture::gmm::{Gmm, GmmConfig, InitMethod};
use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::plan::{PlanOptions, plan};
use taskseq_core::robot::{Chain, ChainOptions};
use taskseq_core::sequence::demos::{expand_patterns, parse_table};

/// Exit code for bad input content (sysexits EX_DATAERR).
const EXIT_DATA: u8 = 65;
/// Exit code for a missing input file (sysexits EX_NOINPUT).
const EXIT_NOINPUT: u8 = 66;

#[derive(Parser)]
#[command(
    name = "taskseq",
    version,
    about = "Learn several tasks from demonstrations and sequence them on a redundant robot arm",
    long_about = "Learn several tasks from demonstrations and perform them one after another, imitating both the \
Cartesian path and the joint posture (Duan et al., IROS 2019).\n\n\
Start with the shipped iCub example:\n  taskseq plan --schedule assets/icub/pick_and_clean.json\n\n\
Exit codes: 0 success, 2 usage error, 65 bad input content (schedule, CSV, URDF), 66 missing input file, 1 other failure."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Only print errors.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    /// Print debug information.
    #[arg(short, long, global = true)]
    verbose: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Optimize a multi-task plan from a schedule file and write its log, trajectory, summary and figures.
    #[command(
        long_about = "Runs Algorithm 1: fits a GMM per task and space, regresses the references, blends them by the \
activation schedule, and optimizes the null-space motion with the schedule's optimizer.method: auto \
(the default: lbfgs where the exact gradient exists, otherwise cmaes; summary.json says which ran and why), \
pi2 (the paper's), pi2-cma, cmaes or lbfgs (exact gradient; usually the lowest cost for the fewest evaluations).\n\n\
Writes into DIR (default taskseq-out/<schedule stem>/): plan.mcap (a ROS 2 log that Foxglove, Rerun, rosbags and \
`ros2 bag play` open; --log-format foxglove-json for the JSON log), trajectory.csv \
(t, joints, x, y, z, ref_x, ref_y, ref_z; pose plans add qx, qy, qz, qw, ref_qx, ref_qy, ref_qz, ref_qw), summary.json and figures/{cartesian,activation,joints,cost,path3d}.svg (the paper's Fig. 5-7 and the 3-D hand path). \
Nothing is left in DIR when the run fails.\n\n\
Examples:\n  taskseq plan --schedule assets/icub/pick_and_clean.json --threads 2 --json\n  \
taskseq plan --schedule assets/icub/pick_and_clean_paper.json --out taskseq-out/paper   (the paper's PI² settings)\n  \
taskseq plan --schedule assets/icub/pour_and_wipe.json   (pose tasks: the hand's orientation is learned and tracked too)\n  \
taskseq plan --schedule assets/icub/reach_and_place.json   (a task learned in object frames, planned for where the objects are: tasks[].frames, frames_at_plan; tasks[].via pulls the plan through points)\n  \
taskseq plan --schedule assets/icub/pick_and_clean.json --start-time 60   (a log that starts at t = 60 s)"
    )]
    Plan {
        /// Schedule file (JSON); paths inside it are relative to its folder.
        #[arg(long, value_name = "FILE")]
        schedule: PathBuf,
        /// Output folder [default: taskseq-out/<schedule file stem>].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Rollout threads [default: all cores]; results do not depend on it.
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1024))]
        threads: Option<u64>,
        /// Override optimizer.seed.
        #[arg(long, value_name = "N")]
        seed: Option<u64>,
        /// Also print summary.json on stdout (and nothing else there).
        #[arg(long)]
        json: bool,
        /// Encoding of plan.mcap: ros2 (CDR messages of standard ROS 2 types: Foxglove, Rerun,
        /// rosbags, ros2 bag play) or foxglove-json (JSON messages: Foxglove).
        #[arg(long, value_enum, default_value = "ros2")]
        log_format: LogFormatArg,
        /// Demonstration positions more than 1 mm from the FK of their joints become a warning
        /// instead of an error (sets robot.allow_fk_mismatch).
        #[arg(long)]
        allow_fk_mismatch: bool,
        /// Shift every log time and header stamp of plan.mcap by SECONDS, so that the logs of
        /// several plans do not overlap.
        #[arg(long, value_name = "SECONDS", default_value_t = 0.0)]
        start_time: f64,
    },
    /// Export a saved plan (plan.mcap) as a trajectory_msgs/JointTrajectory (YAML or JSON) or a CSV.
    #[command(
        long_about = "Reads the optimized plan from a plan.mcap (either log format) and writes it as a \
trajectory_msgs/msg/JointTrajectory message that `ros2 topic pub` accepts (.yaml or .json: joint_names, points with \
positions, velocities by finite differences and time_from_start) or as a CSV (t, then the joints). The format follows \
OUT's extension unless --format says otherwise. Nothing is re-planned.\n\n\
The log is checked first (its framing and every CRC it carries): a truncated or corrupted log is refused with what is \
damaged and which messages are intact, unless --salvage exports the intact part. OUT may not be PLAN.\n\n\
Examples:\n  taskseq export taskseq-out/pick_and_clean/plan.mcap --out plan.yaml\n  \
ros2 topic pub --once /arm_controller/joint_trajectory trajectory_msgs/msg/JointTrajectory \"$(cat plan.yaml)\"\n  \
taskseq export plan.mcap --out plan.csv"
    )]
    Export {
        /// The plan log (plan.mcap).
        #[arg(value_name = "PLAN")]
        file: PathBuf,
        /// Output file (.yaml, .yml, .json or .csv).
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
        /// Output format [default: from OUT's extension].
        #[arg(long, value_enum)]
        format: Option<ExportFormat>,
        /// Export what is intact of a truncated or corrupted log (the messages before the
        /// damage) instead of refusing it; a warning says what was lost.
        #[arg(long)]
        salvage: bool,
    },
    /// Plan one schedule for every variant of a grid, on local cores, into one results table.
    #[command(
        long_about = "Plans SCHEDULE once per variant of GRID, --jobs plans at a time (each on one rollout thread), and \
writes the table of outcomes. GRID is a JSON file holding either a grid, {\"field.path\": [values, ...], ...}, expanded to \
the product of its axes (keys in sorted order, the last varying fastest), or a list of override objects, \
[{\"field.path\": value, ...}, ...]. Field paths are dotted schedule fields; [i] indexes a list and [name] picks the task \
of that name: optimizer.noise_variance, optimizer.seed, tasks[1].start, tasks[cleaning].gmm.components.\n\n\
A variant's plan is the plan of its schedule (its seed is optimizer.seed after the overrides: sweep optimizer.seed to \
repeat a configuration over seeds), so a row does not depend on --jobs or on what ran beside it.\n\n\
Writes into OUT: results.csv and results.json (one row per variant: variant id, the overrides, error, wall_s, then every \
summary.json field, objects flattened to dotted names such as timings.total_s), best_cost.svg (the lowest cost_final \
reached with each value of each swept field) and variants/<id>/ with variant.json and summary.json (--full-outputs: \
everything `taskseq plan` writes). A variant whose plan fails gets its error in the error column and the sweep goes on; \
the exit code is then still 0, with a warning that counts the failures. Before the first plan every override is \
checked against the schedule's schema: an empty GRID, an axis that is not a list, a key that names no field or task \
or a value of the wrong type is an error naming GRID (exit 65), and nothing is written. A variant's folder appears only once it is \
complete, so an interrupted sweep continues with --resume, planning only the variants without a folder.\n\n\
Examples:\n  echo '{\"optimizer.seed\": [0, 1, 2], \"tasks[cleaning].start\": [4.5, 5.0]}' > grid.json\n  \
taskseq sweep --schedule assets/icub/pick_and_clean_paper.json --grid grid.json --out taskseq-out/sweep --jobs 2\n  \
taskseq sweep --schedule assets/icub/pick_and_clean_paper.json --grid grid.json --out taskseq-out/sweep --resume"
    )]
    Sweep {
        /// Schedule file (JSON) every variant starts from; paths inside it are relative to its folder.
        #[arg(long, value_name = "FILE")]
        schedule: PathBuf,
        /// Grid ({"field.path": [values]}) or list of override objects, as a JSON file.
        #[arg(long, value_name = "FILE")]
        grid: PathBuf,
        /// Output folder.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Plans at once [default: all cores].
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1024))]
        jobs: Option<u64>,
        /// Continue the sweep in OUT: variants that already have a folder there are not planned again.
        #[arg(long)]
        resume: bool,
        /// Write every plan output (plan.mcap, trajectory.csv, figures) per variant, not only summary.json.
        #[arg(long)]
        full_outputs: bool,
    },
    /// Turn robot recordings (ROS 2 bags, MCAP logs, joint CSVs) into demonstration CSVs.
    Demos {
        #[command(subcommand)]
        command: DemosCommand,
    },
    /// Fit a full-covariance GMM to demonstration CSV files and print or save it as JSON.
    #[command(
        long_about = "Fits p(t, s) with s = x, y, z (--space cartesian) or the joint columns (--space joint) of the \
demonstration files, by EM.\n\nExample:\n  taskseq fit --demos 'assets/icub/demos/cleaning/*.csv' --space joint --components 5"
    )]
    Fit {
        /// Demonstration files or glob patterns (quote them).
        #[arg(long, value_name = "GLOB", num_args = 1.., required = true)]
        demos: Vec<String>,
        /// Which columns to model next to t.
        #[arg(long, value_enum)]
        space: Space,
        /// Number of components H.
        #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
        components: u64,
        /// Initialization: time, kmeans, k-means++, random or random_from_data.
        #[arg(long, default_value = "time")]
        init: String,
        /// Covariance regularization.
        #[arg(long, default_value_t = 1e-6)]
        reg_covar: f64,
        /// Seed of the random initializations.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write the model here instead of printing it.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Forward kinematics and Jacobians of a URDF chain at one configuration, as JSON.
    #[command(
        long_about = "Prints joint_names, position (3), rotation (3 x 3), jacobian (3 x d) and jacobian_full \
(6 x d, rows [linear; angular]) in the base frame.\n\nExample:\n  taskseq fk --urdf assets/icub/model.urdf --base chest --tip r_hand --q 0,0.3,0,0.5,0,0,0"
    )]
    Fk {
        /// URDF file.
        #[arg(long, value_name = "FILE")]
        urdf: PathBuf,
        /// Base link.
        #[arg(long)]
        base: String,
        /// Tip link.
        #[arg(long)]
        tip: String,
        /// Joint values, comma-separated, in chain order.
        #[arg(long, value_name = "V1,V2,...", allow_hyphen_values = true)]
        q: String,
    },
    /// Summarize an MCAP log (channels, schemas, counts, time range, metadata) or a URDF (links,
    /// joints with types and limits, the chains from the root to each leaf).
    #[command(
        long_about = "Summarizes FILE: an MCAP log (a plan.mcap in either format, or any MCAP: its channels, schemas, \
message counts, time range and metadata; for a taskseq plan log first the plan's outcome: the robot and its \
chain, the tasks, the optimizer that ran, the cost before and after, tracking errors, joint-limit violations, \
and the wall time from the summary.json beside the log), or a URDF (.urdf or .xml: the robot's links, its joints with their \
types and limits, and every chain from the root link to a leaf link with its number of movable joints, which \
tells the base and tip links a schedule can use). A URDF is checked as the planner checks it; an MCAP log's framing and \
every CRC it carries are checked, and a truncated or corrupted log is an error that says what is damaged and which \
messages are intact.\n\n\
Examples:\n  taskseq inspect taskseq-out/pick_and_clean/plan.mcap\n  taskseq inspect assets/icub/model.urdf --json"
    )]
    Inspect {
        /// The MCAP file or URDF.
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum DemosCommand {
    /// Import recordings as demonstrations: joints by name, hand positions by FK, resampled, cut.
    #[command(
        long_about = "Reads each INPUT, a ROS 2 bag folder (metadata.yaml + .mcap files; sqlite3 bags are refused with \
the conversion command), an .mcap file (a bag's storage file, or a taskseq plan log in either format) or a joint CSV \
(a time column plus one column per joint), and writes OUT/demo_<i>.csv (t, x, y, z, <joints>) in input order, then \
segment order. Joints are matched by name: extra joints are ignored, a missing chain joint is an error naming it. \
The hand position of every sample is the forward kinematics of the chain, from --schedule's robot or from \
--urdf/--base/--tip.\n\n\
Each recording is resampled to --rate Hz by linear interpolation from its first sample (its clock starts at 0, \
whatever the stamps: Unix time is fine), then optionally cut: --segment t0:t1,... keeps time windows (seconds \
from the first sample); --segment-at-rest cuts wherever every joint moves slower than --rest-speed for at least \
--rest-duration seconds (both > 0), keeping one rest sample at each end of each demonstration; --trim-rests drops the rests \
at the start and end of each demonstration the same way. Each demonstration's clock is reset to 0. --align dtw then aligns every demonstration to the first by dynamic time warping (joint-space \
Euclidean distance; each aligned sample is the mean of the samples the optimal path matches to it), so all share the \
first one's times and length. Nothing is written unless every input imports.\n\n\
Refused before anything is written: a --rate that gives a recording fewer than 2 samples, or more samples than \
this machine's memory holds (the estimate is in the message); --segment windows that overlap (they may touch) or are \
not finite; an OUT/demo_<i>.csv that is one of the inputs. A window reaching past its recording is clipped to it, with \
a warning.\n\n\
Examples:\n  taskseq demos import recordings/wipe_1 recordings/wipe_2 --schedule assets/icub/pick_and_clean.json --out demos/wipe\n  \
taskseq demos import session.mcap --urdf robot.urdf --base base_link --tip tool0 --segment-at-rest --out demos/pick\n  \
taskseq demos import wipe_*.mcap --schedule schedule.json --align dtw --out demos/wipe\n  \
taskseq demos import log.csv --time-column stamp --time-unit ns --urdf robot.urdf --base base_link --tip tool0 --out demos/a"
    )]
    Import {
        /// Recordings: bag folders, .mcap files or joint CSVs.
        #[arg(value_name = "INPUT", required = true, num_args = 1..)]
        inputs: Vec<PathBuf>,
        /// Output folder for demo_<i>.csv.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Take the chain from this schedule's robot section.
        #[arg(long, value_name = "FILE", conflicts_with_all = ["urdf", "base", "tip"], required_unless_present = "urdf")]
        schedule: Option<PathBuf>,
        /// URDF of the chain (with --base and --tip).
        #[arg(long, value_name = "FILE", requires_all = ["base", "tip"])]
        urdf: Option<PathBuf>,
        /// Base link (with --urdf).
        #[arg(long)]
        base: Option<String>,
        /// Tip link (with --urdf).
        #[arg(long)]
        tip: Option<String>,
        /// sensor_msgs/msg/JointState topic of bags and MCAP files.
        #[arg(long, default_value = "/joint_states")]
        topic: String,
        /// Resampling rate in Hz.
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Keep these time windows of each recording, seconds from its first sample: t0:t1,t2:t3.
        #[arg(long, value_name = "T0:T1,...", conflicts_with = "segment_at_rest")]
        segment: Option<String>,
        /// Cut each recording at its rests.
        #[arg(long)]
        segment_at_rest: bool,
        /// Drop the rests at the start and end of each demonstration (one rest sample kept).
        #[arg(long)]
        trim_rests: bool,
        /// The demonstrations' space: position writes t, x, y, z and the joints; pose also the hand
        /// orientation qx, qy, qz, qw (the tip frame in the base frame from FK, qw >= 0).
        #[arg(long, value_enum, default_value = "position")]
        space: SpaceArg,
        /// Rest: every joint slower than this (rad/s or m/s).
        #[arg(long, default_value_t = 0.05)]
        rest_speed: f64,
        /// Rest: at least this long (s).
        #[arg(long, default_value_t = 0.5)]
        rest_duration: f64,
        /// Time column of joint CSVs.
        #[arg(long, default_value = "t")]
        time_column: String,
        /// Unit of the CSV time column.
        #[arg(long, value_enum, default_value = "s")]
        time_unit: TimeUnitArg,
        /// Align the demonstrations in time: dtw aligns each to the first by dynamic time warping.
        #[arg(long, value_enum)]
        align: Option<AlignArg>,
    },
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum SpaceArg {
    /// Hand position.
    Position,
    /// Hand position and orientation.
    Pose,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum AlignArg {
    /// Dynamic time warping to the first demonstration.
    Dtw,
}

#[derive(Clone, Copy, ValueEnum)]
enum TimeUnitArg {
    /// Seconds.
    S,
    /// Nanoseconds.
    Ns,
}

#[derive(Clone, Copy, ValueEnum)]
enum LogFormatArg {
    /// CDR-encoded ROS 2 messages (profile ros2).
    Ros2,
    /// JSON messages with JSON Schema schemas.
    FoxgloveJson,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
enum ExportFormat {
    /// trajectory_msgs/msg/JointTrajectory as YAML (what `ros2 topic pub` takes).
    Yaml,
    /// The same message as JSON.
    Json,
    /// t and the joints, one row per point.
    Csv,
}

#[derive(Clone, Copy, ValueEnum)]
enum Space {
    /// x, y, z.
    Cartesian,
    /// Every column other than t, x, y, z.
    Joint,
}

/// A failure with its exit code.
#[derive(Debug)]
struct Failure {
    code: u8,
    message: String,
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        let code = if e.is_missing_file() {
            EXIT_NOINPUT
        } else if e.is_bad_input() {
            EXIT_DATA
        } else {
            1
        };
        Failure {
            code,
            message: e.to_string(),
        }
    }
}

fn runtime(message: impl Into<String>) -> Failure {
    Failure {
        code: 1,
        message: message.into(),
    }
}

fn init_logging(quiet: bool, verbose: bool) {
    let level = if quiet {
        tracing::Level::ERROR
    } else if verbose {
        tracing::Level::DEBUG
    } else {
        tracing::Level::INFO
    };
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_max_level(level)
        .with_target(false)
        .without_time()
        .try_init();
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    init_logging(cli.quiet, cli.verbose);
    let result = match cli.command {
        Command::Plan {
            schedule,
            out,
            threads,
            seed,
            json,
            log_format,
            start_time,
            allow_fk_mismatch,
        } => {
            let format = match log_format {
                LogFormatArg::Ros2 => LogFormat::Ros2,
                LogFormatArg::FoxgloveJson => LogFormat::FoxgloveJson,
            };
            let log = output::LogChoice { format, start_time };
            cmd_plan(
                &schedule,
                out,
                threads,
                seed,
                json,
                cli.quiet,
                log,
                allow_fk_mismatch,
            )
        }
        Command::Export {
            file,
            out,
            format,
            salvage,
        } => export::cmd_export(&file, &out, format, salvage),
        Command::Sweep {
            schedule,
            grid,
            out,
            jobs,
            resume,
            full_outputs,
        } => {
            let args = sweep::SweepArgs {
                schedule,
                grid,
                out,
                jobs: taskseq_core::optim::thread_count(jobs.map_or(0, |j| j as usize)),
                resume,
                full_outputs,
                quiet: cli.quiet,
                log: output::LogChoice {
                    format: LogFormat::Ros2,
                    start_time: 0.0,
                },
            };
            sweep::cmd_sweep(&args).map(|r| {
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
            })
        }
        Command::Demos {
            command:
                DemosCommand::Import {
                    inputs,
                    out,
                    schedule,
                    urdf,
                    base,
                    tip,
                    topic,
                    rate,
                    segment,
                    segment_at_rest,
                    trim_rests,
                    space,
                    rest_speed,
                    rest_duration,
                    time_column,
                    time_unit,
                    align,
                },
        } => (|| {
            let chain = match (schedule, urdf) {
                (Some(s), _) => demos::ChainSource::Schedule(s),
                (None, Some(u)) => demos::ChainSource::Urdf {
                    urdf: u,
                    base: base.unwrap_or_default(),
                    tip: tip.unwrap_or_default(),
                },
                (None, None) => unreachable!("clap requires --schedule or --urdf"),
            };
            let segments = match segment {
                Some(text) => demos::parse_segments(&text).map_err(|m| Failure {
                    code: 2,
                    message: format!("--segment {m}"),
                })?,
                None => Vec::new(),
            };
            let options = demos::ImportOptions {
                topic,
                rate,
                segments,
                at_rest: segment_at_rest,
                rest_speed,
                rest_duration,
                time_column,
                time_unit: match time_unit {
                    TimeUnitArg::S => taskseq_core::sequence::recording::TimeUnit::Seconds,
                    TimeUnitArg::Ns => taskseq_core::sequence::recording::TimeUnit::Nanoseconds,
                },
                align_dtw: align == Some(AlignArg::Dtw),
                trim_rests,
                pose: space == SpaceArg::Pose,
            };
            demos::cmd_import(&inputs, &out, &chain, &options)
        })(),
        Command::Fit {
            demos,
            space,
            components,
            init,
            reg_covar,
            seed,
            out,
        } => cmd_fit(
            &demos,
            space,
            components as usize,
            &init,
            reg_covar,
            seed,
            out,
        ),
        Command::Fk { urdf, base, tip, q } => cmd_fk(&urdf, &base, &tip, &q),
        Command::Inspect { file, json } => cmd_inspect(&file, json),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}

/// Writes one line to stdout. A closed pipe (`taskseq fk ... | head -1`) ends the program quietly
/// with exit code 0, as ripgrep does; any other write error ends it with code 1.
fn emit(line: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}").and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("error: writing to stdout: {e}");
        std::process::exit(1);
    }
}

/// `println!` through [`emit`].
macro_rules! out {
    ($($t:tt)*) => {
        emit(format_args!($($t)*))
    };
}

fn print_json(v: &Value) -> Result<(), Failure> {
    let text =
        serde_json::to_string_pretty(v).map_err(|e| runtime(format!("encoding JSON: {e}")))?;
    out!("{text}");
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn cmd_plan(
    schedule: &Path,
    out: Option<PathBuf>,
    threads: Option<u64>,
    seed: Option<u64>,
    json: bool,
    quiet: bool,
    log: output::LogChoice,
    allow_fk_mismatch: bool,
) -> Result<(), Failure> {
    if !(0.0..=2e9).contains(&log.start_time) {
        return Err(Failure {
            code: 2,
            message: format!(
                "--start-time must be finite, >= 0 and <= 2e9 seconds, got {}",
                log.start_time
            ),
        });
    }
    let mut cfg = PlanConfig::from_file(schedule)?;
    cfg.robot.allow_fk_mismatch |= allow_fk_mismatch;
    let stem = schedule
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "plan".into());
    let out = out.unwrap_or_else(|| PathBuf::from("taskseq-out").join(stem));
    // The output folder is replaced whole: it may not hold the schedule or a file it reads.
    // (Inputs that cannot be listed are the plan's error to report, in its order.)
    let mut inputs = vec![schedule.to_owned()];
    if let Ok((urdf, demos)) = taskseq_core::plan::input_files(&cfg) {
        inputs.push(urdf);
        inputs.extend(demos.into_iter().flatten());
    }
    guard::refuse_overwriting("--out", guard::Output::Folder(&out), &inputs)?;
    // Fail fast on an unusable output folder, before the (possibly long) plan.
    let staging = output::Staging::new(&out)?;
    tracing::info!(
        "planning {} task(s) from {}",
        cfg.tasks.len(),
        schedule.display()
    );
    let total = (cfg.optimizer.repetitions * cfg.optimizer.updates) as u64;
    let bar = if quiet || !std::io::stderr().is_terminal() {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} optimizing [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b
    };
    let options = PlanOptions {
        threads: threads.map(|t| t as usize).unwrap_or(0),
        seed,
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
    let summary = serde_json::to_value(result.summary())
        .map_err(|e| runtime(format!("encoding the summary: {e}")))?;
    staging.write_all(&result, &summary, log)?;
    staging.commit()?;
    tracing::info!(
        "cost {:.1} -> {:.1} (best: repetition {}, update {}); tracking error {:.2} mm; {} joint-limit violation(s); wrote {}",
        result.cost_initial,
        result.cost_final,
        result.best_repetition + 1,
        result.best_update,
        result.tracking_error_max * 1e3,
        result.limits.count,
        out.display()
    );
    if json {
        print_json(&summary)?;
    }
    Ok(())
}

fn cmd_fit(
    patterns: &[String],
    space: Space,
    components: usize,
    init: &str,
    reg_covar: f64,
    seed: u64,
    out: Option<PathBuf>,
) -> Result<(), Failure> {
    let init = InitMethod::parse(init)?;
    let files = expand_patterns(patterns, Path::new("."), "--demos")?;
    let mut columns: Option<Vec<String>> = None;
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).map_err(|source| Error::Io {
            path: f.clone(),
            source,
        })?;
        let table = parse_table(&text, f)?;
        let wanted: Vec<String> = match space {
            Space::Cartesian => vec!["t".into(), "x".into(), "y".into(), "z".into()],
            Space::Joint => std::iter::once("t".to_owned())
                .chain(
                    table
                        .names
                        .iter()
                        .filter(|n| !["t", "x", "y", "z"].contains(&n.as_str()))
                        .cloned(),
                )
                .collect(),
        };
        let idx: Vec<usize> = wanted
            .iter()
            .map(|w| {
                table
                    .names
                    .iter()
                    .position(|n| n == w)
                    .ok_or_else(|| Error::Parse {
                        path: f.clone(),
                        position: Some((table.header_line, 1)),
                        message: format!("missing column '{w}'"),
                    })
            })
            .collect::<Result<_, _>>()?;
        match &columns {
            None => columns = Some(wanted.clone()),
            Some(c) if *c != wanted => {
                return Err(Error::Parse {
                    path: f.clone(),
                    position: Some((table.header_line, 1)),
                    message: format!(
                        "columns {} differ from the first file's {}",
                        wanted.join(","),
                        c.join(",")
                    ),
                }
                .into());
            }
            _ => {}
        }
        rows.extend(
            table
                .rows
                .iter()
                .map(|r| idx.iter().map(|&i| r[i]).collect::<Vec<f64>>()),
        );
    }
    let columns = columns.unwrap_or_default();
    let x = DMatrix::from_fn(rows.len(), columns.len(), |i, j| rows[i][j]);
    let cfg = GmmConfig {
        n_components: components,
        init,
        reg_covar,
        seed,
        ..Default::default()
    };
    let g = Gmm::fit(&x, &cfg)?;
    let mat = |m: &DMatrix<f64>| -> Value {
        Value::Array(
            (0..m.nrows())
                .map(|i| json!((0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>()))
                .collect(),
        )
    };
    let model = json!({
        "columns": columns,
        "files": files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
        "n_samples": rows.len(),
        "weights": g.weights().as_slice(),
        "means": mat(g.means()),
        "covariances": g.covariances().iter().map(mat).collect::<Vec<_>>(),
        "n_iter": g.n_iter(),
        "converged": g.converged(),
        "score": g.score(&x)?,
        "bic": g.bic(&x)?,
        "aic": g.aic(&x)?,
    });
    match out {
        Some(path) => {
            guard::refuse_overwriting("--out", guard::Output::File(&path), &files)?;
            let text = serde_json::to_string_pretty(&model)
                .map_err(|e| runtime(format!("encoding JSON: {e}")))?;
            output::write_file_atomic(&path, text.as_bytes())?;
            tracing::info!(
                "fitted {} components on {} samples from {} file(s); wrote {}",
                components,
                rows.len(),
                files.len(),
                path.display()
            );
            Ok(())
        }
        None => print_json(&model),
    }
}

fn cmd_fk(urdf: &Path, base: &str, tip: &str, q: &str) -> Result<(), Failure> {
    let chain = Chain::from_urdf_file(urdf, base, tip, &ChainOptions::default())?;
    let values: Vec<f64> = q
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .enumerate()
        .map(|(i, s)| {
            s.trim().parse::<f64>().map_err(|_| Failure {
                code: 2,
                message: format!("--q: value {} ('{}') is not a number", i + 1, s.trim()),
            })
        })
        .collect::<Result<_, _>>()?;
    let mut ws = chain.workspace();
    chain.fk_jacobian(&values, &mut ws).map_err(|e| Failure {
        code: 2,
        message: format!("--q: {e}"),
    })?;
    let rows = |m: &dyn Fn(usize, usize) -> f64, r: usize, c: usize| -> Value {
        Value::Array(
            (0..r)
                .map(|i| json!((0..c).map(|j| m(i, j)).collect::<Vec<_>>()))
                .collect(),
        )
    };
    let d = chain.dof();
    let full = ws.jacobian_full();
    print_json(&json!({
        "joint_names": chain.joint_names(),
        "position": ws.position.as_slice(),
        "rotation": rows(&|i, j| ws.rotation[(i, j)], 3, 3),
        "jacobian": rows(&|i, j| ws.jacobian[(i, j)], 3, d),
        "jacobian_full": rows(&|i, j| full[(i, j)], 6, d),
    }))
}

fn inspect_urdf(file: &Path, as_json: bool) -> Result<(), Failure> {
    let text = std::fs::read_to_string(file).map_err(|source| Error::Io {
        path: file.to_owned(),
        source,
    })?;
    let s = taskseq_core::robot::UrdfSummary::parse(&text, Some(&file.display().to_string()))?;
    if as_json {
        let v = serde_json::to_value(&s).map_err(|e| runtime(format!("encoding JSON: {e}")))?;
        return print_json(&json!({"file": file.display().to_string(), "urdf": v}));
    }
    let movable = s.joints.iter().filter(|j| j.lower.is_some()).count();
    out!("{}", file.display());
    out!(
        "  robot '{}': {} links, {} joints ({} movable), root link '{}'",
        s.name,
        s.links.len(),
        s.joints.len(),
        movable,
        s.root
    );
    out!("  joints:");
    let width = s.joints.iter().map(|j| j.name.len()).max().unwrap_or(0);
    for j in &s.joints {
        let limits = match (j.lower, j.upper) {
            (Some(lo), Some(hi)) if lo.is_finite() => format!("[{lo}, {hi}]"),
            (Some(_), Some(_)) => "unlimited".to_owned(),
            _ => String::new(),
        };
        out!(
            "    {:width$}  {:10}  {} -> {}  {limits}",
            j.name,
            j.kind,
            j.parent,
            j.child
        );
    }
    out!("  chains from the root to each leaf (movable joints):");
    for (c, dof) in s.chains.iter().zip(&s.chain_dofs) {
        out!("    {} ({dof})", c.join(" -> "));
    }
    Ok(())
}

/// The `plan:` block of `taskseq inspect` on a plan log.
fn print_outcome(o: &Value, wall: Option<f64>) {
    let f = |k: &str| o.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
    let u = |k: &str| o.get(k).and_then(Value::as_u64).unwrap_or(0);
    let strs = |k: &str| -> Vec<String> {
        o.get(k)
            .and_then(Value::as_array)
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_str().map(str::to_owned))
                    .collect()
            })
            .unwrap_or_default()
    };
    let s = |k: &str| o.get(k).and_then(Value::as_str).unwrap_or("?").to_owned();
    let joints = strs("joints");
    out!("  plan:");
    out!(
        "    robot: {}, {} -> {}, {} joints ({})",
        s("robot"),
        s("base"),
        s("tip"),
        joints.len(),
        joints.join(", ")
    );
    out!(
        "    tasks: {} ({} space), {} steps of {} s",
        strs("tasks").join(", "),
        s("space"),
        u("n_steps"),
        f("dt")
    );
    out!(
        "    method: {} (requested {}), {} cost evaluations",
        s("optimizer_method"),
        s("optimizer_requested"),
        u("evaluations_total")
    );
    out!(
        "    cost: {:.6} -> {:.6} (ratio {:.3}; KL {:.6}, limit penalty {:.6})",
        f("cost_initial"),
        f("cost_final"),
        f("cost_final") / f("cost_initial"),
        f("kl_final"),
        f("limit_penalty_final")
    );
    let orientation = o
        .get("orientation_error_max_rad")
        .and_then(Value::as_f64)
        .map(|a| format!(", orientation {:.4} deg", a.to_degrees()))
        .unwrap_or_default();
    out!(
        "    tracking: {:.4} mm (plain IK {:.4} mm){orientation}",
        f("tracking_error_max_m") * 1e3,
        f("tracking_error_max_ik_m") * 1e3
    );
    out!(
        "    joint-limit violations: {} (plain IK {}); failed rollouts: {}; warnings: {}",
        u("joint_limit_violations"),
        u("joint_limit_violations_ik"),
        u("failed_rollouts"),
        u("warnings")
    );
    match wall {
        Some(w) => out!("    wall time: {w:.2} s (summary.json)"),
        None => out!("    wall time: not in the log (see the plan's summary.json)"),
    }
}

fn cmd_inspect(file: &Path, as_json: bool) -> Result<(), Failure> {
    let is_urdf = file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("urdf") || e.eq_ignore_ascii_case("xml"));
    if is_urdf {
        return inspect_urdf(file, as_json);
    }
    let bytes = std::fs::read(file).map_err(|source| Error::Io {
        path: file.to_owned(),
        source,
    })?;
    let bad = |m: String| Failure {
        code: EXIT_DATA,
        message: format!("{}: {m}", file.display()),
    };
    let report = taskseq_core::log::integrity::check(&bytes).map_err(bad)?;
    if report.damage.is_some() {
        return Err(bad(report.describe()));
    }
    let summary = mcap::Summary::read(&bytes)
        .map_err(|e| bad(format!("not a readable MCAP file ({e})")))?
        .ok_or_else(|| bad("the MCAP file has no summary section".into()))?;
    let stats = summary
        .stats
        .clone()
        .ok_or_else(|| bad("the MCAP file has no statistics record".into()))?;
    let mut channels: Vec<_> = summary.channels.values().collect();
    channels.sort_by_key(|c| c.id);
    let mut schemas: Vec<_> = summary.schemas.values().collect();
    schemas.sort_by_key(|s| s.id);
    let mut metadata = Vec::new();
    for idx in &summary.metadata_indexes {
        let m = mcap::read::metadata(&bytes, idx)
            .map_err(|e| bad(format!("reading metadata '{}': {e}", idx.name)))?;
        metadata.push(m);
    }
    let report = json!({
        "file": file.display().to_string(),
        "message_count": stats.message_count,
        "start_time_ns": stats.message_start_time,
        "end_time_ns": stats.message_end_time,
        "duration_s": (stats.message_end_time.saturating_sub(stats.message_start_time)) as f64 * 1e-9,
        "chunks": stats.chunk_count,
        "channels": channels.iter().map(|c| json!({
            "id": c.id,
            "topic": c.topic,
            "schema": c.schema.as_ref().map(|s| s.name.clone()),
            "message_encoding": c.message_encoding,
            "messages": stats.channel_message_counts.get(&c.id).copied().unwrap_or(0),
        })).collect::<Vec<_>>(),
        "schemas": schemas.iter().map(|s| json!({"id": s.id, "name": s.name, "encoding": s.encoding, "bytes": s.data.len()})).collect::<Vec<_>>(),
        "metadata": metadata.iter().map(|m| json!({"name": m.name, "entries": m.metadata})).collect::<Vec<_>>(),
    });
    // A taskseq plan log: its outcome, and the wall time from the summary.json beside it.
    let outcome: Option<Value> = metadata
        .iter()
        .find(|m| m.name == "taskseq")
        .and_then(|m| m.metadata.get("outcome"))
        .and_then(|v| serde_json::from_str(v).ok());
    let wall = file
        .parent()
        .map(|d| d.join("summary.json"))
        .and_then(|p| std::fs::read_to_string(p).ok())
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        .and_then(|v| v.get("elapsed_s").and_then(Value::as_f64));
    let mut report = report;
    if let Some(o) = &outcome {
        report["plan"] = o.clone();
        report["plan"]["wall_s"] = json!(wall);
    }
    if as_json {
        return print_json(&report);
    }
    out!("{}", file.display());
    if let Some(o) = &outcome {
        print_outcome(o, wall);
    }
    out!(
        "  messages: {} in {} chunk(s)",
        stats.message_count,
        stats.chunk_count
    );
    out!(
        "  time: {:.3} s .. {:.3} s",
        stats.message_start_time as f64 * 1e-9,
        stats.message_end_time as f64 * 1e-9
    );
    out!("  channels:");
    for c in &channels {
        out!(
            "    {:<32} {:<30} {:>7} msgs",
            c.topic,
            c.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("-"),
            stats
                .channel_message_counts
                .get(&c.id)
                .copied()
                .unwrap_or(0)
        );
    }
    out!(
        "  schemas: {}",
        schemas
            .iter()
            .map(|s| s.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    for m in &metadata {
        out!("  metadata '{}':", m.name);
        for (k, v) in &m.metadata {
            if m.name == "taskseq" && k == "outcome" {
                continue; // shown as the plan: block
            }
            let shown: String = if v.chars().count() > 60 {
                format!(
                    "{}... ({} bytes)",
                    v.chars().take(60).collect::<String>(),
                    v.len()
                )
            } else {
                v.clone()
            };
            out!("    {k}: {shown}");
        }
    }
    Ok(())
}
