"""The IK step under a box on dq (docs/METHOD.md 9): taskseq's `box_step` against pink + DAQP.

Same problems for both, on the iCub right arm (root_link -> r_hand, 10 joints) and the Panda
(panda_link0 -> panda_link8, 7 joints; fingers locked at 0): random postures inside the joint
limits (a third of them with a joint just short of a limit), a target 2-5 mm away from the hand, a
null-space preference towards mid-range, dt = 10 ms. taskseq is given the 3 x d positional Jacobian
E = J in the base frame, the unconstrained null-space step c = J+ r + P_N v dt, the task motion
y = E c and the box lo <= dq <= hi, and solves the prioritized step (largest task scale s*, then
the dq closest to c with E dq = s* y). pink is given the same robot (pinocchio's reduced model,
joints outside the chain locked at 0), a FrameTask on the tip at the same target (position cost 1,
orientation cost 0), a PostureTask whose target is q + c (so that its preference is the same c)
and its own ConfigurationLimit (gain 1) + VelocityLimit with the same velocity limits; its QP
(pink.build_ik) is checked to hold the same box. It solves the *weighted* problem
min |J_pink dq - e|^2 + w^2 |dq - c|^2 in the box, so the task is not kept exactly when the box
cuts and, when the task is infeasible, pink fits it in least squares instead of scaling it. Its task
is also linearized its own way (the log-map error of the tip's pose and its Jacobian
-Jlog6 J_local), which differs from J dq = r at second order (|r| times the hand's rotation): the
line "pink, no limits" measures that gap alone, on the same tasks with the limits dropped.

Three problem sets per robot, differing in the velocity limit (per joint, the same for every
posture of a set, as a robot's): the `p`-quantile of |c_i| / dt over the set's postures, so that
the box cuts c on about 1 - p of the joints; with p = 0.9 the task is mostly still feasible
(s* = 1), with p = 0.25 it mostly has to be scaled down.

Times are per step (one Python call each): `box_step` on the prepared arrays against
`pink.solve_ik(configuration, tasks, dt, solver="daqp")` on a prepared Configuration (its FK and
Jacobians already computed, as in a control loop), and against the QP alone (qpsolvers -> DAQP on
pink's built problem); and "solver in Rust": the same problems through `box_steps`, which runs
them all, 200 times, in one call (every solve cold), i.e. the step as a taskseq rollout or executor
runs it, without a Python call per step, against pink's per-step call as a pink user makes it.
Accuracy against the same y and box: the task residual |J dq - y|, the part
of J dq off the line of y (the "bend"), the largest box excess max(lo - dq, dq - hi, 0), and
|dq - c|.

    python benches/peers/hard_step_vs_pink.py
"""

import pathlib
import sysconfig
import warnings

import numpy as np
import pink
import pinocchio as pin
import qpsolvers
from pink.limits import ConfigurationLimit, VelocityLimit
from pink.tasks import FrameTask, PostureTask

import taskseq
from taskseq import _taskseq
from common import ICUB, median_time, report

DT = 0.01  # s
POSTURES = 50
#: pink's examples weigh a posture regularization at 1e-3 [cost]/[rad] against 1 [cost]/[m].
POSTURE_COST = 1e-3


def panda_urdf() -> pathlib.Path:
    """The Franka Panda URDF of example-robot-data (as tests/python/conftest.py finds it)."""
    base = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data"
    return base / "robots" / "panda_description" / "urdf" / "panda.urdf"


class Arm:
    """One chain in both libraries: taskseq's Robot and pinocchio's reduced model of the same joints."""

    def __init__(self, name, urdf, base, tip):
        self.name, self.base, self.tip = name, base, tip
        self.robot = taskseq.Robot.from_urdf(urdf, base, tip)
        full = pin.buildModelFromUrdf(str(urdf))
        keep = {full.getJointId(j) for j in self.robot.joint_names}
        locked = [j for j in range(1, full.njoints) if j not in keep]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        self.data = self.model.createData()
        assert self.model.nq == self.model.nv == self.robot.dof, (self.model.nq, self.robot.dof)
        # taskseq's joint order in pinocchio's vector (both are the chain's order here, but check).
        self.idx = np.array([self.model.joints[self.model.getJointId(j)].idx_q for j in self.robot.joint_names])
        assert sorted(self.idx) == list(range(self.robot.dof))
        assert np.allclose(self.model.lowerPositionLimit[self.idx], self.robot.lower)
        assert np.allclose(self.model.upperPositionLimit[self.idx], self.robot.upper)
        self.fid, self.bid = self.model.getFrameId(tip), self.model.getFrameId(base)

    def to_pin(self, v):
        out = np.empty(self.robot.dof)
        out[self.idx] = v
        return out

    def from_pin(self, v):
        return np.asarray(v)[self.idx]

    def check_kinematics(self, q):
        """taskseq's J (3 x d, base frame, at the tip's origin) and FK equal pinocchio's."""
        qp = self.to_pin(q)
        pin.computeJointJacobians(self.model, self.data, qp)
        pin.updateFramePlacements(self.model, self.data)
        r_wb = self.data.oMf[self.bid].rotation
        j_world = pin.getFrameJacobian(self.model, self.data, self.fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        j_pin = (r_wb.T @ j_world)[:, self.idx]
        x_pin = self.data.oMf[self.bid].actInv(self.data.oMf[self.fid]).translation
        x, _ = self.robot.fk(q)
        assert np.allclose(self.robot.jacobian(q), j_pin, atol=1e-10), self.name
        assert np.allclose(x, x_pin, atol=1e-10), self.name


def postures(arm, rng):
    """Random postures inside the limits; every third one has a joint 0-10 mrad short of a limit."""
    lo, hi = arm.robot.lower, arm.robot.upper
    Q = rng.uniform(lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo), (POSTURES, arm.robot.dof))
    for k in range(0, POSTURES, 3):
        i = rng.integers(arm.robot.dof)
        gap = rng.uniform(0.0, 0.01)
        Q[k, i] = hi[i] - gap if rng.random() < 0.5 else lo[i] + gap
    return Q


def steps(arm, Q, rng):
    """Per posture: E = J, target offset r, c = J+ r + P_N v dt, y = E c."""
    mid = 0.5 * (arm.robot.lower + arm.robot.upper)
    out = []
    for q in Q:
        arm.check_kinematics(q)
        e = arm.robot.jacobian(q)
        u = rng.normal(size=3)
        r = u / np.linalg.norm(u) * rng.uniform(0.002, 0.005)
        jp = e.T @ np.linalg.inv(e @ e.T)
        v = mid - q  # rad/s: towards mid-range
        c = jp @ r + (np.eye(len(q)) - jp @ e) @ v * DT
        out.append({"q": q, "e": e, "r": r, "c": c, "y": e @ c})
    return out


def boxes(arm, problems, quantile):
    """Velocity limits (rad/s per joint) from the quantile of |c_i| / dt, and each step's box."""
    vmax = np.quantile(np.abs([p["c"] for p in problems]), quantile, axis=0) / DT
    for p in problems:
        p["lo"] = np.maximum(arm.robot.lower - p["q"], -vmax * DT)
        p["hi"] = np.minimum(arm.robot.upper - p["q"], vmax * DT)
    return vmax


def pink_setup(arm, problems, vmax):
    """A Configuration and the two tasks per problem, and pink's limits of the set."""
    limits = [ConfigurationLimit(arm.model, config_limit_gain=1.0), VelocityLimit(arm.model, arm.to_pin(vmax))]
    cases = []
    for p in problems:
        conf = pink.Configuration(arm.model, arm.data, arm.to_pin(p["q"]))
        frame = FrameTask(arm.tip, position_cost=1.0, orientation_cost=0.0)
        target = conf.get_transform_frame_to_world(arm.tip)
        target.translation = target.translation + conf.get_transform_frame_to_world(arm.base).rotation @ p["r"]
        frame.set_target(target)
        posture = PostureTask(cost=POSTURE_COST)
        posture.set_target(pin.integrate(arm.model, conf.q, arm.to_pin(p["c"])))
        tasks = [frame, posture]
        # pink's QP holds our box: G = [I; -I; I; -I] (configuration, then velocity limit).
        qp = pink.build_ik(conf, tasks, DT, limits=limits)
        d = arm.robot.dof
        assert np.array_equal(np.abs(qp.G).sum(axis=1), np.ones(4 * d))
        hi_pink = np.minimum(qp.h[:d], qp.h[2 * d:3 * d])
        lo_pink = np.maximum(-qp.h[d:2 * d], -qp.h[3 * d:])
        assert np.allclose(arm.from_pin(hi_pink), p["hi"], atol=1e-14, rtol=0)
        assert np.allclose(arm.from_pin(lo_pink), p["lo"], atol=1e-14, rtol=0)
        cases.append((conf, tasks, qp))
    return limits, cases


def accuracy(problems, dqs):
    """Per step: |J dq - y|, the part of J dq off the line of y, box excess, |dq - c|."""
    rows = []
    for p, dq in zip(problems, dqs):
        m, y = p["e"] @ dq, p["y"]
        bend = m - (m @ y) / (y @ y) * y
        excess = max(np.max(p["lo"] - dq), np.max(dq - p["hi"]), 0.0)
        rows.append((np.linalg.norm(m - y), np.linalg.norm(bend), excess, np.linalg.norm(dq - p["c"])))
    return np.array(rows)


def run_set(arm, problems, quantile):
    vmax = boxes(arm, problems, quantile)
    limits, cases = pink_setup(arm, problems, vmax)

    ours_out = [_taskseq.box_step(p["e"], p["y"], p["c"], p["lo"], p["hi"]) for p in problems]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pink_dq = [arm.from_pin(pink.solve_ik(conf, tasks, DT, solver="daqp", limits=limits) * DT)
                   for conf, tasks, _ in cases]
        pink_free = [arm.from_pin(pink.solve_ik(conf, tasks, DT, solver="daqp", limits=[]) * DT)
                     for conf, tasks, _ in cases]

    def ours():
        for p in problems:
            _taskseq.box_step(p["e"], p["y"], p["c"], p["lo"], p["hi"])

    # The same solves without one Python call per step: the problems stacked, every solve cold.
    stacked = [np.array([p[k] for p in problems]) for k in ("e", "y", "c", "lo", "hi")]
    repeat = 200
    batch_dq, _, _ = _taskseq.box_steps(*stacked, 1)
    assert all(np.array_equal(a, b) for a, b in zip(batch_dq, [dq for dq, _, _ in ours_out]))

    def ours_batch():
        _taskseq.box_steps(*stacked, repeat)

    def peer():
        for conf, tasks, _ in cases:
            pink.solve_ik(conf, tasks, DT, solver="daqp", limits=limits)

    def peer_qp():
        for _, _, qp in cases:
            qpsolvers.solve_problem(qp, solver="daqp")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_ours = median_time(ours) / len(problems)
        t_batch = median_time(ours_batch) / (len(problems) * repeat)
        t_pink = median_time(peer) / len(problems)
        t_qp = median_time(peer_qp) / len(problems)

    scale = np.array([s for _, s, _ in ours_out])
    saturated = np.array([k for _, _, k in ours_out])
    cut = np.mean([np.any((p["c"] < p["lo"]) | (p["c"] > p["hi"])) for p in problems])
    print(f"\n{arm.name}, d = {arm.robot.dof}, velocity limit at the {quantile:.2f}-quantile of |c_i|/dt "
          f"({vmax.min():.2f}-{vmax.max():.2f} rad/s): box cuts c in {cut:.0%} of {len(problems)} steps, "
          f"{np.mean(saturated > 0):.0%} saturated, {np.mean(scale < 1):.0%} with s* < 1 (median s* {np.median(scale):.3f})")
    report("  per step: box_step vs pink.solve_ik", t_ours, t_pink, "pink")
    report("  per step: box_step vs its QP alone (DAQP)", t_ours, t_qp, "daqp ")
    report("  per step, solver in Rust: vs pink.solve_ik", t_batch, t_pink, "pink")
    report("  per step, solver in Rust: vs DAQP's QP", t_batch, t_qp, "daqp ")
    a_ours = accuracy(problems, [dq for dq, _, _ in ours_out])
    a_pink = accuracy(problems, pink_dq)
    print(f"  {'':<15} {'|J dq - y| median':>18} {'max':>9} {'bend max':>9} {'box excess max':>15} {'|dq - c| median':>16}")
    a_free = accuracy(problems, pink_free)
    for name, a in (("taskseq", a_ours), ("pink", a_pink), ("pink, no limits", a_free)):
        print(f"  {name:<15} {np.median(a[:, 0]):18.2e} {a[:, 0].max():9.2e} {a[:, 1].max():9.2e} "
              f"{a[:, 2].max():15.2e} {np.median(a[:, 3]):16.2e}")
    gap = np.array([np.max(np.abs(a - b)) for (a, _, _), b in zip(ours_out, pink_dq)])
    print(f"  max |dq_pink - dq_taskseq| per step: median {np.median(gap):.2e}, max {gap.max():.2e} rad; "
          f"at s* = 1: max {gap[scale == 1].max() if np.any(scale == 1) else float('nan'):.2e}")


def main():
    print(f"pink {pink.__version__}, solver daqp via qpsolvers {qpsolvers.__version__}, "
          f"pinocchio {pin.__version__}; posture cost {POSTURE_COST:g} against position cost 1; dt = {DT} s")
    arms = [Arm("iCub right arm", ICUB / "model.urdf", "root_link", "r_hand")]
    if panda_urdf().exists():
        arms.append(Arm("Panda", panda_urdf(), "panda_link0", "panda_link8"))
    else:
        print(f"(Panda skipped: example-robot-data not found at {panda_urdf()})")
    rng = np.random.default_rng(34)
    for arm in arms:
        problems = steps(arm, postures(arm, rng), rng)
        for quantile in (0.9, 0.5, 0.25):
            run_set(arm, problems, quantile)


if __name__ == "__main__":
    main()
