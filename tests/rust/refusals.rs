//! The newer commands refuse what cannot be right (issue #38): resampling rates and cuts that
//! make no demonstration or more than memory holds, outputs that would overwrite an input,
//! truncated or corrupted MCAP logs, via-points and frames that cannot be met, malformed sweep
//! grids. Each case checks the exit code, the flag or field named in the message, that no
//! panic reached the user and that nothing was written.

#[path = "common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const OPTIMIZER: &str = r#"{"method": "pi2", "updates": 2, "rollouts": 3, "repetitions": 1, "noise_variance": 0.001, "seed": 1}"#;

fn taskseq(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_taskseq"))
        .args(args)
        .output()
        .expect("the taskseq binary runs")
}

fn plan(schedule: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["plan", "--schedule", s(schedule), "--out", s(out)];
    args.extend_from_slice(extra);
    taskseq(&args)
}

fn sweep(schedule: &Path, grid: &Path, out: &Path) -> Output {
    taskseq(&[
        "sweep",
        "--schedule",
        s(schedule),
        "--grid",
        s(grid),
        "--out",
        s(out),
    ])
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Asserts exit `code`, an `error:` line holding every needle, no panic, empty stdout.
fn refused(o: &Output, code: i32, needles: &[&str], case: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{case}: panic: {err}");
    assert_eq!(o.status.code(), Some(code), "{case}: {err}");
    assert!(err.contains("error: "), "{case}: no error line: {err}");
    for n in needles {
        assert!(err.contains(n), "{case}: message lacks '{n}': {err}");
    }
    assert!(o.stdout.is_empty(), "{case}: stdout not empty");
}

/// Asserts exit 0, showing stderr otherwise.
fn succeeded(o: &Output) {
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A joint CSV recording of the 5-joint arm: 10 s at 50 Hz, moving.
fn joint_recording(dir: &Path, name: &str) -> PathBuf {
    let mut text = String::from("t,yaw,shoulder,elbow,forearm_roll,wrist\n");
    for i in 0..=500 {
        let t = i as f64 * 0.02;
        let u = (t * 0.6).sin();
        text.push_str(&format!(
            "{t},{},{},{},{},{}\n",
            0.2 + 0.3 * u,
            0.5 + 0.1 * u,
            0.9 - 0.2 * u,
            0.3,
            0.4 + 0.1 * u
        ));
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn import(input: &Path, out: &Path, extra: &[&str]) -> Output {
    let urdf = common::fixture("arm5.urdf");
    let mut args = vec![
        "demos",
        "import",
        s(input),
        "--urdf",
        s(&urdf),
        "--base",
        "base",
        "--tip",
        "tool",
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    taskseq(&args)
}

#[test]
fn demos_import_refuses_rates_and_cuts_that_cannot_be_right_and_writes_nothing() {
    let dir = common::temp_dir("refuse-import");
    let rec = joint_recording(&dir, "rec.csv");
    let out = dir.join("out");
    // (flags, exit code, needles)
    let cases: &[(&[&str], i32, &[&str])] = &[
        (
            &["--rate", "1e9"],
            65,
            &["rec.csv", "--rate 1e9 Hz", "GB", "lower the rate"],
        ),
        (&["--rate", "1e8"], 65, &["rec.csv", "--rate 1e8 Hz", "GB"]),
        (&["--rate", "3e8"], 65, &["--rate", "GB"]),
        (
            &["--rate", "1e-9"],
            65,
            &["rec.csv", "--rate 1e-9 Hz gives 1 sample", "at least 2"],
        ),
        (&["--rate", "0.05"], 65, &["gives 1 sample"]),
        (&["--rate", "0"], 2, &["--rate", "got 0"]),
        (&["--rate=-5"], 2, &["--rate", "got -5"]),
        (&["--rate", "nan"], 2, &["--rate", "got NaN"]),
        (&["--rate", "inf"], 2, &["--rate", "got inf"]),
        (
            &["--segment", "0:3,2:5"],
            2,
            &["--segment", "segments 0 (0:3) and 1 (2:5) overlap"],
        ),
        (
            &["--segment", "4:6,1:4.5"],
            2,
            &["segments 0 (4:6) and 1 (1:4.5) overlap: the samples between 4 and 4.5 s"],
        ),
        (
            &["--segment", "2:3,0:10"],
            2,
            &["segments 0 (2:3) and 1 (0:10) overlap: the samples between 2 and 3 s"],
        ),
        (
            &["--segment", "nan:2"],
            2,
            &["--segment", "segment 0 (NaN:2)", "finite"],
        ),
        (&["--segment", "1:inf"], 2, &["--segment", "finite"]),
        (
            &["--segment", "3:1"],
            2,
            &["--segment", "t0 must be below t1"],
        ),
        (
            &["--segment", "20:30"],
            65,
            &["segment 0 (20:30) holds 0 samples"],
        ),
        (
            &["--segment-at-rest", "--rest-speed=-1"],
            2,
            &["--rest-speed", "got -1"],
        ),
        (
            &["--segment-at-rest", "--rest-speed", "0"],
            2,
            &["--rest-speed", "got 0"],
        ),
        (
            &["--segment-at-rest", "--rest-duration", "0"],
            2,
            &["--rest-duration", "got 0"],
        ),
        (
            &["--trim-rests", "--rest-duration", "inf"],
            2,
            &["--rest-duration", "got inf"],
        ),
    ];
    for (flags, code, needles) in cases {
        let o = import(&rec, &out, flags);
        refused(&o, *code, needles, &format!("{flags:?}"));
        assert!(!out.exists(), "{flags:?}: the output folder was created");
    }
    // A window reaching past the recording is clipped with a warning, not silently.
    let o = import(&rec, &out, &["--segment=-5:2,8:12"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("segment 0 (-5:2) reaches past the recording (0 to 10 s): kept 0:2"),
        "{err}"
    );
    assert!(
        err.contains("segment 1 (8:12)") && err.contains("kept 8:10"),
        "{err}"
    );
    let first = std::fs::read_to_string(out.join("demo_0.csv")).unwrap();
    assert_eq!(first.lines().count(), 1 + 201);
    // Touching windows share their boundary sample and are accepted.
    let o = import(&rec, &dir.join("touch"), &["--segment", "0:3,3:5"]);
    succeeded(&o);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_command_writes_over_one_of_its_inputs() {
    let dir = common::temp_dir("refuse-overwrite");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    // demos import: an input named demo_0.csv in OUT.
    let rec = joint_recording(&dir, "demo_0.csv");
    let before = std::fs::read(&rec).unwrap();
    let o = import(&rec, &dir, &[]);
    refused(
        &o,
        2,
        &["--out", "demo_0.csv", "is the input"],
        "import into itself",
    );
    assert_eq!(std::fs::read(&rec).unwrap(), before);
    // plan: an output folder that holds the schedule and the demonstrations would be replaced.
    let listing = |d: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    let files = listing(&dir);
    for out in [dir.clone(), dir.join("demos"), dir.join("demos/reach/..")] {
        let o = plan(&schedule, &out, &[]);
        refused(
            &o,
            2,
            &["--out", "would replace the folder holding the input"],
            "plan",
        );
        assert_eq!(listing(&dir), files, "plan --out {}", out.display());
    }
    // A plan to export.
    let out = dir.join("planned");
    let o = plan(&schedule, &out, &[]);
    succeeded(&o);
    let log = out.join("plan.mcap");
    let bytes = std::fs::read(&log).unwrap();
    for (target, format) in [
        (log.clone(), "csv"),
        (out.join("../planned/./plan.mcap"), "yaml"),
    ] {
        let o = taskseq(&["export", s(&log), "--out", s(&target), "--format", format]);
        refused(&o, 2, &["--out", "is the input"], "export over its log");
        assert_eq!(std::fs::read(&log).unwrap(), bytes, "the log was changed");
    }
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(&out, dir.join("link")).unwrap();
        let o = taskseq(&[
            "export",
            s(&log),
            "--out",
            s(&dir.join("link/plan.mcap")),
            "--format",
            "json",
        ]);
        refused(&o, 2, &["is the input"], "export through a link");
        assert_eq!(std::fs::read(&log).unwrap(), bytes);
    }
    // fit --out onto one of its demonstration files.
    let demo = dir.join("demos/reach/demo_0.csv");
    let before = std::fs::read(&demo).unwrap();
    let o = taskseq(&[
        "fit",
        "--demos",
        s(&dir.join("demos/reach/*.csv")),
        "--space",
        "joint",
        "--components",
        "2",
        "--out",
        s(&demo),
    ]);
    refused(&o, 2, &["--out", "is the input"], "fit over a demo");
    assert_eq!(std::fs::read(&demo).unwrap(), before);
    // sweep: a results table that is the grid file.
    let sweep_out = dir.join("sweep");
    std::fs::create_dir_all(&sweep_out).unwrap();
    let grid = sweep_out.join("results.json");
    std::fs::write(&grid, r#"{"optimizer.seed": [0, 1]}"#).unwrap();
    let o = sweep(&schedule, &grid, &sweep_out);
    refused(
        &o,
        2,
        &["--out", "results.json", "is the input"],
        "sweep over its grid",
    );
    assert!(!sweep_out.join("variants").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bytes` with `n` bytes flipped from `at`.
fn flipped(bytes: &[u8], at: usize, n: usize) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for x in &mut b[at..(at + n).min(bytes.len())] {
        *x ^= 0x5A;
    }
    b
}

#[test]
fn truncated_and_corrupted_logs_are_reported_as_such_and_salvaged_only_when_asked() {
    let dir = common::temp_dir("refuse-mcap");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    for format in ["ros2", "foxglove-json"] {
        let out = dir.join(format!("plan-{format}"));
        let o = plan(&schedule, &out, &["--log-format", format]);
        succeeded(&o);
        let bytes = std::fs::read(out.join("plan.mcap")).unwrap();
        let len = bytes.len();
        let mut broken: Vec<(String, Vec<u8>)> = Vec::new();
        for frac in [0.1, 0.25, 0.5, 0.75, 0.9] {
            let at = (len as f64 * frac) as usize;
            broken.push((
                format!("200 bytes flipped at {at}"),
                flipped(&bytes, at, 200),
            ));
            broken.push((format!("1 byte flipped at {at}"), flipped(&bytes, at, 1)));
            broken.push((format!("cut at {at}"), bytes[..at].to_vec()));
        }
        broken.push(("cut before the end magic".into(), bytes[..len - 3].to_vec()));
        broken.push(("a byte appended".into(), [&bytes[..], b"x"].concat()));
        for (case, data) in &broken {
            let case = format!("{format}: {case}");
            let path = dir.join("broken.mcap");
            std::fs::write(&path, data).unwrap();
            let target = dir.join("broken.csv");
            let o = taskseq(&["export", s(&path), "--out", s(&target)]);
            refused(
                &o,
                65,
                &["broken.mcap", "truncated or corrupt", "--salvage"],
                &case,
            );
            assert!(!target.exists(), "{case}: export wrote a file");
            let o = taskseq(&["inspect", s(&path)]);
            refused(&o, 65, &["broken.mcap", "truncated or corrupt"], &case);
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(!err.contains("Bad magic number"), "{case}: {err}");
            if case.contains("cut") {
                assert!(err.contains("truncated:"), "{case}: {err}");
            }
        }
        // A log cut in half: the Foxglove-JSON log's joint states before the cut are salvaged;
        // the ROS 2 log's one trajectory message is either whole or lost.
        let half = dir.join("half.mcap");
        std::fs::write(&half, &bytes[..len / 2]).unwrap();
        let target = dir.join("half.csv");
        let o = taskseq(&["export", s(&half), "--out", s(&target), "--salvage"]);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!err.contains("panicked"), "{err}");
        match o.status.code() {
            Some(0) => {
                assert!(
                    err.contains("salvaged") && err.contains("truncated"),
                    "{err}"
                );
                let rows = std::fs::read_to_string(&target).unwrap().lines().count();
                assert!(rows > 2 && rows < 402, "{format}: {rows} rows salvaged");
            }
            Some(65) => {
                assert!(err.contains("nothing could be salvaged"), "{err}");
                assert!(!target.exists());
            }
            other => panic!("{format}: exit {other:?}: {err}"),
        }
        if format == "foxglove-json" {
            assert_eq!(o.status.code(), Some(0), "{err}");
        }
        let _ = std::fs::remove_file(&target);
        // The whole log still exports, and --salvage changes nothing on it.
        let whole = out.join("plan.mcap");
        let a = dir.join("a.csv");
        let b = dir.join("b.csv");
        assert_eq!(
            taskseq(&["export", s(&whole), "--out", s(&a)])
                .status
                .code(),
            Some(0)
        );
        assert_eq!(
            taskseq(&["export", s(&whole), "--out", s(&b), "--salvage"])
                .status
                .code(),
            Some(0)
        );
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn via_points_and_frames_that_cannot_be_met_are_named() {
    let dir = common::temp_dir("refuse-via");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let text = std::fs::read_to_string(&schedule).unwrap();
    // The reach demonstrations' hand position at t = 2 s: via-points around it stay reachable.
    let demo = std::fs::read_to_string(dir.join("demos/reach/demo_0.csv")).unwrap();
    let row: Vec<f64> = demo
        .lines()
        .nth(101)
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(row[0], 2.0);
    let at = |dy: f64| format!("[{}, {}, {}]", row[1], row[2] + dy, row[3]);
    let with_via = |via: &str| {
        text.replacen(
            r#""gmm": {"components": 4}"#,
            &format!(r#""gmm": {{"components": 4}}, "via": {via}"#),
            1,
        )
    };
    for (std, needle) in [
        ("1e-300", "got 1e-300"),
        ("1e-7", "got 1e-7"),
        ("0", "got 0"),
    ] {
        let via = format!(r#"[{{"t": 2.0, "position": {}, "std": {std}}}]"#, at(0.0));
        std::fs::write(&schedule, with_via(&via)).unwrap();
        let out = dir.join("out");
        let o = plan(&schedule, &out, &[]);
        refused(
            &o,
            65,
            &["tasks[0].via[0].std", needle, "> 0 (metres), at least 1e-6"],
            std,
        );
        assert!(!out.exists());
    }
    // Two via-points at the same time 7 cm apart: planned, with a warning naming both.
    let pair = |t0: f64, t1: f64, std: f64| {
        format!(
            r#"[{{"t": {t0}, "position": {}, "std": {std}}}, {{"t": {t1}, "position": {}, "std": {std}}}]"#,
            at(-0.035),
            at(0.035)
        )
    };
    std::fs::write(&schedule, with_via(&pair(2.0, 2.0, 0.001))).unwrap();
    let out = dir.join("out");
    let o = plan(&schedule, &out, &["--json"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("tasks[0].via[0] (t = 2 s) and tasks[0].via[1] (t = 2 s) are 70.0 mm apart"),
        "{err}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let warnings = summary["warnings"].as_array().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().contains("70.0 mm apart")),
        "{summary}"
    );
    // Far apart in time, or within their deviations: no warning.
    for via in [pair(1.0, 3.0, 0.001), pair(2.0, 2.1, 0.05)] {
        std::fs::write(&schedule, with_via(&via)).unwrap();
        let o = plan(&schedule, &dir.join("out2"), &[]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("apart"), "{via}: {err}");
    }
    // The conditional product of frames on a task without frames: planned, with a warning.
    std::fs::write(
        &schedule,
        text.replacen(
            r#""gmm": {"components": 4}"#,
            r#""gmm": {"components": 4, "frames_product": "conditional"}"#,
            1,
        ),
    )
    .unwrap();
    let o = plan(&schedule, &dir.join("out3"), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("tasks[0].gmm.frames_product") && err.contains("changes nothing"),
        "{err}"
    );
    // A task-parameterized task whose object frame moved out of the arm's reach.
    let icub = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/icub");
    let shipped = std::fs::read_to_string(icub.join("reach_and_place.json")).unwrap();
    for (from, to) in [
        ("[-0.265, 0.095, 0.05]", "[-1.265, 0.095, 0.05]"),
        ("[-0.235, 0.265, 0.05]", "[-0.235, 0.265, 2.05]"),
    ] {
        let moved = shipped
            .replace(
                r#""model.urdf""#,
                &format!("{:?}", icub.join("model.urdf").to_str().unwrap()),
            )
            .replace(
                "\"demos/reach_and_place/*.csv\"",
                &format!(
                    "{:?}",
                    icub.join("demos/reach_and_place/*.csv").to_str().unwrap()
                ),
            )
            .replace(from, to);
        assert_ne!(moved, shipped);
        let path = dir.join("far.json");
        std::fs::write(&path, moved).unwrap();
        let out = dir.join("far");
        let o = plan(&path, &out, &[]);
        refused(
            &o,
            65,
            &[
                "far.json",
                "tasks[0].frames_at_plan",
                "out of the arm's reach",
                to,
            ],
            to,
        );
        assert!(!out.exists());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sweep_grids_are_checked_whole_before_the_first_plan() {
    let dir = common::temp_dir("refuse-sweep");
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    let cases: &[(&str, &[&str])] = &[
        ("[]", &["variants: is empty"]),
        ("{}", &["grid: is empty"]),
        (
            r#"{"optimizer.seed": 3}"#,
            &["grid.optimizer.seed", "not a list", "[3]"],
        ),
        (
            r#"{"optimizer.seed": [0, 1], "time.dt": 0.01}"#,
            &["grid.time.dt", "not a list"],
        ),
        (
            r#"{"optimizer.seed": []}"#,
            &["grid.optimizer.seed", "no value"],
        ),
        (
            r#"{"optimizer.seedd": [1, 2]}"#,
            &["optimizer.seedd = 1", "unknown field `seedd`"],
        ),
        (
            r#"{"optimizer.seed": [0, "x"]}"#,
            &["optimizer.seed = \"x\"", "invalid type"],
        ),
        (
            r#"{"tasks[nope].start": [1.0]}"#,
            &["tasks[nope].start = 1.0", "no element named 'nope'"],
        ),
        (
            r#"[{"optimizer.seed": 1}, {"optimizer.rollouts": "many"}]"#,
            &["optimizer.rollouts = \"many\"", "invalid type"],
        ),
        (
            r#"[{"time": {"dt": 0.01, "durationn": 4}}]"#,
            &["unknown field `durationn`"],
        ),
    ];
    for (grid_text, needles) in cases {
        let grid = dir.join("grid.json");
        std::fs::write(&grid, grid_text).unwrap();
        let out = dir.join("out");
        let o = sweep(&schedule, &grid, &out);
        let mut all = vec!["grid.json: "];
        all.extend_from_slice(needles);
        refused(&o, 65, &all, grid_text);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !err.contains("schedule.json:"),
            "{grid_text}: cites the schedule file: {err}"
        );
        assert!(!out.exists(), "{grid_text}: the output folder was created");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
