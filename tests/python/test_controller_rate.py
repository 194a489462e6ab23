"""The plan at a controller's rate (`PlanResult.resample`, `taskseq export --rate`, docs/METHOD.md
10) on Panda plans, checked by peers: a port of libfranka's `limitRate` (what a Franka accepts at
1 kHz), scipy's natural `CubicSpline` (the plan between its samples), Pinocchio (the hand's path)
and the output's own finite differences."""

import json
import subprocess

import numpy as np
import pinocchio as pin
import pytest
from scipy.interpolate import CubicSpline

import taskseq
from conftest import panda_urdf, taskseq_bin
from libfranka import A, DT, J, LOWER, UPPER, V, assert_within_limits, franka_stream
from test_hard_limits import write_problem

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
NAMES = [f"panda_joint{i}" for i in range(1, 8)]


def panda_schedule(folder, fast):
    """A Panda plan under libfranka's limits: a gentle 5 s reach, or (fast) one whose reference
    asks for more acceleration than the limits allow, so the hard-limited plan saturates."""
    span = UPPER - LOWER
    direction = np.cos(np.arange(7) * 1.3)

    def path(t):
        if fast:
            s = np.sin(2 * np.pi * t / 1.2)
        else:
            s = np.sin(np.pi * t / 5.0) ** 2
        return READY[None, :] + (0.12 if fast else 0.08) * span[None, :] * s[:, None] * direction[None, :]

    robot = {
        "velocity_limits": dict(zip(NAMES, V.tolist())),
        "acceleration_limits": dict(zip(NAMES, A.tolist())),
        "jerk_limits": dict(zip(NAMES, J.tolist())),
        "allow_fk_mismatch": True,
    }
    return write_problem(folder, "reach", panda_urdf(), "panda_link0", "panda_link8", path,
                         3.0 if fast else 5.0, robot_extra=robot)


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    out = {}
    for fast in (False, True):
        folder = tmp_path_factory.mktemp("fast" if fast else "gentle")
        out[fast] = (taskseq.plan(panda_schedule(folder, fast)), folder)
    return out


@pytest.mark.parametrize("fast", [False, True])
@pytest.mark.parametrize("speed", [1.0, 0.25])
def test_a_franka_accepts_the_1khz_output_unchanged(plans, fast, speed):
    plan, _ = plans[fast]
    t, q, qd, qdd = plan.resample(rate=1000.0, speed=speed, start=READY + 0.3 * np.cos(np.arange(7)))
    assert t[1] - t[0] == pytest.approx(DT, abs=1e-15)
    executed = franka_stream(q)
    assert np.max(np.abs(executed - q)) <= 1e-9
    assert_within_limits(q)


def test_the_differences_of_the_positions_are_the_velocities_and_accelerations(plans):
    plan, _ = plans[True]
    out = plan.resample(rate=1000.0)
    padded = np.vstack([out.q[:1], out.q, out.q[-1:]])
    qd = (padded[2:] - padded[:-2]) / (2 * DT)
    qdd = (padded[2:] - 2 * padded[1:-1] + padded[:-2]) / DT**2
    assert np.all(np.abs(qd - out.qd) <= 1e-6 * V)
    assert np.all(np.abs(qdd - out.qdd) <= 1e-6 * A)
    # The output starts at rest at the start and ends at rest at the plan's last posture.
    for k in (0, -1):
        assert np.all(out.qd[k] == 0) and np.all(out.qdd[k] == 0)
    assert np.array_equal(out.q[0], plan.q[0])
    assert np.max(np.abs(out.q[-1] - plan.q[-1])) <= 1e-12


@pytest.mark.parametrize("speed", [1.0, 0.25])
def test_between_the_samples_the_plan_is_scipys_natural_cubic_spline(plans, speed):
    plan, _ = plans[False]
    start = READY - 0.2
    out = plan.resample(rate=1000.0, speed=speed, start=start)
    assert out.stretches == []
    spline = CubicSpline(plan.t, plan.q, bc_type="natural")
    inside = (out.t >= out.plan_start) & (out.t <= out.plan_end)
    phase = (out.t[inside] - out.plan_start) * speed
    assert np.max(np.abs(out.q[inside] - spline(phase))) <= 1e-12
    # The approach starts at rest at `start` and meets the plan's state: position, velocity and
    # acceleration (the spline's, times the speed) agree on both sides of the join.
    assert np.array_equal(out.q[0], start) and np.array_equal(out.q[1], start)
    k = int(round(out.plan_start / DT))
    assert np.max(np.abs(out.q[k] - plan.q[0])) <= 1e-12
    # Central differences straddle the join, where the jerk may jump by up to 2 J: they agree
    # with the spline's velocity to J dt^2 / 3 and its acceleration to J dt / 3.
    for order, tol in ((1, J * DT**2 / 3), (2, J * DT / 3)):
        fd = out.qd[k] if order == 1 else out.qdd[k]
        exact = spline(0.0, order) * speed**order
        assert np.all(np.abs(fd - exact) <= tol), (order, fd, exact)
    # Durations: the plan's at the speed asked, plus the approach and the stop.
    duration = plan.t[-1] - plan.t[0]
    assert out.plan_end - out.plan_start == pytest.approx(duration / speed, abs=1e-9)
    assert out.plan_duration_nominal == pytest.approx(duration / speed, abs=1e-12)
    assert out.t[-1] == pytest.approx(out.approach_duration + DT + duration / speed + out.stop_duration, abs=1e-9)


def hand(q):
    model = pin.buildModelFromUrdf(str(panda_urdf()))
    data = model.createData()
    frame = model.getFrameId("panda_link8")
    out = np.empty((len(q), 3))
    for n, row in enumerate(q):
        full = np.zeros(model.nq)
        full[:7] = row
        pin.framesForwardKinematics(model, data, full)
        out[n] = data.oMf[frame].translation
    return out


@pytest.mark.parametrize("speed", [1.0, 0.25])
def test_the_hand_follows_the_plans_path_at_the_same_phase(plans, speed):
    plan, _ = plans[False]
    out = plan.resample(rate=1000.0, speed=speed)
    inside = (out.t >= out.plan_start) & (out.t <= out.plan_end)
    phase = (out.t[inside] - out.plan_start) * speed
    # The plan's hand path (FK of its samples) interpolated at the same phase.
    plan_hand = hand(plan.q)
    expected = np.column_stack([np.interp(phase, plan.t, plan_hand[:, i]) for i in range(3)])
    assert np.max(np.linalg.norm(hand(out.q[inside][::5]) - expected[::5], axis=1)) <= 1e-4


def test_a_plan_too_fast_for_the_limits_is_stretched_not_broken(plans):
    plan, _ = plans[True]
    out = plan.resample(rate=1000.0)
    assert out.stretches, "the fast plan saturates its acceleration: its spline needs stretches"
    for s in out.stretches:
        assert 0 < s["factor"] < 1 and s["limit"] in ("velocity", "acceleration", "jerk")
        assert s["joint"] in NAMES and out.plan_start <= s["start"] < s["end"] <= out.plan_end + 1e-9
    duration = plan.t[-1] - plan.t[0]
    assert out.stretch_duration > 0
    assert out.plan_end - out.plan_start == pytest.approx(duration + out.stretch_duration, abs=1e-9)
    assert_within_limits(out.q)
    # The path is kept: every hand position of the output lies on the plan's hand path.
    plan_hand = hand(plan.q)
    dense = hand(CubicSpline(plan.t, plan.q, bc_type="natural")(np.linspace(0, duration, 30001)))
    inside = (out.t >= out.plan_start) & (out.t <= out.plan_end)
    got = hand(out.q[inside][::7])
    nearest = np.min(np.linalg.norm(got[:, None, :] - dense[None, ::3, :], axis=2), axis=1)
    assert np.max(nearest) <= 1e-4
    # (the dense spline passes through the plan's samples)
    assert np.max(np.linalg.norm(plan_hand - dense[::100], axis=1)) <= 1e-9


@pytest.mark.parametrize("offset", [0.05, 0.5, 1.5])
def test_starts_away_from_the_plan_keep_every_limit(plans, offset):
    plan, _ = plans[False]
    signs = np.where(np.arange(7) % 2 == 0, 1.0, -1.0)
    start = plan.q[0] + offset * signs
    # A joint that would leave its range goes the other way.
    start = np.where((start > UPPER) | (start < LOWER), plan.q[0] - offset * signs, start)
    assert np.all((start >= LOWER) & (start <= UPPER))
    out = plan.resample(rate=1000.0, start=dict(zip(NAMES, start)))
    assert np.array_equal(out.q[0], start)
    assert_within_limits(out.q)
    assert np.max(np.abs(franka_stream(out.q) - out.q)) <= 1e-9
    assert out.approach_duration > 0


def test_a_start_outside_the_limits_is_an_error_naming_the_joint(plans):
    plan, _ = plans[False]
    start = dict(zip(NAMES, plan.q[0]))
    start["panda_joint4"] = 0.2
    with pytest.raises(ValueError, match=r"start\.panda_joint4: 0\.2 is outside the joint's limits \[-3\.0718, -0\.0698\]"):
        plan.resample(start=start)


@pytest.mark.parametrize("kwargs, message", [
    ({"rate": 0}, r"rate: must be a finite number > 0, got 0"),
    ({"rate": -5.0}, r"rate: must be a finite number > 0, got -5\.0"),
    ({"rate": float("nan")}, r"rate: must be a finite number > 0, got nan"),
    ({"rate": float("inf")}, r"rate: must be a finite number > 0, got inf"),
    ({"rate": True}, r"rate: expected a number, got bool"),
    ({"rate": "1000"}, r"rate: expected a number, got str"),
    ({"speed": 0.0}, r"speed: must be in \(0, 1\] or \"max\", got 0\.0"),
    ({"speed": 1.5}, r"speed: must be in \(0, 1\] or \"max\", got 1\.5"),
    ({"speed": float("nan")}, r"speed: must be in \(0, 1\] or \"max\", got nan"),
    ({"speed": "fastest"}, r"speed: expected a number or \"max\", got str"),
    ({"start": {"panda_joint1": 0.0}}, r"start: no position for joint 'panda_joint2'"),
    ({"start": {**{n: 0.0 for n in NAMES}, "elbow": 1.0}}, r"start: unknown joint 'elbow'"),
    ({"start": [0.0] * 6}, r"start: expected an array of shape \(7\), got shape \(6,\)"),
    ({"start": {**{n: -0.5 for n in NAMES}, "panda_joint3": float("nan")}}, r"start\['panda_joint3'\]: value nan"),
])
def test_bad_arguments_are_value_errors_naming_them(plans, kwargs, message):
    plan, _ = plans[False]
    with pytest.raises(ValueError, match=message):
        plan.resample(**kwargs)


def test_a_plan_without_acceleration_limits_cannot_be_resampled(tmp_path):
    schedule = json.loads(panda_schedule(tmp_path, False).read_text())
    del schedule["robot"]["acceleration_limits"]
    (tmp_path / "schedule.json").write_text(json.dumps(schedule))
    plan = taskseq.plan(tmp_path / "schedule.json")
    with pytest.raises(taskseq.TaskseqError, match=r"robot\.acceleration_limits\.panda_joint1: a controller-rate trajectory needs a finite limit > 0"):
        plan.resample()


@pytest.mark.parametrize("value, field", [(0.0, "robot.jerk_limits"), ({"panda_joint2": -1.0}, "robot.jerk_limits.panda_joint2")])
def test_a_jerk_limit_of_zero_or_less_is_refused_at_load(tmp_path, value, field):
    schedule = json.loads(panda_schedule(tmp_path, False).read_text())
    schedule["robot"]["jerk_limits"] = value
    (tmp_path / "schedule.json").write_text(json.dumps(schedule))
    with pytest.raises(ValueError, match=field.replace(".", r"\.") + r": must be finite and > 0"):
        taskseq.plan(tmp_path / "schedule.json")


def test_export_at_the_controller_rate_matches_the_python_resampling(plans, tmp_path):
    plan, folder = plans[True]
    mcap = tmp_path / "plan.mcap"
    plan.write_mcap(mcap)
    start = READY + 0.1
    (tmp_path / "start.json").write_text(json.dumps(dict(zip(NAMES, start.tolist()))))
    out = tmp_path / "traj.csv"
    run = subprocess.run([str(taskseq_bin()), "export", str(mcap), "--out", str(out), "--rate", "1000", "--speed", "0.5",
                          "--start-joints", str(tmp_path / "start.json")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["t"] + NAMES + [f"{n}_vel" for n in NAMES] + [f"{n}_acc" for n in NAMES]
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    ref = plan.resample(rate=1000.0, speed=0.5, start=start)
    assert table.shape == (len(ref.t), 22)
    assert np.max(np.abs(table[:, 1:8] - ref.q)) <= 1e-9
    assert np.max(np.abs(table[:, 8:15] - ref.qd)) <= 1e-5
    assert np.max(np.abs(table[:, 0] - ref.t)) <= 1e-9
    if ref.stretches:
        assert "to keep joint" in run.stderr
    # YAML: a JointTrajectory whose points carry velocities and accelerations.
    yaml_out = tmp_path / "traj.json"
    subprocess.run([str(taskseq_bin()), "export", str(mcap), "--out", str(yaml_out), "--rate", "500"], check=True)
    msg = json.loads(yaml_out.read_text())
    assert len(msg["points"][0]["accelerations"]) == 7
    assert msg["points"][1]["time_from_start"] == {"sec": 0, "nanosec": 2_000_000}
    # Without the new flags the export is today's: the plan's samples, no rate columns.
    plain = tmp_path / "plain.csv"
    subprocess.run([str(taskseq_bin()), "export", str(mcap), "--out", str(plain)], check=True)
    assert plain.read_text().splitlines()[0] == ",".join(["t"] + NAMES)
    assert len(plain.read_text().splitlines()) == len(plan.t) + 1


@pytest.mark.parametrize("flags, message", [
    (["--rate", "0"], "--rate 0: must be a finite number of Hz > 0"),
    (["--rate", "NaN"], "--rate NaN: must be a finite number of Hz > 0"),
    (["--rate", "inf"], "--rate inf: must be a finite number of Hz > 0"),
    (["--speed", "0"], "--speed 0: must be a number in (0, 1]"),
    (["--speed", "-0.5"], "--speed -0.5: must be a number in (0, 1]"),
    (["--rate", "-1000"], "--rate -1000: must be a finite number of Hz > 0"),
    (["--rate", "50000"], "--rate 50000: above 20000 Hz"),
    (["--speed", "1.5"], "--speed 1.5: must be a number in (0, 1]"),
    (["--speed", "fast"], "--speed fast: must be a number in (0, 1]"),
    (["--start-joints", '{"panda_joint1": 0.0}'], "--start-joints: no position for joint panda_joint2"),
    (["--start-joints", '{"elbow": 0.0}'], "--start-joints: unknown joint elbow"),
    (["--start-joints", '{"panda_joint1": "a"}'], "--start-joints: joint panda_joint1: expected a finite number"),
    (["--start-joints", "missing.json"], "--start-joints missing.json: neither a JSON object nor a readable file"),
    (["--start-joints", json.dumps({**{n: -0.5 for n in NAMES}, "panda_joint6": 4.0})],
     "--start-joints: joint panda_joint6: 4 is outside the joint's limits [-0.0175, 3.7525]"),
])
def test_bad_export_flags_name_the_flag_and_write_nothing(plans, tmp_path, flags, message):
    plan, _ = plans[False]
    mcap = tmp_path / "plan.mcap"
    plan.write_mcap(mcap)
    out = tmp_path / "traj.csv"
    run = subprocess.run([str(taskseq_bin()), "export", str(mcap), "--out", str(out), *flags], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2, run.stderr  # usage, as clap
    assert message in run.stderr, run.stderr
    assert not out.exists()


def ruckig_duration(current, target, current_v=None, current_a=None, target_v=None):
    """The time-optimal, synchronized duration (whole periods) of the official Ruckig from
    (`current`, `current_v`, `current_a`) to (`target`, `target_v`, 0) under libfranka's limits,
    the velocity less A²/J (docs/METHOD.md 10); omitted velocities and accelerations are 0."""
    from ruckig import DurationDiscretization, InputParameter, Ruckig, Trajectory

    zero = np.zeros(7)
    otg, inp, traj = Ruckig(7, DT), InputParameter(7), Trajectory(7)
    inp.current_position = list(current)
    inp.current_velocity = list(zero if current_v is None else current_v)
    inp.current_acceleration = list(zero if current_a is None else current_a)
    inp.target_position = list(target)
    inp.target_velocity = list(zero if target_v is None else target_v)
    inp.max_velocity = list(V - A**2 / J)
    inp.max_acceleration = list(A)
    inp.max_jerk = list(J)
    inp.duration_discretization = DurationDiscretization.Discrete
    otg.calculate(inp, traj)
    return traj.duration


@pytest.mark.parametrize("offset", [0.05, 0.5, 1.5])
@pytest.mark.parametrize("speed", [1.0, 0.25])
def test_the_approach_and_the_stop_take_as_long_as_ruckig_says(plans, offset, speed):
    plan, _ = plans[False]
    start = np.clip(plan.q[0] + offset * np.where(np.arange(7) % 2 == 0, 1.0, -1.0), LOWER, UPPER)
    out = plan.resample(rate=1000.0, speed=speed, start=start)
    assert out.stretches == []
    spline = CubicSpline(plan.t, plan.q, bc_type="natural")
    approach = ruckig_duration(start, plan.q[0], target_v=spline(0.0, 1) * speed)
    assert out.approach_duration == pytest.approx(approach, abs=1e-9)
    # The stop: Ruckig from the plan's last state (velocity Q' s, acceleration Q'' s²) to rest there.
    end = plan.t[-1]
    stop = ruckig_duration(plan.q[-1], plan.q[-1], current_v=spline(end, 1) * speed,
                           current_a=spline(end, 2) * speed**2)
    assert stop > 0
    # The output's stop: from plan_end (on the grid here: the plan lasts a whole number of
    # periods at these speeds) to the last sample, less the period at rest after it.
    assert out.stop_duration - DT == pytest.approx(stop, abs=1e-9)


def toppra_duration(plan):
    """TOPP-RA's time-optimal duration along the plan's path (scipy's natural spline through its
    samples, the knots as grid), rest to rest, under libfranka's velocity and acceleration
    limits (TOPP-RA knows no jerk)."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    ta.setup_logging("WARNING")
    path = ta.SplineInterpolator(plan.t, plan.q, bc_type="natural")
    velocity = constraint.JointVelocityConstraint(np.vstack([-V, V]).T)
    acceleration = constraint.JointAccelerationConstraint(np.vstack([-A, A]).T)
    instance = algo.TOPPRA([velocity, acceleration], path, gridpoints=plan.t, parametrizer="ParametrizeConstAccel")
    return instance.compute_trajectory(0.0, 0.0).duration


@pytest.mark.parametrize("fast", [False, True])
def test_speed_max_is_within_5_percent_of_toppra_and_a_franka_accepts_it(plans, fast):
    plan, _ = plans[fast]
    out = plan.resample(rate=1000.0, speed="max", start=READY)
    ours = out.plan_end - out.plan_start
    peer = toppra_duration(plan)
    assert ours <= 1.05 * peer, (ours, peer)
    # Jerk-limited, so it cannot beat the jerk-free optimum by more than the discretization.
    assert ours >= 0.98 * peer, (ours, peer)
    assert out.plan_duration_nominal == pytest.approx(ours, abs=1e-9)
    assert out.stretches == [] and out.stretch_duration == pytest.approx(0.0, abs=1e-9)
    assert_within_limits(out.q)
    assert np.max(np.abs(franka_stream(out.q) - out.q)) <= 1e-9
    # A path retime: rest at both ends of the plan, the hand on the plan's path.
    k0, k1 = int(round(out.plan_start / DT)), int(round(out.plan_end / DT))
    assert np.max(np.abs(out.q[k0] - plan.q[0])) <= 1e-12 and np.max(np.abs(out.q[k1] - plan.q[-1])) <= 1e-12
    dense = hand(CubicSpline(plan.t, plan.q, bc_type="natural")(np.linspace(0, plan.t[-1], 10001)))
    got = hand(out.q[k0:k1:11])
    assert np.max(np.min(np.linalg.norm(got[:, None, :] - dense[None, :, :], axis=2), axis=1)) <= 2e-4


def test_plan_rate_writes_the_controller_csv_and_a_joint_trajectory_consistent_with_it(plans, tmp_path):
    from rosbags.highlevel import AnyReader

    plan, folder = plans[False]
    out = tmp_path / "out"
    run = subprocess.run([str(taskseq_bin()), "-q", "plan", "--schedule", str(folder / "schedule.json"), "--out", str(out),
                          "--rate", "1000"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert (out / "trajectory.csv").exists()
    table = np.loadtxt(out / "trajectory_1000hz.csv", delimiter=",", skiprows=1)
    header = (out / "trajectory_1000hz.csv").read_text().splitlines()[0].split(",")
    assert header == ["t"] + NAMES + [f"{n}_vel" for n in NAMES] + [f"{n}_acc" for n in NAMES]
    # The same plan (the CLI's is bit-identical to the Python one) at 1 kHz from its first posture.
    ref = plan.resample(rate=1000.0)
    assert table.shape == (len(ref.t), 22)
    assert np.max(np.abs(table[:, 1:8] - ref.q)) <= 1e-12
    with AnyReader([out / "plan.mcap"]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/joint_trajectory")
        traj = reader.deserialize(next(reader.messages(connections=[conn]))[2], conn.msgtype)
    v = np.array([p.velocities for p in traj.points])
    a = np.array([p.accelerations for p in traj.points])
    spline = CubicSpline(plan.t, plan.q, bc_type="natural")
    assert np.max(np.abs(v - spline(plan.t, 1))) <= 1e-9
    assert np.max(np.abs(a - spline(plan.t, 2))) <= 1e-6
    # Consistent with the 1 kHz output: at the plan's sample times it passes through the same
    # positions, and its differences give the same velocities and accelerations (to the central
    # differences' error, J dt^2 / 3 and J dt / 3).
    k = np.round((ref.plan_start + plan.t) / DT).astype(int)
    assert np.max(np.abs(ref.q[k] - np.array([p.positions for p in traj.points]))) <= 1e-12
    assert np.all(np.abs(ref.qd[k[1:-1]] - v[1:-1]) <= J * DT**2 / 3)
    assert np.all(np.abs(ref.qdd[k[1:-1]] - a[1:-1]) <= J * DT / 3)


@pytest.mark.parametrize("flags, schedule_edit, message", [
    (["--rate", "0"], None, "--rate 0: must be a finite number of Hz > 0"),
    (["--rate", "-1"], None, "--rate -1: must be a finite number of Hz > 0"),
    (["--rate", "1000"], "no_acceleration", "--rate needs the joints' acceleration limits"),
])
def test_plan_rate_refuses_bad_input_before_planning(tmp_path, flags, schedule_edit, message):
    schedule = panda_schedule(tmp_path, False)
    if schedule_edit:
        cfg = json.loads(schedule.read_text())
        del cfg["robot"]["acceleration_limits"]
        schedule.write_text(json.dumps(cfg))
    out = tmp_path / "out"
    run = subprocess.run([str(taskseq_bin()), "-q", "plan", "--schedule", str(schedule), "--out", str(out), *flags],
                         capture_output=True, text=True)
    assert run.returncode == 2, run.stderr
    assert message in run.stderr
    assert not out.exists()


def with_controller_rate(folder, rate):
    """The gentle plan's schedule with `time.controller_rate = rate`, beside it."""
    cfg = json.loads((folder / "schedule.json").read_text())
    cfg["time"]["controller_rate"] = rate
    schedule = folder / f"schedule_{rate}hz.json"
    schedule.write_text(json.dumps(cfg))
    return schedule


def test_a_schedule_s_controller_rate_writes_what_the_rate_flag_writes(plans, tmp_path):
    _, folder = plans[False]
    schedule = with_controller_rate(folder, 1000)
    outputs = {}
    for name, path, flags in [("flag", folder / "schedule.json", ["--rate", "1000"]), ("schedule", schedule, []),
                              ("override", schedule, ["--rate", "500"])]:
        out = tmp_path / name
        run = subprocess.run([str(taskseq_bin()), "-q", "plan", "--schedule", str(path), "--out", str(out), *flags],
                             capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        outputs[name] = out
    assert (outputs["schedule"] / "trajectory_1000hz.csv").read_bytes() == \
        (outputs["flag"] / "trajectory_1000hz.csv").read_bytes()
    # --rate overrides the schedule's rate: one controller file, at the flag's rate.
    assert sorted(p.name for p in outputs["override"].glob("trajectory_*hz.csv")) == ["trajectory_500hz.csv"]


@pytest.mark.parametrize("rate, drop_acceleration, message", [
    (0, False, "time.controller_rate: must be a number of Hz in (0, 20000], got 0"),
    (-5, False, "time.controller_rate: must be a number of Hz in (0, 20000], got -5"),
    (1e6, False, "time.controller_rate: must be a number of Hz in (0, 20000], got 1000000"),
    (1000, True, "time.controller_rate: needs the joints' acceleration limits"),
])
def test_a_bad_controller_rate_is_refused_naming_the_field(tmp_path, rate, drop_acceleration, message):
    schedule = panda_schedule(tmp_path, False)
    cfg = json.loads(schedule.read_text())
    cfg["time"]["controller_rate"] = rate
    if drop_acceleration:
        del cfg["robot"]["acceleration_limits"]
    schedule.write_text(json.dumps(cfg))
    out = tmp_path / "out"
    run = subprocess.run([str(taskseq_bin()), "-q", "plan", "--schedule", str(schedule), "--out", str(out)],
                         capture_output=True, text=True)
    assert run.returncode == 65, run.stderr  # a data error: the schedule's, like every other field's
    assert message in run.stderr, run.stderr
    assert not out.exists()
    with pytest.raises(taskseq.TaskseqError, match=r"time\.controller_rate"):
        taskseq.plan(schedule)


def test_a_sweep_s_full_outputs_follow_the_schedule_s_controller_rate(plans, tmp_path):
    _, folder = plans[False]
    schedule = with_controller_rate(folder, 500)
    (tmp_path / "grid.json").write_text(json.dumps({"optimizer.seed": [0, 1]}))
    out = tmp_path / "sweep"
    run = subprocess.run([str(taskseq_bin()), "-q", "sweep", "--schedule", str(schedule), "--grid",
                          str(tmp_path / "grid.json"), "--out", str(out), "--jobs", "2", "--full-outputs"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    variants = sorted((out / "variants").iterdir())
    assert len(variants) == 2
    for v in variants:
        table = np.loadtxt(v / "trajectory_500hz.csv", delimiter=",", skiprows=1)
        assert np.allclose(np.diff(table[:, 0]), 2e-3, rtol=0, atol=1e-12)
