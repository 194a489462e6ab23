//! `taskseq demos import`: robot recordings (ROS 2 bags, MCAP logs, joint CSVs) to demonstration
//! CSVs with hand positions from FK, resampled and cut into demonstrations.

use std::path::{Path, PathBuf};

use taskseq_core::demos::cut::{CutNames, CutOptions, check_dtw_memory, cut};
use taskseq_core::demos::file::Demonstration;
use taskseq_core::demos::recording::{
    JointRecording, TimeUnit, align_dtw, demonstration_csv, demonstration_from_joints,
    read_joint_csv, read_joint_states,
};
use taskseq_core::plan::schedule::PlanConfig;
use taskseq_core::robot::{Chain, ChainOptions};

use crate::failure::{Failure, bad_data, runtime, usage};
use crate::guard::{Output, refuse_overwriting};

/// The flags behind [`CutOptions`], for the errors.
const FLAGS: CutNames = CutNames {
    rate: "--rate",
    segments: "--segment",
    rest_speed: "--rest-speed",
    rest_duration: "--rest-duration",
};

/// Where the chain comes from.
pub enum ChainSource {
    /// A schedule's robot (and, with a task name, nothing else: tasks only name the output).
    Schedule(PathBuf),
    /// A URDF file with base and tip links.
    Urdf {
        urdf: PathBuf,
        base: String,
        tip: String,
    },
}

/// How the recordings become demonstrations.
pub struct ImportOptions {
    /// Topic of the joint states in bags and MCAP files.
    pub topic: String,
    /// Resampling rate (Hz).
    pub rate: f64,
    /// Time windows `(t0, t1)` in seconds from each recording's first sample.
    pub segments: Vec<(f64, f64)>,
    /// Cut at rests.
    pub at_rest: bool,
    /// Rest speed threshold.
    pub rest_speed: f64,
    /// Minimum rest duration (s).
    pub rest_duration: f64,
    /// CSV time column and unit.
    pub time_column: String,
    /// CSV time unit.
    pub time_unit: TimeUnit,
    /// Align every demonstration to the first by dynamic time warping.
    pub align_dtw: bool,
    /// Drop the rests at the start and end of each demonstration (one rest sample kept).
    pub trim_rests: bool,
    /// Also write the hand orientation (`qx, qy, qz, qw` from FK).
    pub pose: bool,
}

fn chain_of(source: &ChainSource) -> Result<Chain, Failure> {
    match source {
        ChainSource::Schedule(path) => {
            let cfg = PlanConfig::from_file(path)?;
            Ok(taskseq_core::plan::load_robot(&cfg)?.1)
        }
        ChainSource::Urdf { urdf, base, tip } => Ok(Chain::from_urdf_file(
            urdf,
            base,
            tip,
            &ChainOptions::default(),
        )?),
    }
}

fn read(input: &Path, o: &ImportOptions) -> Result<JointRecording, Failure> {
    let is_csv = input
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    Ok(if is_csv {
        read_joint_csv(input, &o.time_column, o.time_unit)?
    } else {
        read_joint_states(input, &o.topic)?
    })
}

/// Reads every input, builds every demonstration, and only then writes `out/demo_<i>.csv`.
pub fn run(
    inputs: &[PathBuf],
    out: &Path,
    chain: &ChainSource,
    o: &ImportOptions,
) -> Result<(), Failure> {
    let cut_options = CutOptions {
        rate: o.rate,
        windows: o.segments.clone(),
        at_rest: o.at_rest,
        rest_speed: o.rest_speed,
        rest_duration: o.rest_duration,
        trim_rests: o.trim_rests,
    };
    // The flags alone are a usage error, before anything is read.
    cut_options
        .check(&FLAGS)
        .map_err(|e| usage(e.to_string()))?;
    let chain = chain_of(chain)?;
    let available = taskseq_core::plan::available_memory();
    let mut demos = read_all(inputs, &chain, o, &cut_options, available)?;
    // Every output name, now that the count is known (an input named demo_<i>.csv in OUT).
    for i in 0..demos.len() {
        let name = format!("demo_{i}.csv");
        refuse_overwriting("--out", Output::File(&out.join(name)), inputs)?;
    }
    if o.align_dtw && demos.len() > 1 {
        let n = demos[0].len();
        for demo in &demos[1..] {
            check_dtw_memory(n, demo.len(), available, "--align dtw")
                .map_err(|e| bad_data(&demo.path, e))?;
        }
        let reference = demos[0].clone();
        for demo in demos.iter_mut().skip(1) {
            let q = align_dtw(&reference.q, &demo.q, chain.dof());
            *demo = demonstration_from_joints(&chain, &demo.path, reference.t.clone(), q);
        }
    }
    write_all(out, &demos, &chain, o.pose)?;
    tracing::info!(
        "wrote {} demonstration(s) to {}",
        demos.len(),
        out.display()
    );
    Ok(())
}

/// Every input's demonstrations, in input order, then segment order; each recording's memory
/// estimate is taken off what the next may use.
fn read_all(
    inputs: &[PathBuf],
    chain: &Chain,
    o: &ImportOptions,
    cut_options: &CutOptions,
    available: Option<f64>,
) -> Result<Vec<Demonstration>, Failure> {
    let mut used = 0.0;
    let mut demos: Vec<Demonstration> = Vec::new();
    for input in inputs {
        let rec = read(input, o)?;
        let q = rec.select(chain.joint_names())?;
        if rec.len() < 2 {
            return Err(bad_data(
                input,
                format!(
                    "only {} joint-state sample(s); a demonstration needs at least 2",
                    rec.len()
                ),
            ));
        }
        let left = available.map(|a| a - used);
        let got = cut(chain, input, &rec.t, &q, cut_options, &FLAGS, left)?;
        used += got.bytes;
        for w in &got.warnings {
            tracing::warn!("{w}");
        }
        demos.extend(got.demos);
    }
    Ok(demos)
}

/// `out/demo_<i>.csv`: every file staged first, then renamed into place; on a failure the staged
/// files are removed.
fn write_all(
    out: &Path,
    demos: &[Demonstration],
    chain: &Chain,
    pose: bool,
) -> Result<(), Failure> {
    std::fs::create_dir_all(out)
        .map_err(|e| runtime(format!("cannot create {}: {e}", out.display())))?;
    let mut written = Vec::new();
    for (i, demo) in demos.iter().enumerate() {
        let tmp = out.join(format!(".demo_{i}.csv.tmp-{}", std::process::id()));
        if let Err(e) = std::fs::write(&tmp, demonstration_csv(demo, chain, pose)) {
            let _ = std::fs::remove_file(&tmp);
            for p in &written {
                let _ = std::fs::remove_file(p);
            }
            return Err(runtime(format!("cannot write {}: {e}", tmp.display())));
        }
        written.push(tmp);
    }
    for (i, tmp) in written.iter().enumerate() {
        std::fs::rename(tmp, out.join(format!("demo_{i}.csv")))
            .map_err(|e| runtime(format!("cannot write {}: {e}", out.display())))?;
    }
    Ok(())
}

/// `--segment t0:t1,t2:t3`.
pub fn parse_segments(text: &str) -> Result<Vec<(f64, f64)>, String> {
    text.split(',')
        .map(|w| {
            let (a, b) = w
                .split_once(':')
                .ok_or_else(|| format!("'{w}': a segment is t0:t1 (seconds)"))?;
            let p = |v: &str| {
                v.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("'{w}': '{v}' is not a number"))
            };
            Ok((p(a)?, p(b)?))
        })
        .collect()
}
