//! The bad-input suite: 38 malformed inputs fed to the `taskseq` CLI (schedule, demonstration
//! CSV, URDF, output folder). Each must exit with the documented code, print one clear message
//! naming the offending file, field or value, never panic, and leave no output behind. The
//! full-disk case is a failing writer in crates/taskseq-core/src/log.rs's tests and the staging
//! test in crates/taskseq-cli/src/output.rs.

#[path = "common/mod.rs"]
mod common;

use std::path::Path;
use std::process::Command;

const OPTIMIZER: &str =
    r#"{"updates": 2, "rollouts": 3, "repetitions": 1, "noise_variance": 0.001}"#;

/// How a case breaks the fixture problem in `dir`.
enum Break {
    Schedule(&'static str, &'static str),
    Demo(&'static str, fn(&str) -> String),
    AllDemos(&'static str, fn(&str) -> String),
    Urdf(fn(&str) -> String),
    Out(fn(&Path) -> std::path::PathBuf),
}

struct Case {
    name: &'static str,
    how: Break,
    code: i32,
    needles: &'static [&'static str],
}

fn cases() -> Vec<Case> {
    use Break::*;
    vec![
        Case {
            name: "schedule syntax error",
            how: Schedule("\"robot\": {", "\"robot\": {{"),
            code: 65,
            needles: &["schedule.json:2:"],
        },
        Case {
            name: "schedule unknown field",
            how: Schedule(r#""base": "base""#, r#""base": "base", "colour": "red""#),
            code: 65,
            needles: &["schedule.json:", "unknown field `colour`"],
        },
        Case {
            name: "schedule wrong type",
            how: Schedule(r#""dt": 0.01"#, r#""dt": "fast""#),
            code: 65,
            needles: &["schedule.json:3:", "invalid type"],
        },
        Case {
            name: "dt <= 0",
            how: Schedule(r#""dt": 0.01"#, r#""dt": 0"#),
            code: 65,
            needles: &["time.dt", "got 0"],
        },
        Case {
            name: "duration < dt",
            how: Schedule(r#""duration": 4.0"#, r#""duration": 0.001"#),
            code: 65,
            needles: &["time.duration", "0.001"],
        },
        Case {
            name: "no tasks",
            how: Schedule(r#""tasks": ["#, r#""tasks": [], "old": ["#),
            code: 65,
            needles: &["unknown field `old`"],
        },
        Case {
            name: "duplicate task names",
            how: Schedule(r#""name": "wipe""#, r#""name": "reach""#),
            code: 65,
            needles: &["tasks[1].name", "unique"],
        },
        Case {
            name: "negative activation",
            how: Schedule("[0.8, 1]", "[0.8, -1]"),
            code: 65,
            needles: &["activation.keyframes.reach[1]", "negative"],
        },
        Case {
            name: "all activations zero somewhere",
            how: Schedule("[3.2, 1], [4, 1]", "[3.2, 0], [4, 0]"),
            code: 65,
            needles: &["every task's activation is 0 at t = 3.2"],
        },
        Case {
            name: "activation names an unknown task",
            how: Schedule(
                r#""wipe": [[0, 0]"#,
                r#""ghost": [[0, 1]], "wipe": [[0, 0]"#,
            ),
            code: 65,
            needles: &["activation.keyframes.ghost", "names no task"],
        },
        Case {
            name: "unknown joint name",
            how: Schedule(
                r#""tip": "tool"}"#,
                r#""tip": "tool", "joints": ["yaw", "elbw"]}"#,
            ),
            code: 65,
            needles: &["robot.joints", "'elbw'", "shoulder"],
        },
        Case {
            name: "negative velocity limit",
            how: Schedule(
                r#""tip": "tool"}"#,
                r#""tip": "tool", "velocity_limits": -1.5}"#,
            ),
            code: 65,
            needles: &["robot.velocity_limits", "got -1.5"],
        },
        Case {
            name: "zero acceleration limit of one joint",
            how: Schedule(
                r#""tip": "tool"}"#,
                r#""tip": "tool", "acceleration_limits": {"elbow": 0}}"#,
            ),
            code: 65,
            needles: &["robot.acceleration_limits.elbow", "got 0"],
        },
        Case {
            name: "negative jerk limit of one joint",
            how: Schedule(
                r#""tip": "tool"}"#,
                r#""tip": "tool", "jerk_limits": {"elbow": -100}}"#,
            ),
            code: 65,
            needles: &["robot.jerk_limits.elbow", "got -100"],
        },
        Case {
            name: "jerk limit of a joint not in the chain",
            how: Schedule(
                r#""tip": "tool"}"#,
                r#""tip": "tool", "jerk_limits": {"elbw": 500.0}}"#,
            ),
            code: 65,
            needles: &["robot.jerk_limits.elbw", "not an active joint", "elbow"],
        },
        Case {
            name: "velocity limit of a joint not in the chain",
            how: Schedule(
                r#""tip": "tool"}"#,
                r#""tip": "tool", "velocity_limits": {"elbw": 2.0}}"#,
            ),
            code: 65,
            needles: &["robot.velocity_limits.elbw", "not an active joint", "elbow"],
        },
        Case {
            name: "zero rollouts",
            how: Schedule(r#""rollouts": 3"#, r#""rollouts": 0"#),
            code: 65,
            needles: &["optimizer.rollouts"],
        },
        Case {
            name: "negative temperature",
            how: Schedule(r#""rollouts": 3"#, r#""rollouts": 3, "temperature": -0.3"#),
            code: 65,
            needles: &["optimizer.temperature", "-0.3"],
        },
        Case {
            name: "zero updates",
            how: Schedule(r#""updates": 2"#, r#""updates": 0"#),
            code: 65,
            needles: &["optimizer.updates"],
        },
        Case {
            name: "csv missing column",
            how: Demo("reach/demo_2.csv", |t| {
                t.lines()
                    .map(|l| {
                        l.split(',')
                            .enumerate()
                            .filter(|(i, _)| *i != 3)
                            .map(|(_, c)| c)
                            .collect::<Vec<_>>()
                            .join(",")
                            + "\n"
                    })
                    .collect()
            }),
            code: 65,
            needles: &["demo_2.csv:1:1", "missing column(s): z"],
        },
        Case {
            name: "csv unknown extra column",
            how: Demo("reach/demo_1.csv", |t| {
                t.lines()
                    .enumerate()
                    .map(|(i, l)| format!("{l},{}\n", if i == 0 { "extra" } else { "1" }))
                    .collect()
            }),
            code: 65,
            needles: &["demo_1.csv:1:", "unknown column 'extra'"],
        },
        Case {
            name: "csv non-numeric cell",
            how: Demo("wipe/demo_0.csv", |t| t.replacen("\n0.02,", "\nabc,", 1)),
            code: 65,
            needles: &["demo_0.csv:3:1", "column 't'", "'abc' is not a number"],
        },
        Case {
            name: "csv NaN",
            how: Demo("wipe/demo_3.csv", |t| replace_cell(t, 5, 2, "NaN")),
            code: 65,
            needles: &["demo_3.csv:5:", "column 'y'", "value NaN is not finite"],
        },
        Case {
            name: "csv inf",
            how: Demo("reach/demo_0.csv", |t| replace_cell(t, 10, 5, "inf")),
            code: 65,
            needles: &["demo_0.csv:10:", "column 'shoulder'", "not finite"],
        },
        Case {
            name: "csv non-increasing t",
            how: Demo("reach/demo_3.csv", |t| t.replacen("\n0.04,", "\n0.01,", 1)),
            code: 65,
            needles: &["demo_3.csv:4:1", "does not increase"],
        },
        Case {
            name: "csv fewer samples than components",
            how: AllDemos("reach", |t| {
                t.lines().take(2).map(|l| format!("{l}\n")).collect()
            }),
            code: 65,
            needles: &[
                "task 'reach'",
                "4 samples is fewer than the 6 components",
                "use fewer components",
            ],
        },
        Case {
            name: "csv identical demonstrations",
            how: AllDemos("reach", |t| t.to_owned()),
            code: 65,
            needles: &["task 'reach'", "not positive definite", "reg_covar"],
        },
        Case {
            name: "csv empty file",
            how: Demo("wipe/demo_1.csv", |_| String::new()),
            code: 65,
            needles: &["demo_1.csv", "empty"],
        },
        Case {
            name: "urdf not xml",
            how: Urdf(|_| "this is not XML".into()),
            code: 65,
            needles: &["arm5.urdf", "malformed URDF"],
        },
        Case {
            name: "urdf missing link",
            how: Urdf(|u| u.replace(r#"<link name="l3"/>"#, "")),
            code: 65,
            needles: &["arm5.urdf", "'l3' is not defined"],
        },
        Case {
            name: "urdf base and tip not connected",
            how: Schedule(
                r#""base": "base", "tip": "tool""#,
                r#""base": "l4", "tip": "l2""#,
            ),
            code: 65,
            needles: &["arm5.urdf", "no path from base 'l4' down to tip 'l2'"],
        },
        Case {
            name: "urdf floating joint on the path",
            how: Urdf(|u| {
                u.replace(
                    r#"<joint name="elbow" type="revolute">"#,
                    r#"<joint name="elbow" type="floating">"#,
                )
            }),
            code: 65,
            needles: &["arm5.urdf", "'elbow'", "floating"],
        },
        Case {
            name: "urdf duplicated names",
            how: Urdf(|u| {
                u.replace(
                    r#"<link name="l5"/>"#,
                    r#"<link name="l5"/><link name="l5"/>"#,
                )
            }),
            code: 65,
            needles: &["arm5.urdf", "'l5' appears twice"],
        },
        Case {
            name: "urdf NaN in an origin",
            how: Urdf(|u| {
                u.replace(
                    r#"<origin xyz="0 0 0.3" rpy="0 0 0"/>"#,
                    r#"<origin xyz="0 NaN 0.3" rpy="0 0 0"/>"#,
                )
            }),
            code: 65,
            needles: &["arm5.urdf", "joint 'elbow'", "<origin xyz>", "not finite"],
        },
        Case {
            name: "urdf 1e400 in an origin",
            how: Urdf(|u| {
                u.replace(
                    r#"<origin xyz="0 0 0.05" rpy="0 0 0"/>"#,
                    r#"<origin xyz="0 0 0.05" rpy="0 1e400 0"/>"#,
                )
            }),
            code: 65,
            needles: &["arm5.urdf", "joint 'shoulder'", "<origin rpy>", "inf"],
        },
        Case {
            name: "urdf revolute joint without limit",
            how: Urdf(|u| {
                u.replace(
                    r#"<limit lower="-2.6" upper="2.6" effort="10" velocity="10"/>"#,
                    "",
                )
            }),
            code: 65,
            needles: &[
                "arm5.urdf",
                "line 22: joint 'elbow' is revolute but has no <limit",
                "continuous",
            ],
        },
        Case {
            name: "urdf lower above upper",
            how: Urdf(|u| {
                u.replace(
                    r#"<limit lower="-2.6" upper="2.6""#,
                    r#"<limit lower="2.6" upper="-2.6""#,
                )
            }),
            code: 65,
            needles: &["arm5.urdf", "joint 'elbow'", "lower > upper"],
        },
        Case {
            name: "urdf unexpanded xacro",
            how: Urdf(|u| {
                u.replace(
                    r#"<origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="0 0 1"/>"#,
                    r#"<origin xyz="${d1} 0 0.15" rpy="0 0 0"/><axis xyz="0 0 1"/>"#,
                )
            }),
            code: 65,
            needles: &[
                "arm5.urdf",
                "line 29: <origin> of joint 'forearm_roll'",
                "xyz=\"${d1}",
                "xacro",
            ],
        },
        Case {
            name: "urdf mimic joint on the chain",
            how: Urdf(|u| {
                u.replace(r#"<axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10" velocity="10"/>
  </joint>
  <joint name="tool_fixed""#, r#"<axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10" velocity="10"/><mimic joint="shoulder" multiplier="1"/>
  </joint>
  <joint name="tool_fixed""#)
            }),
            code: 65,
            needles: &["arm5.urdf", "joint 'wrist'", "mimics joint 'shoulder'"],
        },
        Case {
            name: "output folder not writable",
            how: Out(|dir| dir.join("schedule.json").join("out")),
            code: 1,
            needles: &["cannot create the output folder"],
        },
    ]
}

/// Replaces cell `col` (0-based) of line `line` (1-based).
fn replace_cell(text: &str, line: usize, col: usize, value: &str) -> String {
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            if i + 1 == line {
                let mut cells: Vec<&str> = l.split(',').collect();
                cells[col] = value;
                cells.join(",") + "\n"
            } else {
                format!("{l}\n")
            }
        })
        .collect()
}

#[test]
fn every_malformed_input_gets_a_clear_message_an_exit_code_and_no_output() {
    let cases = cases();
    assert!(cases.len() >= 29);
    let mut failures = Vec::new();
    for case in &cases {
        let dir = common::temp_dir("bad");
        let schedule = common::two_task_problem(&dir, OPTIMIZER);
        let mut out = dir.join("out");
        match &case.how {
            Break::Schedule(from, to) => {
                let text = std::fs::read_to_string(&schedule).unwrap();
                assert!(
                    text.contains(from),
                    "{}: the fixture lacks {from}",
                    case.name
                );
                std::fs::write(&schedule, text.replacen(from, to, 1)).unwrap();
            }
            Break::Demo(rel, f) => {
                let p = dir.join("demos").join(rel);
                let text = std::fs::read_to_string(&p).unwrap();
                std::fs::write(&p, f(&text)).unwrap();
            }
            Break::AllDemos(task, f) => {
                let first =
                    std::fs::read_to_string(dir.join(format!("demos/{task}/demo_0.csv"))).unwrap();
                for m in 0..4 {
                    std::fs::write(dir.join(format!("demos/{task}/demo_{m}.csv")), f(&first))
                        .unwrap();
                }
                let text = std::fs::read_to_string(&schedule).unwrap();
                if case.name.contains("identical") {
                    std::fs::write(
                        &schedule,
                        text.replace(
                            r#""gmm": {"components": 4}"#,
                            r#""gmm": {"components": 4, "reg_covar": 0}"#,
                        ),
                    )
                    .unwrap();
                } else if case.name.contains("fewer") {
                    std::fs::write(
                        &schedule,
                        text.replace(r#""gmm": {"components": 4}"#, r#""gmm": {"components": 6}"#),
                    )
                    .unwrap();
                }
            }
            Break::Urdf(f) => {
                let p = dir.join("arm5.urdf");
                let text = std::fs::read_to_string(&p).unwrap();
                std::fs::write(&p, f(&text)).unwrap();
            }
            Break::Out(f) => out = f(&dir),
        }
        let o = Command::new(env!("CARGO_BIN_EXE_taskseq"))
            .args([
                "plan",
                "--schedule",
                schedule.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        let mut problems = Vec::new();
        if err.contains("panicked") {
            problems.push("panicked".to_owned());
        }
        if o.status.code() != Some(case.code) {
            problems.push(format!(
                "exit code {:?}, expected {}",
                o.status.code(),
                case.code
            ));
        }
        if !err.contains("error: ") {
            problems.push("no 'error:' line".into());
        }
        for n in case.needles {
            if !err.contains(n) {
                problems.push(format!("message lacks '{n}'"));
            }
        }
        if !o.stdout.is_empty() {
            problems.push("stdout not empty".into());
        }
        if out.exists() {
            problems.push("output folder created".into());
        }
        let leftovers: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp-") || n.contains(".old-"))
            .collect();
        if !leftovers.is_empty() {
            problems.push(format!("left behind: {leftovers:?}"));
        }
        if !problems.is_empty() {
            failures.push(format!(
                "{}: {} (stderr: {})",
                case.name,
                problems.join("; "),
                err.trim()
            ));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
