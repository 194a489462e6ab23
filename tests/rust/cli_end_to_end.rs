//! End-to-end tests of the `taskseq` binary: outputs, exit codes, messages, no partial output.

#[path = "common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const OPTIMIZER: &str = r#"{"method": "pi2", "updates": 4, "rollouts": 4, "repetitions": 2, "noise_variance": 0.001, "seed": 1}"#;

fn taskseq(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_taskseq"))
        .args(args)
        .output()
        .expect("the taskseq binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn no_panic(o: &Output) {
    let e = stderr(o);
    assert!(!e.contains("panicked"), "a panic reached the user: {e}");
}

/// The folder and every hidden staging folder beside it are absent.
fn nothing_left(out: &Path) {
    assert!(!out.exists(), "{} was created", out.display());
    let parent = out.parent().unwrap();
    if parent.exists() {
        for e in std::fs::read_dir(parent).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(!name.contains(".tmp-"), "staging folder {name} left behind");
        }
    }
}

fn problem(tag: &str) -> (PathBuf, PathBuf) {
    let dir = common::temp_dir(tag);
    let schedule = common::two_task_problem(&dir, OPTIMIZER);
    (dir, schedule)
}

#[test]
fn plan_writes_every_output_and_json_stdout_is_the_summary_alone() {
    let (dir, schedule) = problem("cli-plan");
    let out = dir.join("out");
    let o = taskseq(&[
        "plan",
        "--schedule",
        schedule.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "2",
        "--json",
    ]);
    no_panic(&o);
    assert!(o.status.success(), "{}", stderr(&o));
    let printed: serde_json::Value =
        serde_json::from_slice(&o.stdout).expect("stdout is exactly one JSON document");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(printed, written);
    for key in [
        "cost_initial",
        "cost_final",
        "cost_history",
        "tracking_error_max_m",
        "blend_jump_max_m",
        "joint_limit_violations",
        "dof",
        "joint_names",
        "n_steps",
        "dt",
        "threads",
        "seed",
        "elapsed_s",
        "taskseq_version",
    ] {
        assert!(written.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(written["threads"], 2);
    assert_eq!(written["seed"], 1);
    assert_eq!(written["cost_history"].as_array().unwrap().len(), 2);
    assert_eq!(written["cost_history"][0].as_array().unwrap().len(), 5);
    for f in [
        "plan.mcap",
        "trajectory.csv",
        "figures/cartesian.svg",
        "figures/activation.svg",
        "figures/joints.svg",
        "figures/cost.svg",
        "figures/path3d.svg",
        "figures/velocity.svg",
    ] {
        let p = out.join(f);
        assert!(
            p.metadata().map(|m| m.len() > 100).unwrap_or(false),
            "{f} is missing or empty"
        );
    }
    for f in [
        "cartesian",
        "activation",
        "joints",
        "cost",
        "path3d",
        "velocity",
    ] {
        let svg = std::fs::read_to_string(out.join(format!("figures/{f}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{f}.svg is not a complete SVG"
        );
        // Ticks are short: no "100000.0" or "-2.776e-17" style labels.
        for text in svg.split("<text").skip(1) {
            let label = text
                .split('>')
                .nth(1)
                .unwrap_or("")
                .split('<')
                .next()
                .unwrap_or("");
            assert!(
                !label.ends_with(".0") && !label.contains("e-1"),
                "{f}.svg has the tick label {label:?}"
            );
        }
    }
    // The run the plan comes from is marked; limits are drawn where the data come near them.
    let cost = std::fs::read_to_string(out.join("figures/cost.svg")).unwrap();
    assert!(cost.contains("chosen: repetition") && cost.contains("<circle"));
    let velocity = std::fs::read_to_string(out.join("figures/velocity.svg")).unwrap();
    assert!(velocity.contains("optimized q*") && velocity.contains("rad/s"));
    // The paper's figures: demonstrations and bands behind the references.
    for f in ["cartesian", "joints"] {
        let svg = std::fs::read_to_string(out.join(format!("figures/{f}.svg"))).unwrap();
        for needle in ["demonstrations", "GMR mean ± 2σ", "<polygon"] {
            assert!(svg.contains(needle), "{f}.svg lacks {needle}");
        }
    }
    // trajectory.csv re-parses and agrees with the summary.
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let names: Vec<String> = written["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    let mut expect = vec!["t".to_owned()];
    expect.extend(names.iter().cloned());
    expect.extend(["x", "y", "z", "ref_x", "ref_y", "ref_z"].map(String::from));
    assert_eq!(header, expect);
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len() as u64, written["n_steps"].as_u64().unwrap());
    let d = names.len();
    let track = rows
        .iter()
        .map(|r| {
            ((r[d + 1] - r[d + 4]).powi(2)
                + (r[d + 2] - r[d + 5]).powi(2)
                + (r[d + 3] - r[d + 6]).powi(2))
            .sqrt()
        })
        .fold(0.0, f64::max);
    assert!(
        (track - written["tracking_error_max_m"].as_f64().unwrap()).abs() < 1e-12,
        "{track}"
    );
    let dt = written["dt"].as_f64().unwrap();
    assert!((rows[1][0] - rows[0][0] - dt).abs() < 1e-12);

    // A second run replaces the folder (no stale staging folders), and is identical.
    let o2 = taskseq(&[
        "plan",
        "--schedule",
        schedule.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "1",
        "-q",
    ]);
    assert!(o2.status.success(), "{}", stderr(&o2));
    assert_eq!(
        csv,
        std::fs::read_to_string(out.join("trajectory.csv")).unwrap()
    );
    assert!(
        o2.stdout.is_empty() && o2.stderr.is_empty(),
        "-q prints nothing on success"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_schedules_give_documented_exit_codes_and_leave_nothing() {
    let (dir, schedule) = problem("cli-bad");
    let good = std::fs::read_to_string(&schedule).unwrap();
    let cases: Vec<(&str, String, i32, &str)> = vec![
        (
            "unknown field",
            good.replace(r#""base": "base""#, r#""base": "base", "colour": "red""#),
            65,
            "unknown field `colour`",
        ),
        (
            "wrong type",
            good.replace(r#""dt": 0.01"#, r#""dt": "fast""#),
            65,
            "invalid type",
        ),
        (
            "missing demos",
            good.replace("demos/wipe/*.csv", "demos/nope/*.csv"),
            66,
            "matches no file",
        ),
        (
            "missing urdf",
            good.replace(r#""urdf": "arm5.urdf""#, r#""urdf": "missing.urdf""#),
            66,
            "missing.urdf",
        ),
        (
            "all activations zero",
            good.replace("[3.2, 0], [4, 0]]", "[3.2, 0], [4, 0]], \"x\": []")
                .replace(
                    r#""reach": [[0, 1], [0.8, 1], [1.4, 0], [2.6, 0], [3.2, 1], [4, 1]]"#,
                    r#""reach": [[0, 1], [0.8, 1], [1.4, 0]]"#,
                )
                .replace(", \"x\": []", ""),
            65,
            "every task's activation is 0",
        ),
        (
            "unknown joint",
            good.replace(
                r#""tip": "tool"}"#,
                r#""tip": "tool", "joints": ["yaw", "elbw"]}"#,
            ),
            65,
            "'elbw'",
        ),
        (
            "syntax error",
            good.replacen('{', "{{", 1),
            65,
            "schedule.json:1:",
        ),
        (
            "zero rollouts",
            good.replace(r#""rollouts": 4"#, r#""rollouts": 0"#),
            65,
            "optimizer.rollouts",
        ),
    ];
    for (name, text, code, needle) in cases {
        std::fs::write(&schedule, &text).unwrap();
        let out = dir.join(format!("out-{}", name.replace(' ', "-")));
        let o = taskseq(&[
            "plan",
            "--schedule",
            schedule.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        no_panic(&o);
        assert_eq!(o.status.code(), Some(code), "{name}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("error: ") && e.contains(needle),
            "{name}: message lacks '{needle}': {e}"
        );
        assert!(o.stdout.is_empty(), "{name}: stdout not empty");
        nothing_left(&out);
    }
    let o = taskseq(&[
        "plan",
        "--schedule",
        dir.join("absent.json").to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(66));
    nothing_left(&dir.join("o"));
    let o = taskseq(&["plan", "--schedul", "x"]);
    assert_eq!(o.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn fk_fit_and_inspect_print_json() {
    let (dir, schedule) = problem("cli-tools");
    let urdf = common::fixture("arm5.urdf");
    let o = taskseq(&[
        "fk",
        "--urdf",
        urdf.to_str().unwrap(),
        "--base",
        "base",
        "--tip",
        "tool",
        "--q",
        "0.1,-0.2,0.3,0.4,0.5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["joint_names"].as_array().unwrap().len(), 5);
    assert_eq!(v["jacobian"].as_array().unwrap().len(), 3);
    assert_eq!(v["jacobian_full"].as_array().unwrap().len(), 6);
    assert_eq!(v["jacobian_full"][0].as_array().unwrap().len(), 5);
    let o = taskseq(&[
        "fk",
        "--urdf",
        urdf.to_str().unwrap(),
        "--base",
        "base",
        "--tip",
        "tol",
        "--q",
        "0",
    ]);
    assert_eq!(o.status.code(), Some(65));
    assert!(stderr(&o).contains("did you mean tool"), "{}", stderr(&o));
    let o = taskseq(&[
        "fk",
        "--urdf",
        urdf.to_str().unwrap(),
        "--base",
        "base",
        "--tip",
        "tool",
        "--q",
        "0,1",
    ]);
    assert_eq!(o.status.code(), Some(2));

    let pattern = dir.join("demos/wipe/*.csv");
    let o = taskseq(&[
        "fit",
        "--demos",
        pattern.to_str().unwrap(),
        "--space",
        "joint",
        "--components",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(m["columns"].as_array().unwrap().len(), 6);
    assert_eq!(m["weights"].as_array().unwrap().len(), 3);
    assert!(m["converged"].as_bool().unwrap());

    let out = dir.join("out");
    let o = taskseq(&[
        "plan",
        "--schedule",
        schedule.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = taskseq(&["inspect", out.join("plan.mcap").to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let topics: Vec<&str> = r["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    for t in [
        "/robot_description",
        "/tf",
        "/joint_states",
        "/joint_states/ik",
        "/cartesian/blended",
        "/cartesian/achieved",
        "/reference/cartesian/reach",
        "/reference/joints/wipe",
        "/activation",
        "/optimizer/cost",
    ] {
        assert!(topics.contains(&t), "missing channel {t}");
    }
    // The plan's outcome, from the log and the summary.json beside it.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let plan = &r["plan"];
    for k in [
        "cost_initial",
        "cost_final",
        "tracking_error_max_m",
        "joint_limit_violations",
        "optimizer_method",
        "tasks",
    ] {
        assert_eq!(plan[k], summary[k], "{k}");
    }
    assert_eq!(plan["joints"], summary["joint_names"]);
    assert_eq!(plan["wall_s"], summary["elapsed_s"]);
    assert_eq!(plan["base"], "base");
    let o = taskseq(&["inspect", out.join("plan.mcap").to_str().unwrap()]);
    let text = String::from_utf8(o.stdout).unwrap();
    let cost = format!(
        "cost: {:.6} -> {:.6}",
        summary["cost_initial"].as_f64().unwrap(),
        summary["cost_final"].as_f64().unwrap()
    );
    assert!(
        text.contains(&cost) && text.contains("wall time:"),
        "{text}"
    );
    assert!(
        text.contains("tasks: reach, wipe (position space)"),
        "{text}"
    );
    assert_eq!(r["metadata"][0]["name"], "taskseq");
    let o = taskseq(&["inspect", schedule.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(65));
    no_panic(&o);
    // A URDF: its joints with types and limits, and the chains from the root to each leaf.
    let urdf = dir.join("arm5.urdf");
    let o = taskseq(&["inspect", urdf.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let u: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(u["urdf"]["root"], "base");
    assert_eq!(u["urdf"]["joints"].as_array().unwrap().len(), 6);
    assert_eq!(u["urdf"]["joints"][2]["kind"], "revolute");
    assert_eq!(u["urdf"]["joints"][2]["upper"], 2.6);
    assert_eq!(u["urdf"]["joints"][5]["lower"], serde_json::Value::Null);
    assert_eq!(
        u["urdf"]["chains"],
        serde_json::json!([["base", "l1", "l2", "l3", "l4", "l5", "tool"]])
    );
    assert_eq!(u["urdf"]["chain_dofs"], serde_json::json!([5]));
    let o = taskseq(&["inspect", urdf.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&o.stdout)
            .contains("base -> l1 -> l2 -> l3 -> l4 -> l5 -> tool (5)")
    );
    std::fs::write(
        &urdf,
        "<robot name=\"x\"><link name=\"a\"/><link name=\"b\"/></robot>",
    )
    .unwrap();
    let o = taskseq(&["inspect", urdf.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(65), "{}", stderr(&o));
    assert!(stderr(&o).contains("2 root links"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn log_formats_start_time_and_export() {
    let (dir, schedule) = problem("formats");
    let out = dir.join("ros2");
    let s = schedule.to_str().unwrap();
    let o = taskseq(&[
        "plan",
        "--schedule",
        s,
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let ros2 = std::fs::read(out.join("plan.mcap")).unwrap();
    let o = taskseq(&["inspect", out.join("plan.mcap").to_str().unwrap(), "--json"]);
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for c in r["channels"].as_array().unwrap() {
        assert_eq!(c["message_encoding"], "cdr", "{c}");
    }
    // The JSON log is the one `--log-format foxglove-json` asks for, and start-time shifts both.
    let json_out = dir.join("json");
    let o = taskseq(&[
        "plan",
        "--schedule",
        s,
        "--out",
        json_out.to_str().unwrap(),
        "-q",
        "--log-format",
        "foxglove-json",
        "--start-time",
        "5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = taskseq(&[
        "inspect",
        json_out.join("plan.mcap").to_str().unwrap(),
        "--json",
    ]);
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["start_time_ns"], 5_000_000_000u64);
    for c in r["channels"].as_array().unwrap() {
        assert_eq!(c["message_encoding"], "json", "{c}");
    }
    assert_ne!(std::fs::read(json_out.join("plan.mcap")).unwrap(), ros2);
    for bad in [&["--log-format", "json"][..], &["--start-time", "-1"][..]] {
        let mut args = vec!["plan", "--schedule", s, "--out", "never"];
        args.extend_from_slice(bad);
        let o = taskseq(&args);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", stderr(&o));
        no_panic(&o);
        nothing_left(Path::new("never"));
    }
    // export: the same trajectory from either log; the CSV's joints are trajectory.csv's.
    let traj = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let d = traj.lines().next().unwrap().split(',').count() - 7;
    for log in [&out, &json_out] {
        let csv = dir.join("plan.csv");
        let o = taskseq(&[
            "export",
            log.join("plan.mcap").to_str().unwrap(),
            "--out",
            csv.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let got = std::fs::read_to_string(&csv).unwrap();
        for (a, b) in got.lines().skip(1).zip(traj.lines().skip(1)) {
            let a: Vec<&str> = a.split(',').collect();
            let b: Vec<&str> = b.split(',').collect();
            assert_eq!(a[1..], b[1..=d]);
        }
        assert_eq!(got.lines().count(), traj.lines().count());
    }
    let o = taskseq(&["export", "--help"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("ros2 topic pub"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `ask` and `tell` refuse what does not fit with the documented exit codes, each naming the
/// file or flag, and a refused `tell` leaves the state and the batch as they were.
#[test]
fn ask_and_tell_refuse_bad_calls_and_keep_the_state() {
    let (dir, schedule) = problem("cli-asktell");
    let state = dir.join("state");
    let (s, st) = (schedule.to_str().unwrap(), state.to_str().unwrap());
    let o = taskseq(&["ask", "--state", st]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("holds no optimization"),
        "{}",
        stderr(&o)
    );
    let o = taskseq(&["ask", "--state", st, "--schedule", s, "--method", "lbfgs"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = taskseq(&["ask", "--state", st, "--schedule", s]);
    no_panic(&o);
    assert!(o.status.success(), "{}", stderr(&o));
    let saved = std::fs::read(state.join("state.json")).unwrap();
    let batch = std::fs::read_to_string(state.join("batch/batch.json")).unwrap();
    assert!(batch.contains("\"batch\": 0"), "{batch}");
    let doc: serde_json::Value = serde_json::from_str(&batch).unwrap();
    let rollout = &doc["rollouts"][0];
    assert!(
        rollout["model_cost"].as_f64().unwrap().is_finite(),
        "{rollout}"
    );
    assert_eq!(rollout["limit_violations"]["position"], 0, "{rollout}");
    let o = taskseq(&["ask", "--state", st, "--schedule", s]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("already holds an optimization"),
        "{}",
        stderr(&o)
    );
    let costs = dir.join("costs.json");
    for (text, says) in [
        ("[1, 2]", "2 costs for a batch of 1"),
        (
            "{\"batch\": 3, \"costs\": [1]}",
            "the costs are of batch 3, but batch 0 is asked",
        ),
        ("[\"low\"]", "cost 0: expected a number or null"),
        ("[1,", "line 1"),
    ] {
        std::fs::write(&costs, text).unwrap();
        let o = taskseq(&["tell", "--state", st, costs.to_str().unwrap()]);
        no_panic(&o);
        assert_eq!(o.status.code(), Some(65), "{text}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{text}: {}", stderr(&o));
        assert!(stderr(&o).contains("costs.json"), "{}", stderr(&o));
    }
    let o = taskseq(&[
        "tell",
        "--state",
        st,
        dir.join("none.json").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(66), "{}", stderr(&o));
    let o = taskseq(&["tell", "--state", st, "--measured", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(66), "{}", stderr(&o));
    assert!(stderr(&o).contains("rollout_000.csv"), "{}", stderr(&o));
    assert_eq!(std::fs::read(state.join("state.json")).unwrap(), saved);
    assert!(state.join("batch/rollout_000.csv").exists());
    // The batch's own files, told as measured: state saved, the batch gone until the next ask.
    let o = taskseq(&[
        "tell",
        "--state",
        st,
        "--measured",
        state.join("batch").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!state.join("batch").exists());
    let told = std::fs::read(state.join("state.json")).unwrap();
    assert_ne!(told, saved);
    // Told again (a retry): refused, nothing changes.
    std::fs::write(&costs, "[1]").unwrap();
    let o = taskseq(&["tell", "--state", st, costs.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("holds no batch to tell"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(state.join("state.json")).unwrap(), told);
    let o = taskseq(&["tell", "--help"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("never told twice"));
    let _ = std::fs::remove_dir_all(&dir);
}
