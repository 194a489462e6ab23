//! The command line's schema (clap) and its conversion into each command's options: every flag
//! is read here, checked where clap cannot check it, and handed to its command in `cmd/` as a
//! plain options struct.
//!
//! The doc comments of the flags are clap's help text, written for a terminal (`<i>`, `[values]`),
//! not rustdoc markup.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use taskseq_core::demos::recording::TimeUnit;
use taskseq_core::log::LogFormat;

use crate::cmd;
use crate::failure::{Failure, usage};
use crate::output::LogChoice;

/// The command line.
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
pub(crate) struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub(crate) command: Command,
    /// Only print errors.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub(crate) quiet: bool,
    /// Print debug information.
    #[arg(short, long, global = true)]
    pub(crate) verbose: bool,
}

/// The commands.
#[derive(Subcommand)]
pub(crate) enum Command {
    /// Optimize a multi-task plan from a schedule file and write its log, trajectory, summary and figures.
    #[command(
        long_about = "Runs Algorithm 1: fits a GMM per task and space, regresses the references, blends them by the \
activation schedule, and optimizes the null-space motion with the schedule's optimizer.method: auto \
(the default: lbfgs where the exact gradient exists, otherwise cmaes; summary.json says which ran and why), \
pi2 (the paper's), pi2-cma, cmaes or lbfgs (exact gradient; usually the lowest cost for the fewest evaluations).\n\n\
Writes into DIR (default taskseq-out/<schedule stem>/): plan.mcap (a ROS 2 log that Foxglove, Rerun, rosbags and \
`ros2 bag play` open; --log-format foxglove-json for the JSON log), trajectory.csv \
(t, joints, x, y, z, ref_x, ref_y, ref_z; pose plans add qx, qy, qz, qw, ref_qx, ref_qy, ref_qz, ref_qw), summary.json and figures/{cartesian,activation,joints,cost,path3d,velocity}.svg (the paper's Fig. 5-7 with the joints' limits, the 3-D hand path, and the joint velocities against their limits; cost.svg turns logarithmic when the costs span more than 20x). \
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
        /// Also write trajectory_<HZ>hz.csv: the plan at HZ, a controller's rate, within the
        /// joints' velocity, acceleration and jerk limits, from rest at its first posture to
        /// rest at its last (as `taskseq export --rate HZ`); /joint_trajectory then carries the
        /// velocities and accelerations of the same spline. Needs robot.acceleration_limits.
        /// [default: the schedule's time.controller_rate, if any]
        #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
        rate: Option<f64>,
    },
    /// Export a saved plan (plan.mcap) as a trajectory_msgs/JointTrajectory (YAML or JSON) or a CSV.
    #[command(
        long_about = "Reads the optimized plan from a plan.mcap (either log format) and writes it as a \
trajectory_msgs/msg/JointTrajectory message that `ros2 topic pub` accepts (.yaml or .json: joint_names, points with \
positions, velocities by finite differences and time_from_start) or as a CSV (t, then the joints). The format follows \
OUT's extension unless --format says otherwise. Nothing is re-planned.\n\n\
With --rate (or --speed, --start-joints) the plan becomes what a controller accepts: one trajectory at HZ that \
approaches the plan's first state from --start-joints at rest (time-optimal, jerk-limited), runs the plan at --speed \
(a C2 spline between its samples, slowed down locally where it would break a limit, with a warning saying where) and \
stops at rest at its last position, within the joints' position, velocity, acceleration and jerk limits \
(robot.velocity_limits, robot.acceleration_limits, robot.jerk_limits of the schedule, recorded in the log). The CSV \
then has t, the joints, <joint>_vel and <joint>_acc columns; the YAML/JSON points carry positions, velocities and \
accelerations.\n\n\
The log is checked first (its framing and every CRC it carries): a truncated or corrupted log is refused with what is \
damaged and which messages are intact, unless --salvage exports the intact part. OUT may not be PLAN.\n\n\
Examples:\n  taskseq export taskseq-out/pick_and_clean/plan.mcap --out plan.yaml\n  \
ros2 topic pub --once /arm_controller/joint_trajectory trajectory_msgs/msg/JointTrajectory \"$(cat plan.yaml)\"\n  \
taskseq export plan.mcap --out plan.csv\n  \
taskseq export plan.mcap --out traj.csv --rate 1000 --speed 0.25 --start-joints start.json"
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
        /// Resample at HZ, the controller's rate (e.g. 1000 for a Franka), with an approach
        /// from --start-joints and a stop at rest, within the joints' velocity, acceleration
        /// and jerk limits [default with --speed or --start-joints: the plan's own rate].
        #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
        rate: Option<f64>,
        /// Run the plan at S times its speed, 0 < S <= 1 (0.1-0.25 for a first run): time runs
        /// 1/S times slower; max: the fastest time law along the plan's path the limits allow,
        /// from rest to rest [default: 1].
        #[arg(long, value_name = "S", allow_hyphen_values = true)]
        speed: Option<String>,
        /// Where the arm is now, at rest: a JSON object {"joint": position, ...} naming every
        /// joint, inline or in a file [default: the plan's first posture].
        #[arg(long, value_name = "JSON")]
        start_joints: Option<String>,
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
    /// Write the next batch of trajectories a robot should run to optimize a plan (ask/tell, with `taskseq tell`).
    #[command(
        long_about = "Optimizes a plan on the robot, one batch at a time, through files (dmpbbo's step-by-step workflow). \
The first call starts the optimization from --schedule in the state folder DIR; every call writes the batch to run \
into DIR/batch/: batch.json (its number, the Thetas and their files) and one rollout_<i>.csv per Theta (t, then the \
joints, in the plan's time: from the plan's first posture, moving as the plan moves; bring the arm there at rest \
first). batch.json also gives each rollout's cost by the model (null where its rollout leaves the tracking \
tolerance: do not run it) and its limit violations on the grid. Run each on the robot, score them (or log them), \
then `taskseq tell`. The optimizer is the plan's sampling \
method (cmaes, pi2-cma or pi2; auto runs cmaes, lbfgs is refused: no robot measures the gradient), so told the costs \
that `taskseq plan` computes it gives that plan bit for bit. DIR/state.json (the schedule, seed and every cost told) \
is written atomically after each tell, so a crashed run goes on with the next `ask`. When the optimizer has finished, \
DIR/plan/ holds the plan as `taskseq plan` writes it.\n\n\
Examples:\n  taskseq ask --state runs/rp --schedule assets/icub/reach_and_place.json --method cmaes\n  \
taskseq ask --state runs/rp --rate 1000   (the batch's trajectories at 1 kHz)"
    )]
    Ask(AskFlags),
    /// Hand the costs of the batch `taskseq ask` wrote back to the optimizer.
    #[command(
        long_about = "Tells the optimizer in DIR the costs of the batch in DIR/batch/, saves its state and removes \
DIR/batch/. DIR/batch/batch.json must be the batch asked, so that a batch is never told twice (a retried tell, a \
stale folder after a crash: run `taskseq ask` again). COSTS is a JSON file: a list with one cost per rollout in order \
(null for a run that failed), or {\"batch\": K, \"costs\": [...]} whose K is checked too. With --measured, the costs \
are computed from the measured trajectories instead: one CSV per rollout, named as in DIR/batch/ (rollout_000.csv, \
...), with a t column in the plan's time and a column per joint; each is interpolated onto the plan's grid and scored \
by the plan's objective (a posture off the tracking tolerance scores as a failed run). After the last batch the plan \
is written to DIR/plan/.\n\n\
Examples:\n  taskseq tell --state runs/rp costs.json\n  taskseq tell --state runs/rp --measured runs/rp/measured"
    )]
    Tell(TellFlags),
    /// Turn robot recordings (ROS 2 bags, MCAP logs, joint CSVs) into demonstration CSVs.
    Demos {
        #[command(subcommand)]
        command: DemosCommand,
    },
    /// Learn the task sequence from demonstrations of the whole job: a schedule with its tasks,
    /// their demonstrations and activations.
    Sequence {
        #[command(subcommand)]
        command: SequenceCommand,
    },
    /// Fit a full-covariance GMM to demonstration CSV files and print or save it as JSON.
    #[command(
        long_about = "Fits p(t, s) with s = x, y, z (--space cartesian) or the joint columns (--space joint) of the \
demonstration files, by EM.\n\nExample:\n  taskseq fit --demos 'assets/icub/demos/cleaning/*.csv' --space joint --components 5"
    )]
    Fit(FitFlags),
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

/// The `demos` commands.
#[derive(Subcommand)]
pub(crate) enum DemosCommand {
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
    Import(ImportFlags),
}

/// `fit`'s flags.
#[derive(clap::Args)]
pub(crate) struct FitFlags {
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
}

impl FitFlags {
    fn run(self) -> Result<(), Failure> {
        cmd::fit::run(&cmd::fit::FitArgs {
            patterns: self.demos,
            joint_space: matches!(self.space, Space::Joint),
            components: self.components as usize,
            init: self.init,
            reg_covar: self.reg_covar,
            seed: self.seed,
            out: self.out,
        })
    }
}

/// The `sequence` commands.
#[derive(Subcommand)]
pub(crate) enum SequenceCommand {
    /// Cut demonstrations of the whole sequence into their tasks and write a schedule that plans them.
    #[command(
        long_about = "Learns a hidden semi-Markov model of K tasks performed in order (docs/METHOD.md 12): each task a \
left-to-right chain of --states-per-task Gaussian states over the hand position and the joints, each state with an \
explicit duration, fitted by EM to every demonstration at once. Each demonstration is one recording of the whole job, \
the tasks in the same order every time, each at its own pace.\n\n\
--demos are read as a schedule's tasks[].demos are: demonstration CSVs (t plus the chain's joints; x, y, z \
optional, checked against the forward kinematics), ROS 2 bag folders or .mcap files (the joint states of --topic), \
or glob patterns of these (quote them). Each is resampled onto the base schedule's time.dt from its first sample. \
--schedule BASE.json gives the robot, time.dt and the ik, optimizer and executor sections; its tasks and \
activation, if any, are replaced (a base task named like a learned one lends it its gmm settings).\n\n\
Writes into OUT, replaced whole (nothing is written when anything fails):\n  \
schedule.json      a complete schedule: one task per learned task, its start the mean switch time, its \
demonstrations <name>/demo_*.csv, and activation.keyframes from the switch times and their spread;\n  \
<name>/demo_<i>.csv each demonstration's part for that task (t, x, y, z, <joints>; with --space pose also \
qx, qy, qz, qw from FK), re-timed state by state to the mean timing;\n  \
segmentation.json  {tasks, demos: [{file, switch_times}], switch_times_mean, switch_times_std, durations: {name: \
{mean, std}}, ...};\n  \
segmentation.svg   the hand's x, y, z against time for each demonstration (the first 12), colored by task, with its switch times.\n\n\
Then: taskseq plan --schedule OUT/schedule.json\n\n\
Examples:\n  taskseq sequence learn --schedule base.json --demos 'recordings/job_*.csv' --tasks 3 --names reach,wipe,place --out learned\n  \
taskseq sequence learn --schedule base.json --demos bags/run_1 bags/run_2 bags/run_3 --topic /arm/joint_states --tasks 2 --out learned"
    )]
    Learn(SequenceLearnFlags),
}

/// `sequence learn`'s flags.
#[derive(clap::Args)]
pub(crate) struct SequenceLearnFlags {
    /// Base schedule: robot, time.dt, ik, optimizer.
    #[arg(long, value_name = "BASE.json")]
    schedule: PathBuf,
    /// Demonstrations of the whole sequence: CSVs, bag folders, .mcap files or glob patterns.
    #[arg(long, value_name = "PATH", num_args = 1.., required = true)]
    demos: Vec<String>,
    /// Number of tasks K.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    tasks: u64,
    /// Output folder (replaced whole).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The tasks' names, in order (default task_1,...,task_K).
    #[arg(long, value_name = "A,B,...", value_delimiter = ',')]
    names: Vec<String>,
    /// sensor_msgs/msg/JointState topic of bags and MCAP files.
    #[arg(long, default_value = "/joint_states")]
    topic: String,
    /// What the learned tasks imitate: position, or pose (their demonstrations get the hand's
    /// FK orientation qx, qy, qz, qw and the plan tracks it). Default: pose when every
    /// demonstration has quaternion columns, else position.
    #[arg(long, value_enum)]
    space: Option<SpaceArg>,
    /// Gaussian states per task.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    states_per_task: u64,
    /// The states' duration distribution.
    #[arg(long, value_enum, default_value = "gaussian")]
    duration: DurationArg,
    /// How EM starts: equal-split or seeded k-means.
    #[arg(long, value_enum, default_value = "equal-split")]
    init: SequenceInitArg,
    /// Seed of the k-means start.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Added to every state covariance's diagonal (raise it for degenerate data).
    #[arg(long, default_value_t = 1e-6)]
    reg_covar: f64,
    /// EM iterations at most.
    #[arg(long, default_value_t = 100)]
    max_iter: usize,
    /// EM stops when the mean log-likelihood per sample changes by less.
    #[arg(long, default_value_t = 1e-4)]
    tol: f64,
}

/// `sequence learn --duration`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum DurationArg {
    /// Gaussian over seconds.
    Gaussian,
    /// Log-normal over seconds.
    Lognormal,
}

/// `sequence learn --init`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum SequenceInitArg {
    /// Every demonstration cut into equal parts.
    EqualSplit,
    /// k-means clusters ordered by time.
    Kmeans,
}

impl SequenceLearnFlags {
    fn run(self) -> Result<(), Failure> {
        use taskseq_core::mixture::sequence::{DurationKind, SequenceConfig, SequenceInit};
        cmd::sequence::learn_sequence(&cmd::sequence::LearnArgs {
            schedule: self.schedule,
            demos: self.demos,
            out: self.out,
            names: self.names,
            topic: self.topic,
            space: self.space.map(|s| match s {
                SpaceArg::Position => taskseq_core::plan::schedule::Space::Position,
                SpaceArg::Pose => taskseq_core::plan::schedule::Space::Pose,
            }),
            model: SequenceConfig {
                n_tasks: self.tasks as usize,
                states_per_task: self.states_per_task as usize,
                duration: match self.duration {
                    DurationArg::Gaussian => DurationKind::Gaussian,
                    DurationArg::Lognormal => DurationKind::Lognormal,
                },
                init: match self.init {
                    SequenceInitArg::EqualSplit => SequenceInit::EqualSplit,
                    SequenceInitArg::Kmeans => SequenceInit::Kmeans,
                },
                seed: self.seed,
                reg_covar: self.reg_covar,
                max_iter: self.max_iter,
                tol: self.tol,
                ..Default::default()
            },
        })
    }
}

/// `demos import`'s flags.
#[derive(clap::Args)]
pub(crate) struct ImportFlags {
    /// Recordings: bag folders, .mcap files or joint CSVs.
    #[arg(value_name = "INPUT", required = true, num_args = 1..)]
    pub(crate) inputs: Vec<PathBuf>,
    /// Output folder for demo_<i>.csv.
    #[arg(long, value_name = "DIR")]
    pub(crate) out: PathBuf,
    /// Take the chain from this schedule's robot section.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["urdf", "base", "tip"], required_unless_present = "urdf")]
    pub(crate) schedule: Option<PathBuf>,
    /// URDF of the chain (with --base and --tip).
    #[arg(long, value_name = "FILE", requires_all = ["base", "tip"])]
    pub(crate) urdf: Option<PathBuf>,
    /// Base link (with --urdf).
    #[arg(long)]
    pub(crate) base: Option<String>,
    /// Tip link (with --urdf).
    #[arg(long)]
    pub(crate) tip: Option<String>,
    /// sensor_msgs/msg/JointState topic of bags and MCAP files.
    #[arg(long, default_value = "/joint_states")]
    pub(crate) topic: String,
    /// Resampling rate in Hz.
    #[arg(long, default_value_t = 100.0)]
    pub(crate) rate: f64,
    /// Keep these time windows of each recording, seconds from its first sample: t0:t1,t2:t3.
    #[arg(long, value_name = "T0:T1,...", conflicts_with = "segment_at_rest")]
    pub(crate) segment: Option<String>,
    /// Cut each recording at its rests.
    #[arg(long)]
    pub(crate) segment_at_rest: bool,
    /// Drop the rests at the start and end of each demonstration (one rest sample kept).
    #[arg(long)]
    pub(crate) trim_rests: bool,
    /// The demonstrations' space: position writes t, x, y, z and the joints; pose also the hand
    /// orientation qx, qy, qz, qw (the tip frame in the base frame from FK, qw >= 0).
    #[arg(long, value_enum, default_value = "position")]
    pub(crate) space: SpaceArg,
    /// Rest: every joint slower than this (rad/s or m/s).
    #[arg(long, default_value_t = 0.05)]
    pub(crate) rest_speed: f64,
    /// Rest: at least this long (s).
    #[arg(long, default_value_t = 0.5)]
    pub(crate) rest_duration: f64,
    /// Time column of joint CSVs.
    #[arg(long, default_value = "t")]
    pub(crate) time_column: String,
    /// Unit of the CSV time column.
    #[arg(long, value_enum, default_value = "s")]
    pub(crate) time_unit: TimeUnitArg,
    /// Align the demonstrations in time: dtw aligns each to the first by dynamic time warping.
    #[arg(long, value_enum)]
    pub(crate) align: Option<AlignArg>,
}

/// `demos import --space`.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum SpaceArg {
    /// Hand position.
    Position,
    /// Hand position and orientation.
    Pose,
}

/// `demos import --align`.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum AlignArg {
    /// Dynamic time warping to the first demonstration.
    Dtw,
}

/// `demos import --time-unit`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum TimeUnitArg {
    /// Seconds.
    S,
    /// Nanoseconds.
    Ns,
}

/// `ask`'s flags.
#[derive(clap::Args)]
pub(crate) struct AskFlags {
    /// State folder (created by the first call).
    #[arg(long, value_name = "DIR")]
    state: PathBuf,
    /// Schedule file of a new optimization (only when DIR holds none).
    #[arg(long, value_name = "FILE")]
    schedule: Option<PathBuf>,
    /// Override optimizer.method of a new optimization.
    #[arg(long, value_enum)]
    method: Option<AskMethod>,
    /// Override optimizer.seed of a new optimization.
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Write the trajectories at HZ (a natural cubic spline through the plan's grid) instead
    /// of on the plan's grid.
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    rate: Option<f64>,
}

impl AskFlags {
    fn run(self) -> Result<(), Failure> {
        cmd::asktell::ask(&cmd::asktell::AskArgs {
            state: self.state,
            schedule: self.schedule,
            method: self.method.map(AskMethod::method),
            seed: self.seed,
            rate: self.rate,
        })
    }
}

/// `tell`'s flags.
#[derive(clap::Args)]
pub(crate) struct TellFlags {
    /// State folder.
    #[arg(long, value_name = "DIR")]
    state: PathBuf,
    /// The batch's costs (JSON).
    #[arg(
        value_name = "COSTS",
        required_unless_present = "measured",
        conflicts_with = "measured"
    )]
    costs: Option<PathBuf>,
    /// Folder of measured trajectories (rollout_<i>.csv).
    #[arg(long, value_name = "DIR")]
    measured: Option<PathBuf>,
}

impl TellFlags {
    fn run(self) -> Result<(), Failure> {
        cmd::asktell::tell(&cmd::asktell::TellArgs {
            state: self.state,
            costs: self.costs,
            measured: self.measured,
        })
    }
}

/// `ask --method`: the sampling methods (L-BFGS needs a gradient no robot measures).
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum AskMethod {
    /// CMA-ES (what auto runs under ask/tell).
    Auto,
    /// CMA-ES.
    Cmaes,
    /// PI^BB with covariance adaptation.
    Pi2Cma,
    /// PI², the paper's.
    Pi2,
}

impl AskMethod {
    fn method(self) -> taskseq_core::plan::schedule::OptimizerMethod {
        use taskseq_core::plan::schedule::OptimizerMethod as M;
        match self {
            AskMethod::Auto => M::Auto,
            AskMethod::Cmaes => M::Cmaes,
            AskMethod::Pi2Cma => M::Pi2Cma,
            AskMethod::Pi2 => M::Pi2,
        }
    }
}

/// `plan --log-format`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum LogFormatArg {
    /// CDR-encoded ROS 2 messages (profile ros2).
    Ros2,
    /// JSON messages with JSON Schema schemas.
    FoxgloveJson,
}

/// `export --format`.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub(crate) enum ExportFormat {
    /// trajectory_msgs/msg/JointTrajectory as YAML (what `ros2 topic pub` takes).
    Yaml,
    /// The same message as JSON.
    Json,
    /// t and the joints, one row per point.
    Csv,
}

/// `fit --space`.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum Space {
    /// x, y, z.
    Cartesian,
    /// Every column other than t, x, y, z.
    Joint,
}

impl Command {
    /// Converts the flags into the command's options and runs it.
    pub(crate) fn run(self, quiet: bool) -> Result<(), Failure> {
        match self {
            Command::Plan {
                schedule,
                out,
                threads,
                seed,
                json,
                log_format,
                start_time,
                allow_fk_mismatch,
                rate,
            } => cmd::plan::run(&cmd::plan::PlanArgs {
                schedule,
                out,
                threads: threads.map(|t| t as usize),
                seed,
                json,
                quiet,
                log: LogChoice {
                    format: log_format.into(),
                    start_time,
                    rate,
                },
                allow_fk_mismatch,
            }),
            Command::Export {
                file,
                out,
                format,
                salvage,
                rate,
                speed,
                start_joints,
            } => cmd::export::run(
                &file,
                &out,
                format,
                salvage,
                cmd::export::Controller::from_flags(rate, speed, start_joints)?,
            ),
            Command::Sweep {
                schedule,
                grid,
                out,
                jobs,
                resume,
                full_outputs,
            } => cmd::sweep::run(&cmd::sweep::SweepArgs {
                schedule,
                grid,
                out,
                jobs: taskseq_core::optim::thread_count(jobs.map_or(0, |j| j as usize)),
                resume,
                full_outputs,
                quiet,
                log: LogChoice {
                    format: LogFormat::Ros2,
                    start_time: 0.0,
                    rate: None,
                },
            }),
            Command::Ask(flags) => flags.run(),
            Command::Tell(flags) => flags.run(),
            Command::Demos {
                command: DemosCommand::Import(import),
            } => import.run(),
            Command::Sequence {
                command: SequenceCommand::Learn(flags),
            } => flags.run(),
            Command::Fit(flags) => flags.run(),
            Command::Fk { urdf, base, tip, q } => cmd::fk::run(&urdf, &base, &tip, &q),
            Command::Inspect { file, json } => cmd::inspect::run(&file, json),
        }
    }
}

impl From<LogFormatArg> for LogFormat {
    fn from(f: LogFormatArg) -> Self {
        match f {
            LogFormatArg::Ros2 => LogFormat::Ros2,
            LogFormatArg::FoxgloveJson => LogFormat::FoxgloveJson,
        }
    }
}

impl ImportFlags {
    /// `demos import`: the chain's source and the import options, then the import.
    fn run(self) -> Result<(), Failure> {
        let chain = match (self.schedule, self.urdf) {
            (Some(s), _) => cmd::demos::ChainSource::Schedule(s),
            (None, Some(u)) => cmd::demos::ChainSource::Urdf {
                urdf: u,
                base: self.base.unwrap_or_default(),
                tip: self.tip.unwrap_or_default(),
            },
            (None, None) => unreachable!("clap requires --schedule or --urdf"),
        };
        let segments = match &self.segment {
            Some(text) => {
                cmd::demos::parse_segments(text).map_err(|m| usage(format!("--segment {m}")))?
            }
            None => Vec::new(),
        };
        let options = cmd::demos::ImportOptions {
            topic: self.topic,
            rate: self.rate,
            segments,
            at_rest: self.segment_at_rest,
            rest_speed: self.rest_speed,
            rest_duration: self.rest_duration,
            time_column: self.time_column,
            time_unit: match self.time_unit {
                TimeUnitArg::S => TimeUnit::Seconds,
                TimeUnitArg::Ns => TimeUnit::Nanoseconds,
            },
            align_dtw: self.align == Some(AlignArg::Dtw),
            trim_rests: self.trim_rests,
            pose: self.space == SpaceArg::Pose,
        };
        cmd::demos::run(&self.inputs, &self.out, &chain, &options)
    }
}
