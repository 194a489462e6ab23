"""The pose model (R x R^3 x S^3, docs/METHOD.md 7) against an independent numpy/scipy implementation
(pose_reference.py), against the position-only GaussianMixture, and its sign invariance."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation as R

import taskseq
import pose_reference as ref


def turning_demos(n_demos=3, n=150, spread=1.0, seed=0):
    """Hand positions along a curve and an orientation turning about a tilted axis, with noise."""
    rng = np.random.default_rng(seed)
    ts, ps, qs = [], [], []
    base = R.from_rotvec([0.4, -0.3, 1.2])
    for _ in range(n_demos):
        t = np.linspace(0, 2, n)
        p = np.c_[0.2 * t, 0.05 * np.sin(2 * t), 0.3 - 0.02 * t**2] + 0.002 * rng.standard_normal((n, 3))
        rv = spread * np.c_[0.3 * t, -0.2 * t**2, 0.6 * np.sin(t)] + 0.01 * spread * rng.standard_normal((n, 3))
        q = (R.from_rotvec(rv) * base).as_quat()
        ts.append(t)
        ps.append(p)
        qs.append(q)
    return np.concatenate(ts), np.concatenate(ps), np.concatenate(qs)


def flip_rows(q, seed=1):
    rng = np.random.default_rng(seed)
    s = np.where(rng.random(len(q)) < 0.4, -1.0, 1.0)
    return q * s[:, None]


def quat_close(a, b):
    """Distance between orientations that ignores the sign."""
    return np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))


def test_em_matches_the_numpy_reference_to_1e_9():
    t, p, q = turning_demos()
    q = flip_rows(q)
    pm = taskseq.PoseMixture(5, init_params="time").fit(t, p, q)
    r = ref.fit_em(t, p, q, 5)
    assert pm.n_iter_ == r["n_iter"] and pm.n_iter_ > 2
    np.testing.assert_allclose(pm.weights_, r["weights"], atol=1e-9)
    np.testing.assert_allclose(pm.means_t_, r["means_t"], atol=1e-9)
    np.testing.assert_allclose(pm.means_p_, r["means_p"], atol=1e-9)
    np.testing.assert_allclose(pm.means_q_, r["means_q"], atol=1e-9)
    np.testing.assert_allclose(pm.covariances_, r["covariances"], atol=1e-9, rtol=1e-7)
    assert abs(pm.lower_bound_ - r["lower_bound"]) < 1e-9
    assert (pm.means_q_[:, 3] >= 0).all()
    # The lower bound of every iteration: the reference stopped after k iterations ends at the k-th.
    assert len(pm.lower_bounds_) == pm.n_iter_ and pm.lower_bounds_[-1] == pm.lower_bound_
    for k in range(1, pm.n_iter_ + 1):
        assert abs(pm.lower_bounds_[k - 1] - ref.fit_em(t, p, q, 5, max_iter=k)["lower_bound"]) < 1e-9, k


def test_gmr_matches_the_numpy_reference_to_1e_9():
    t, p, q = turning_demos()
    pm = taskseq.PoseMixture(5, init_params="time").fit(t, p, q)
    tq = np.linspace(-0.2, 2.2, 57)
    pos, quat, cov = pm.regress(tq)
    rp, rq, rc = ref.gmr(pm.weights_, pm.means_t_, pm.means_p_, pm.means_q_, pm.covariances_, tq)
    np.testing.assert_allclose(pos, rp, atol=1e-9)
    np.testing.assert_allclose(quat, rq, atol=1e-9)
    np.testing.assert_allclose(cov, rc, atol=1e-9, rtol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    assert (np.linalg.eigvalsh(cov) > 0).all()


def test_product_matches_the_numpy_reference_and_returns_one_active_task_exactly():
    rng = np.random.default_rng(3)
    k, t = 3, 20
    pos = rng.normal(size=(k, t, 3)) * 0.1
    quat = R.from_rotvec(rng.normal(size=(k * t, 3)) * 0.6).as_quat().reshape(k, t, 4)
    a = rng.normal(size=(k, t, 6, 6)) * 0.1
    cov = a @ np.swapaxes(a, -1, -2) + 0.01 * np.eye(6)
    w = rng.random((k, t))
    w[:, :5] = 0
    w[1, :5] = 1.0  # one active task at the first five steps
    w /= w.sum(axis=0)
    bp, bq, bc, iters = taskseq.pose_product(pos, quat, cov, w)
    for n in range(t):
        rp, rq, rc, _ = ref.product(pos[:, n], quat[:, n], cov[:, n], w[:, n])
        np.testing.assert_allclose(bp[n], rp, atol=1e-9)
        assert quat_close(bq[n], rq) < 1e-9
        np.testing.assert_allclose(bc[n], rc, atol=1e-9, rtol=1e-9)
    np.testing.assert_array_equal(bp[:5], pos[1, :5])
    assert (quat_close(bq[:5], quat[1, :5]) == 0).all()
    np.testing.assert_array_equal(bc[:5], cov[1, :5])
    assert iters.max() < 30 and (iters[:5] == 0).all()


def test_sign_flips_change_neither_the_model_nor_the_regression():
    t, p, q = turning_demos()
    a = taskseq.PoseMixture(4, init_params="kmeans", random_state=2).fit(t, p, q)
    b = taskseq.PoseMixture(4, init_params="kmeans", random_state=2).fit(t, p, flip_rows(q, 7))
    assert a.n_iter_ == b.n_iter_
    for name in ("weights_", "means_t_", "means_p_", "means_q_", "covariances_"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-9, err_msg=name)
    tq = np.linspace(0, 2, 31)
    for x, y in zip(a.regress(tq), b.regress(tq)):
        np.testing.assert_allclose(x, y, atol=1e-9)


def test_constant_orientation_gives_the_position_only_model():
    t, p, _ = turning_demos()
    q = np.tile(R.from_rotvec([0.3, 0.2, -0.1]).as_quat(), (len(t), 1))
    q = flip_rows(q)
    pm = taskseq.PoseMixture(4, init_params="time").fit(t, p, q)
    gm = taskseq.GaussianMixture(4, init_params="time").fit(np.c_[t, p])
    assert pm.n_iter_ == gm.n_iter_
    np.testing.assert_allclose(pm.weights_, gm.weights_, atol=1e-9)
    np.testing.assert_allclose(np.c_[pm.means_t_, pm.means_p_], gm.means_, atol=1e-9)
    np.testing.assert_allclose(pm.covariances_[:, :4, :4], gm.covariances_, atol=1e-9)
    tq = np.linspace(0, 2, 41)
    pos, quat, cov = pm.regress(tq)
    gmean, gcov = gm.regress(tq, cov_jitter=0.0)
    np.testing.assert_allclose(pos, gmean, atol=1e-9)
    np.testing.assert_allclose(cov[:, :3, :3], gcov, atol=1e-9)
    assert quat_close(quat, q[0]).max() < 1e-9


def test_small_spreads_agree_to_first_order_with_euclidean_gmr_on_rotation_vectors():
    errors = []
    for spread in (0.05, 0.025):
        t, p, q = turning_demos(spread=spread)
        base = R.from_rotvec([0.4, -0.3, 1.2])
        rv = (R.from_quat(q) * base.inv()).as_rotvec()
        pm = taskseq.PoseMixture(4, init_params="time").fit(t, p, q)
        gm = taskseq.GaussianMixture(4, init_params="time").fit(np.c_[t, p, rv])
        tq = np.linspace(0, 2, 21)
        _, quat, _ = pm.regress(tq)
        mean, _ = gm.regress(tq, cov_jitter=0.0)
        euclid = (R.from_rotvec(mean[:, 3:]) * base).as_quat()
        errors.append(np.linalg.norm((R.from_quat(quat) * R.from_quat(euclid).inv()).as_rotvec(), axis=1).max())
    # The difference is second order in the spread: halving the spread divides it by about 4.
    assert errors[0] < 0.05 * 0.05, errors
    assert errors[1] < errors[0] / 2.5, errors


def test_bad_quaternions_name_the_row_and_value():
    t, p, q = turning_demos(n_demos=1, n=20)
    q[7] *= 1.01
    with pytest.raises(taskseq.TaskseqError, match=r"row 7: .*norm 1.01"):
        taskseq.PoseMixture(2).fit(t, p, q)
    with pytest.raises(ValueError, match=r"quaternions"):
        taskseq.PoseMixture(2).fit(t, p, q[:, :3])
    with pytest.raises(ValueError, match="not fitted"):
        taskseq.PoseMixture(2).regress([0.0])


def test_from_params_round_trips_a_fitted_model():
    t, p, q = turning_demos(n_demos=1)
    a = taskseq.PoseMixture(3, init_params="time").fit(t, p, q)
    b = taskseq.PoseMixture.from_params(a.weights_, a.means_t_, a.means_p_, a.means_q_, a.covariances_)
    np.testing.assert_array_equal(a.score_samples(t, p, q), b.score_samples(t, p, q))
    proba = b.predict_proba(t, p, q)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, atol=1e-12)


# ---- Demonstrations with orientation in a schedule ----

def add_quaternions(folder, task, flip=False):
    """Adds qx, qy, qz, qw columns: the FK orientation of the test arm's tip (scipy's conversion of
    taskseq's rotation matrices), sign-flipped on every third row if `flip`."""
    from conftest import ROOT
    robot = taskseq.Robot.from_urdf(ROOT / "tests" / "fixtures" / "arm5.urdf", "base", "tool")
    for f in sorted((folder / "demos" / task).glob("*.csv")):
        lines = f.read_text().splitlines()
        data = np.loadtxt(f, delimiter=",", skiprows=1)
        _, rot, _ = robot.fk_jacobian_batch(data[:, 4:])
        quats = R.from_matrix(rot).as_quat()
        out = [lines[0] + ",qx,qy,qz,qw"]
        for i, line in enumerate(lines[1:]):
            q = quats[i] * (-1 if flip and i % 3 == 1 else 1)
            out.append(line + "," + ",".join(repr(float(v)) for v in q))
        f.write_text("\n".join(out) + "\n")


def test_position_space_plans_quaternion_demonstrations_exactly_like_position_ones(tmp_path):
    from conftest import write_two_task_problem
    a = tmp_path / "a"
    b = tmp_path / "b"
    a.mkdir()
    b.mkdir()
    plans = []
    for folder, quats in ((a, False), (b, True)):
        schedule = write_two_task_problem(folder, '{"method": "pi2", "updates": 2, "rollouts": 3, "repetitions": 1}')
        if quats:
            add_quaternions(folder, "reach", flip=True)
            add_quaternions(folder, "wipe")
            cfg = json.loads(schedule.read_text())
            # The 5-joint arm cannot hold a 6-D pose.
            with pytest.raises(taskseq.TaskseqError, match=r"robot\.joints.*pose tasks.*has 5 active joints; a pose task needs at least 6.*\"space\": \"position\""):
                taskseq.plan(schedule)
            # A plan's tasks track one space.
            cfg["tasks"][1]["space"] = "position"
            schedule.write_text(json.dumps(cfg))
            with pytest.raises(taskseq.TaskseqError, match=r"tasks\[1\]\.space.*task 'wipe' is a position task but task 'reach' is a pose task"):
                taskseq.plan(schedule)
            for t in cfg["tasks"]:
                t["space"] = "position"
            schedule.write_text(json.dumps(cfg))
        plans.append(taskseq.plan(schedule, seed=3))
    np.testing.assert_array_equal(plans[0].q, plans[1].q)
    np.testing.assert_array_equal(plans[0].x_ref, plans[1].x_ref)


def test_bad_quaternion_demonstrations_name_the_file_line_and_value(tmp_path):
    from conftest import write_two_task_problem
    schedule = write_two_task_problem(tmp_path, '{"method": "pi2", "updates": 1, "rollouts": 2, "repetitions": 1}')
    add_quaternions(tmp_path, "wipe")
    # One file without quaternions among files with them.
    demo0 = tmp_path / "demos" / "wipe" / "demo_0.csv"
    text = demo0.read_text()
    lines = text.splitlines()
    demo0.write_text("\n".join(",".join(l.split(",")[:-4]) for l in lines) + "\n")
    with pytest.raises(taskseq.TaskseqError, match=r"tasks\[1\]\.space: task 'wipe': .*demo_1.csv has quaternion columns .* but .*demo_0.csv has none"):
        taskseq.plan(schedule)
    # A quaternion that is not unit.
    demo0.write_text(text.replace(lines[5], ",".join(lines[5].split(",")[:-1] + ["1.5"])))
    with pytest.raises(taskseq.TaskseqError, match=r"demo_0.csv:6:.*, 1.5\) has norm 1.7.*\|norm - 1\| <= 0.001"):
        taskseq.plan(schedule)
