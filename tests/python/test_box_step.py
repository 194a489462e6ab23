"""The IK step under a box on dq (docs/METHOD.md 9) against established solvers on the same
problems: the largest task scale against HiGHS (scipy's linprog), the step itself against
qpsolvers (DAQP, quadprog, Clarabel). Jacobians of the iCub (10 joints), the Panda (7) and a UR5
(6) at random postures, position (3 rows) and pose (6 rows) tasks, random unconstrained steps and
boxes that cut them on some joints."""

import pathlib
import sysconfig
import warnings

import numpy as np
import pytest
import qpsolvers
from scipy.optimize import linprog

from taskseq import _taskseq
from taskseq import Robot
from conftest import ICUB_URDF, panda_urdf

ERD = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"


def robots():
    return {
        "icub": Robot.from_urdf(ICUB_URDF, "root_link", "r_hand"),
        "panda": Robot.from_urdf(panda_urdf(), "panda_link0", "panda_link8"),
        "ur5": Robot.from_urdf(ERD / "ur_description" / "urdf" / "ur5_robot.urdf", "base_link", "tool0"),
    }


def largest_scale(e, y, lo, hi):
    """max s in [0, 1] with E dq = y0 + s (y - y0) for some dq in the box, by HiGHS; y0 is the
    task motion of the box's point nearest to 0 (0 itself when the box contains it)."""
    r, d = e.shape
    y0 = e @ np.clip(0.0, lo, hi)
    lp = linprog(np.r_[np.zeros(d), -1.0], A_eq=np.c_[e, -(y - y0)], b_eq=y0,
                 bounds=list(zip(lo, hi)) + [(0.0, 1.0)], method="highs", options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert lp.status == 0, lp.message
    return lp.x[-1]


def problems(rng, per_robot):
    """(robot name, E, y, c, lo, hi): y = E c, a box that cuts c on some joints and contains 0."""
    for name, robot in robots().items():
        lower, upper = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
        for k in range(per_robot):
            q = rng.uniform(lower, upper)
            # Position (3 rows) and pose (6) tasks, and now and then 1 or 2 rows.
            rows = {0: 6, 1: 3, 2: 6, 3: 3, 4: 6, 5: 3, 6: 1, 7: 2}[k % 8]
            e = robot.jacobian(q, full=True)[:rows].copy()
            if k % 13 == 6 and rows < e.shape[1]:  # Two joints that move the task alike (E keeps full row rank).
                e[:, 1] = e[:, 0]
            d = e.shape[1]
            c = rng.normal(scale=0.02, size=d)
            width = np.abs(c) * rng.uniform(0.2, 4.0, size=d) + 1e-4 * rng.random(size=d)
            lo, hi = -width * rng.uniform(0.5, 1.5, size=d), width
            flip = rng.random(size=d) < 0.5
            lo[flip], hi[flip] = -hi[flip], -lo[flip]
            if k % 7 == 3:  # Joints at rest on a limit (the box's side is 0), one pinned at 0.
                on_limit = rng.random(size=d) < 0.3
                lo[on_limit & (c < 0)] = 0.0
                hi[on_limit & (c > 0)] = 0.0
                lo[d - 1] = hi[d - 1] = 0.0
            if k % 5 == 4:  # A box without 0: joints that cannot stop within the step.
                moving = rng.random(size=d) < 0.3
                offset = np.where(moving, rng.choice([-1.0, 1.0], size=d) * (hi - lo) * 1.2, 0.0)
                lo, hi = lo + offset, hi + offset
            yield name, e, e @ c, c, lo, hi


#: Tight tolerances: the defaults let DAQP leave a box by 3e-7 and Clarabel stop at 1e-8.
SETTINGS = {"clarabel": {"tol_gap_abs": 1e-13, "tol_gap_rel": 1e-13, "tol_feas": 1e-12},
            "daqp": {"primal_tol": 1e-12}, "quadprog": {}}


def reference_step(e, target, c, lo, hi, solvers):
    """The first of `solvers` that solves min |dq - c|² s.t. E dq = target, lo <= dq <= hi."""
    for solver in solvers:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = qpsolvers.solve_qp(np.eye(len(c)), -c, A=e, b=target, lb=lo, ub=hi, solver=solver,
                                     **SETTINGS[solver])
        # A peer's point outside the box (beyond rounding) does not count as its solution.
        if ref is not None and np.all(ref >= lo - 1e-12) and np.all(ref <= hi + 1e-12):
            return ref
    return None


def check(e, y, c, lo, hi, solvers, where):
    """Ours against the references on one problem; returns (scale, saturated, solved by a peer)."""
    dq, scale, saturated = _taskseq.box_step(e, y.tolist(), c.tolist(), lo.tolist(), hi.tolist())
    # Never outside the box, not even by rounding.
    assert np.all(dq >= lo) and np.all(dq <= hi), where
    s_ref = largest_scale(e, y, lo, hi)
    assert abs(scale - s_ref) <= 1e-9, (where, scale, s_ref)
    y0 = e @ np.clip(0.0, lo, hi)
    target = y0 + scale * (y - y0)
    assert np.linalg.norm(e @ dq - target) <= 1e-9, where
    # At a scale below 1 the feasible set is thin: an interior-point method is the robust peer.
    ref = reference_step(e, target, c, lo, hi, solvers if scale == 1.0 else ["clarabel"] + solvers)
    if ref is None:
        return scale, saturated, False
    assert np.linalg.norm(e @ ref - target) <= 1e-9, where
    ours, theirs = np.sum((dq - c) ** 2), np.sum((ref - c) ** 2)
    assert abs(ours - theirs) <= 1e-9 and abs(ours - theirs) <= 1e-12 + 1e-8 * theirs, (where, ours, theirs)
    assert np.max(np.abs(dq - ref)) <= 1e-6, (where, dq - ref)
    return scale, saturated, True


@pytest.mark.parametrize("solver", ["daqp", "quadprog", "clarabel"])
def test_the_step_is_the_optimum_each_peer_finds(solver):
    rng = np.random.default_rng(34)
    outcomes = [check(*p[1:], [solver], f"{p[0]}, problem {n}") for n, p in enumerate(problems(rng, 40))]
    scaled = sum(s < 1.0 for s, _, _ in outcomes)
    saturated = sum(k > 0 for _, k, _ in outcomes)
    solved = sum(ok for _, _, ok in outcomes)
    # The battery exercises all three cases: inactive boxes, saturation at full scale, scaling.
    assert len(outcomes) == 120 and 0 < scaled < saturated < 120 and solved >= 118, (scaled, saturated, solved)


def test_a_thousand_steps_on_three_arms():
    rng = np.random.default_rng(7)
    outcomes = [check(*p[1:], ["daqp", "quadprog"], f"{p[0]}, problem {n}") for n, p in enumerate(problems(rng, 340))]
    scaled = sum(s < 1.0 for s, _, _ in outcomes)
    inactive = sum(k == 0 for _, k, _ in outcomes)
    solved = sum(ok for _, _, ok in outcomes)
    assert len(outcomes) == 1020 and inactive > 50 and 100 < scaled < 900 and solved >= 1010, (inactive, scaled, solved)


def test_refusals_name_the_shapes_and_the_box():
    e = np.eye(2)
    with pytest.raises(ValueError, match=r"e is \(2, 2\)"):
        _taskseq.box_step(e, [0.0], [0.0, 0.0], [-1, -1], [1, 1])
    with pytest.raises(ValueError, match=r"joint 1 has an empty box \[0.5, 0.25\]"):
        _taskseq.box_step(e, [0.0, 0.0], [0.0, 0.0], [-1, 0.5], [1, 0.25])
