"""docs/schedule.md's field-by-field reference is the schedule parser's own definitions
(scripts/schedule_reference.py renders it from plan/schedule/mod.rs) and covers every field the
shipped schedules use."""

import json
import subprocess
import sys

import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "scripts"))
import schedule_reference  # noqa: E402

SCHEDULES = sorted((ROOT / "assets").glob("*/*.json"))


def test_the_page_is_what_the_generator_writes():
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "schedule_reference.py"), "--check"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def documented():
    text = schedule_reference.reference(schedule_reference.SOURCE.read_text())
    return {line.split("`")[1] for line in text.splitlines() if line.startswith("| `")}


#: Objects whose keys the user chooses (task, joint names): their children are not fields.
USER_KEYS = {"activation.keyframes.", "robot.velocity_limits.", "robot.acceleration_limits.", "robot.jerk_limits.",
             "robot.locked.", "ik.initial."}


def paths(value, prefix=""):
    """The reference's names of every field in a schedule (`tasks[].gmm.components`, ...)."""
    if isinstance(value, dict) and prefix not in USER_KEYS:
        for key, v in value.items():
            if prefix == "tasks[].frames_at_plan.":  # keyed by frame name
                yield from paths(v, f"{prefix}<frame>.")
                continue
            yield f"{prefix}{key}"
            yield from paths(v, f"{prefix}{key}.")
    elif isinstance(value, list) and prefix in ("tasks.", "tasks[].via."):
        for item in value:
            yield from paths(item, prefix[:-1] + "[].")


@pytest.mark.parametrize("schedule", SCHEDULES, ids=[f"{p.parent.name}/{p.name}" for p in SCHEDULES])
def test_every_field_of_a_shipped_schedule_is_in_the_reference(schedule):
    used = set(paths(json.loads(schedule.read_text())))
    assert used, schedule
    assert used <= documented(), sorted(used - documented())


def test_the_reference_names_required_fields_and_defaults():
    text = schedule_reference.reference(schedule_reference.SOURCE.read_text())
    rows = {line.split("`")[1]: line for line in text.splitlines() if line.startswith("| `")}
    for required in ("robot", "time", "tasks", "activation", "robot.urdf", "time.dt", "tasks[].name", "tasks[].demos",
                     "activation.keyframes"):
        assert "| yes |" in rows[required], required
    assert "| yes |" not in rows["ik.joint_limits"] and "(default 0.05)" in rows["ik.limit_margin"]
    # Constants are written out, not named.
    assert "at least 1e-6" in rows["tasks[].via[].std"] and "MIN_VIA_STD" not in text
    assert len(rows) >= 70
