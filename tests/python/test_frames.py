"""Task-parameterized tasks (object frames) and via-points (#19, docs/METHOD.md 8).

Peers: an independent numpy TP-GMM written from the equations (tp_reference.py), scikit-learn's
GaussianMixture for the one-frame case, and scipy's Rotation for the frame maps.
"""

import csv
import json
import pathlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sklearn.mixture import GaussianMixture as SkGaussianMixture

import taskseq
import tp_reference

ROOT = pathlib.Path(__file__).resolve().parents[2]
ICUB = ROOT / "assets" / "icub"
SCHEDULE = ICUB / "reach_and_place.json"
FRAMES = ["object", "target"]
GRASP = (3.5, 4.0)  # the demonstrations hold the hand on the object over this window


def load(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    col = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    t = col("t")
    X = np.stack([col("x"), col("y"), col("z")], axis=1)
    frames = {f: np.stack([col(f"{f}.x"), col(f"{f}.y"), col(f"{f}.z")], axis=1) for f in FRAMES}
    return t, X, frames


DEMOS = [load(p) for p in sorted((ICUB / "demos" / "reach_and_place").glob("*.csv"))]
HELD_OUT = [load(p) for p in sorted((ICUB / "demos" / "reach_and_place_heldout").glob("*.csv"))]


def stack(demos):
    t = np.concatenate([d[0] for d in demos])
    X = np.concatenate([d[1] for d in demos])
    frames = {"base": ([0.0, 0.0, 0.0], None)}
    frames.update({f: (np.concatenate([d[2][f] for d in demos]), None) for f in FRAMES})
    return t, X, frames


def plan_frames(demo):
    """A demonstration's (constant) frame poses, as reproduce() takes them."""
    return {"base": [0.0, 0.0, 0.0], **{f: demo[2][f][0] for f in FRAMES}}


def icub_schedule(name="reach_and_place.json"):
    cfg = json.loads((ICUB / name).read_text())
    cfg["robot"]["urdf"] = str(ICUB / "model.urdf")
    for t in cfg["tasks"]:
        t["demos"] = [str(ICUB / d) for d in t["demos"]]
    return cfg


def test_em_and_reproduction_match_an_independent_numpy_tp_gmm():
    t, X, frames = stack(DEMOS)
    tp = taskseq.TaskParameterizedGMM(6, init_params="time", reg_covar=1e-6).fit(t, X, frames)
    pos = np.stack([np.broadcast_to(np.asarray(p, float), X.shape) for p, _ in frames.values()])
    quats = np.broadcast_to([0.0, 0.0, 0.0, 1.0], pos.shape[:2] + (4,))
    w, m, c, n_iter, lb = tp_reference.fit(t, X, pos, quats, 6, reg=1e-6)
    assert tp.n_iter_ == n_iter and tp.converged_
    assert abs(tp.lower_bound_ - lb) < 1e-9
    assert len(tp.lower_bounds_) == n_iter and tp.lower_bounds_[-1] == tp.lower_bound_
    for k in (1, n_iter // 2, n_iter - 1):
        lb_k = tp_reference.fit(t, X, pos, quats, 6, reg=1e-6, max_iter=k)[4]
        assert abs(tp.lower_bounds_[k - 1] - lb_k) < 1e-9, k
    np.testing.assert_allclose(tp.weights_, w, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tp.means_, m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tp.covariances_, c, rtol=0, atol=1e-9)
    # Reproduction for a new, rotated object frame and a moved target.
    q_obj = Rotation.from_euler("z", 0.4).as_quat()
    new = {"base": [0, 0, 0], "object": {"position": [-0.27, 0.1, 0.05], "orientation": q_obj},
           "target": [-0.21, 0.24, 0.05]}
    gm = tp.reproduce(new)
    ref_m, ref_c = tp_reference.reproduce(
        m, c, np.array([[0, 0, 0], [-0.27, 0.1, 0.05], [-0.21, 0.24, 0.05]], float),
        np.array([[0, 0, 0, 1], q_obj, [0, 0, 0, 1]], float))
    np.testing.assert_allclose(gm.means_, ref_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(gm.covariances_, ref_c, rtol=0, atol=1e-9)


def test_one_frame_equal_to_the_base_frame_is_the_plain_gmm():
    t, X, _ = stack(DEMOS)
    tp = taskseq.TaskParameterizedGMM(5, init_params="time").fit(t, X, {"base": ([0, 0, 0], None)})
    gm = tp.reproduce({"base": [0, 0, 0]})
    data = np.column_stack([t, X])
    plain = taskseq.GaussianMixture(5, init_params="time").fit(data)
    # scikit-learn from the same start as a third opinion.
    sk = SkGaussianMixture(5, covariance_type="full", weights_init=plain_init_weights(data, 5),
                           means_init=plain_init_means(data, 5), precisions_init=plain_init_precisions(data, 5)).fit(data)
    for other in (plain, sk):
        np.testing.assert_allclose(gm.weights_, other.weights_, rtol=0, atol=1e-9)
        np.testing.assert_allclose(gm.means_, other.means_, rtol=0, atol=1e-9)
        np.testing.assert_allclose(gm.covariances_, other.covariances_, rtol=0, atol=1e-9)


def _time_bins(data, h):
    t = data[:, 0]
    b = np.minimum(np.floor((t - t.min()) / (t.max() - t.min()) * h).astype(int), h - 1)
    return [data[b == k] for k in range(h)]


def plain_init_weights(data, h):
    return np.array([len(x) for x in _time_bins(data, h)], float) / len(data)


def plain_init_means(data, h):
    return np.stack([x.mean(axis=0) for x in _time_bins(data, h)])


def plain_init_precisions(data, h):
    return np.stack([np.linalg.inv(np.cov(x.T, bias=True) + 1e-6 * np.eye(data.shape[1])) for x in _time_bins(data, h)])


def test_the_plan_with_only_the_base_frame_equals_the_plain_plan():
    cfg = icub_schedule("pick_and_clean.json")
    cfg["optimizer"] = {"method": "lbfgs", "max_evaluations": 20, "repetitions": 1}
    plain = taskseq.plan(cfg, threads=1)
    cfg["tasks"][0]["frames"] = ["base"]
    framed = taskseq.plan(cfg, threads=1)
    np.testing.assert_allclose(framed.x_ref, plain.x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(framed.q, plain.q, rtol=0, atol=1e-9)
    assert abs(framed.cost_final - plain.cost_final) < 1e-9 * abs(plain.cost_final)


def test_moving_every_frame_rigidly_moves_the_reproduction():
    t, X, frames = stack(DEMOS)
    tp = taskseq.TaskParameterizedGMM(6, init_params="time").fit(t, X, frames)
    new = {"base": np.zeros(3), "object": np.array([-0.27, 0.1, 0.05]), "target": np.array([-0.21, 0.24, 0.05])}
    R = Rotation.from_rotvec([0.3, -0.2, 0.8])
    c = np.array([0.05, -0.1, 0.2])
    moved = {k: {"position": R.apply(p) + c, "orientation": R.as_quat()} for k, p in new.items()}
    times = np.linspace(0, 8, 161)
    m0, S0 = tp.reproduce(new).regress(times)
    m1, S1 = tp.reproduce(moved).regress(times)
    np.testing.assert_allclose(m1, R.apply(m0) + c, rtol=0, atol=1e-9)
    A = R.as_matrix()
    np.testing.assert_allclose(S1, A @ S0 @ A.T, rtol=0, atol=1e-9)


def mean_distance(gm, demo):
    mean, _ = gm.regress(demo[0])
    return float(np.mean(np.linalg.norm(mean - demo[1], axis=1)))


def test_leave_one_out_the_task_parameterized_model_is_closer_than_the_plain_gmm():
    tp_d, plain_d = [], []
    for m in range(len(DEMOS)):
        rest = [d for i, d in enumerate(DEMOS) if i != m]
        t, X, frames = stack(rest)
        tp = taskseq.TaskParameterizedGMM(8, init_params="time").fit(t, X, frames)
        plain = taskseq.GaussianMixture(8, init_params="time").fit(np.column_stack([t, X]))
        tp_d.append(mean_distance(tp.reproduce(plan_frames(DEMOS[m])), DEMOS[m]))
        plain_d.append(mean_distance(plain, DEMOS[m]))
    print(f"leave-one-out mean distance to the held-out demonstration: task-parameterized "
          f"{np.mean(tp_d) * 1e3:.2f} mm, plain GMM {np.mean(plain_d) * 1e3:.2f} mm")
    for m, (a, b) in enumerate(zip(tp_d, plain_d)):
        assert a < b, f"demonstration {m}: task-parameterized {a * 1e3:.2f} mm, plain {b * 1e3:.2f} mm"


def test_held_out_objects_are_reached_within_1_cm_at_the_grasp():
    t, X, frames = stack(DEMOS)
    tp = taskseq.TaskParameterizedGMM(8, init_params="time").fit(t, X, frames)
    plain = taskseq.GaussianMixture(8, init_params="time").fit(np.column_stack([t, X]))
    window = np.linspace(*GRASP, 11)
    for k, demo in enumerate(HELD_OUT):
        obj = demo[2]["object"][0]
        tp_err = np.linalg.norm(tp.reproduce(plan_frames(demo)).regress(window)[0] - obj, axis=1).max()
        plain_err = np.linalg.norm(plain.regress(window)[0] - obj, axis=1).max()
        print(f"held-out {k}: task-parameterized {tp_err * 1e3:.2f} mm, plain {plain_err * 1e3:.2f} mm from the object")
        assert tp_err < 0.01
    # And the whole plan: the hand of q* at the grasp for a held-out object and target.
    demo = HELD_OUT[0]
    r = taskseq.plan(icub_schedule(), threads=2, frames_at_plan={"reach_and_place": {
        f: demo[2][f][0] for f in FRAMES}})
    sel = (r.t >= GRASP[0]) & (r.t <= GRASP[1])
    assert np.linalg.norm(r.x[sel] - demo[2]["object"][0], axis=1).max() < 0.01


def test_a_via_point_is_passed_within_three_std_and_the_path_stays_smooth():
    base = taskseq.plan(icub_schedule(), threads=2)
    n = int(np.argmin(np.abs(base.t - 5.6)))
    # 2 cm sideways of the demonstrated carry, where the task's own spread is about 1 cm: the
    # product's pull is relative to the task's covariance (docs/METHOD.md 8).
    point = base.x_ref[n] + np.array([0.0, 0.02, 0.0])
    std = 0.0005
    r = taskseq.plan(icub_schedule(), threads=2,
                     via={"reach_and_place": [{"t": float(base.t[n]), "position": point, "std": std}]})
    s = r.summary()
    (report,) = s["via_points"]
    assert report["distance_m"] < 3 * std and report["distance_ik_m"] < 3 * std
    assert np.linalg.norm(r.x[n] - point) < 3 * std
    assert s["blend_jump_max_m"] < 0.02 and not s["warnings"]
    steps = np.linalg.norm(np.diff(r.x, axis=0), axis=1)
    assert steps.max() < 0.02
    # Far from t_v the via-point changes nothing visible.
    far = np.abs(r.t - r.t[n]) > 3.0
    assert np.abs(r.x_ref[far] - base.x_ref[far]).max() < 1e-4


def test_a_via_point_at_t0_at_the_current_hand_starts_the_plan_there():
    robot = taskseq.Robot.from_urdf(ICUB / "model.urdf", "root_link", "r_hand")
    q_now = np.array([0.1, 0.0, 0.2, -0.6, 0.4, 0.3, 0.9, 0.0, -0.3, 0.0])
    hand = robot.fk(q_now)[0]
    r = taskseq.plan(icub_schedule(), threads=2,
                     via={"reach_and_place": [{"t": 0.0, "position": hand, "std": 1e-4, "width": 0.4}]})
    assert np.linalg.norm(r.x[0] - hand) < 1e-3
    assert r.summary()["blend_jump_max_m"] < 0.02


def write_schedule(tmp_path, edit):
    cfg = icub_schedule()
    edit(cfg)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(cfg))
    return path


def test_bad_frames_and_via_points_name_file_field_and_value(tmp_path):
    # A frame missing in one demonstration.
    demos = tmp_path / "demos"
    demos.mkdir()
    for p in sorted((ICUB / "demos" / "reach_and_place").glob("*.csv"))[:3]:
        (demos / p.name).write_text(p.read_text())
    lines = (demos / "demo_1.csv").read_text().splitlines()
    keep = [i for i, name in enumerate(lines[0].split(",")) if not name.startswith("target.")]
    (demos / "demo_1.csv").write_text("\n".join(",".join(l.split(",")[i] for i in keep) for l in lines) + "\n")

    def missing(cfg):
        cfg["tasks"][0]["demos"] = [str(demos / "*.csv")]
        cfg["tasks"][0]["gmm"]["components"] = 4
    with pytest.raises(taskseq.TaskseqError, match=r"demo_1\.csv.*missing column\(s\): target\.x, target\.y, target\.z"):
        taskseq.plan(write_schedule(tmp_path, missing))

    cases = [
        (lambda c: c["tasks"][0]["frames_at_plan"].update(cup={"position": [0, 0, 0]}),
         r"tasks\[0\]\.frames_at_plan\.cup.*names no frame of task 'reach_and_place'; its frames are: base, object, target"),
        (lambda c: c["tasks"][0]["frames_at_plan"]["object"].update(orientation=[0, 0, 0, 2]),
         r"tasks\[0\]\.frames_at_plan\.object\.orientation.*norm 2"),
        (lambda c: c["tasks"][0].update(via=[{"t": 9.5, "position": [0, 0, 0], "std": 0.01}]),
         r"tasks\[0\]\.via\[0\]\.t.*9\.5 is outside the time grid \[0, 8\]"),
        (lambda c: c["tasks"][0].update(via=[{"t": 1, "position": [0, 0, 0], "std": 0}]),
         r"tasks\[0\]\.via\[0\]\.std.*> 0"),
        (lambda c: c["tasks"][0].update(via=[{"t": 1, "position": [0, 0, 0], "std": 0.01, "orientation": [0, 0, 0, 1]}]),
         r"tasks\[0\]\.via\[0\]\.orientation.*positions only"),
        (lambda c: c["tasks"][0]["frames_at_plan"].pop("target"),
         r"tasks\[0\]\.frames_at_plan.*no pose for frame 'target'"),
    ]
    for edit, pattern in cases:
        with pytest.raises(taskseq.TaskseqError, match=pattern):
            taskseq.plan(write_schedule(tmp_path, edit))
    # Python-side: a frame the model does not have, a via override for an unknown task.
    t, X, frames = stack(DEMOS[:3])
    tp = taskseq.TaskParameterizedGMM(3, init_params="time").fit(t, X, frames)
    with pytest.raises(ValueError, match=r"unknown \['cup'\]"):
        tp.reproduce({"base": [0, 0, 0], "object": [0, 0, 0], "target": [0, 0, 0], "cup": [0, 0, 0]})
    with pytest.raises(ValueError, match=r"'nope' names no task"):
        taskseq.plan(icub_schedule(), via={"nope": []})
    with pytest.raises(taskseq.TaskseqError, match=r"frames\[1\] orientation at sample 0"):
        taskseq.TaskParameterizedGMM(2).fit(t, X, {"base": [0, 0, 0], "object": ([0, 0, 0], [0, 0, 0, 3])})


# --- Pose tasks in frames (docs/METHOD.md 8.4) ---

ROBOT = taskseq.Robot.from_urdf(ICUB / "model.urdf", "root_link", "r_hand")


def hand_quaternions(path):
    """FK orientations (qx, qy, qz, qw) of a demonstration's joints."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    Q = np.array([[float(r[j]) for j in ROBOT.joint_names] for r in rows])
    out = []
    for q in Q:
        _, R = ROBOT.fk(q)
        out.append(Rotation.from_matrix(R).as_quat())
    return np.array(out)


def pose_demo_folder(tmp_path, files, keep_frames=True):
    """The reach demonstrations with their FK orientations as qx, qy, qz, qw columns (and without
    the frame columns unless `keep_frames`)."""
    folder = tmp_path / ("pose_demos" if keep_frames else "pose_demos_no_frames")
    folder.mkdir(exist_ok=True)
    for p in files:
        q = hand_quaternions(p)
        lines = [l.split(",") for l in p.read_text().splitlines()]
        keep = [i for i, name in enumerate(lines[0]) if keep_frames or "." not in name]
        out = [",".join(lines[0][i] for i in keep) + ",qx,qy,qz,qw"]
        out += [",".join(l[i] for i in keep) + "," + ",".join(repr(float(v)) for v in qr) for l, qr in zip(lines[1:], q)]
        (folder / p.name).write_text("\n".join(out) + "\n")
    return folder


def test_pose_em_in_frames_matches_the_numpy_reference_and_turns_with_the_frames():
    files = sorted((ICUB / "demos" / "reach_and_place").glob("*.csv"))[:5]
    # Every third row keeps the numpy reference's Karcher loops short.
    demos = [tuple(x[::3] if i < 2 else {f: v[::3] for f, v in x.items()} for i, x in enumerate(load(p)))
             for p in files]
    t = np.concatenate([d[0] for d in demos])
    X = np.concatenate([d[1] for d in demos])
    Q = np.concatenate([hand_quaternions(p)[::3] for p in files])
    # The object frame turns about z from one demonstration to the next (so the mapping
    # q_A* ⊗ q is exercised), the target frame tilts.
    yaw = np.concatenate([np.full(len(d[0]), 0.2 * m) for m, d in enumerate(demos)])
    obj_q = Rotation.from_euler("z", yaw[:, None]).as_quat()
    tgt_q = Rotation.from_euler("x", 0.5 * yaw[:, None]).as_quat()
    obj_p = np.concatenate([d[2]["object"] for d in demos])
    tgt_p = np.concatenate([d[2]["target"] for d in demos])
    frames = {"base": ([0, 0, 0], None), "object": (obj_p, obj_q), "target": (tgt_p, tgt_q)}
    tp = taskseq.TaskParameterizedGMM(5, init_params="time").fit(t, X, frames, quaternions=Q)
    assert tp.space_ == "pose"
    pos = np.stack([np.zeros_like(X), obj_p, tgt_p])
    quats = np.stack([np.tile([0, 0, 0, 1.0], (len(t), 1)), obj_q, tgt_q])
    models, n_iter, lb = tp_reference.fit_pose(t, X, Q, pos, quats, 5)
    assert tp.n_iter_ == n_iter
    assert abs(tp.lower_bound_ - lb) < 1e-9
    for fm, (w, mt, mp, mq, c) in zip(tp.frames_, models):
        np.testing.assert_allclose(fm.weights_, w, atol=1e-9)
        np.testing.assert_allclose(fm.means_t_, mt, atol=1e-9)
        np.testing.assert_allclose(fm.means_p_, mp, atol=1e-9)
        np.testing.assert_allclose(fm.means_q_, mq, atol=1e-9)
        np.testing.assert_allclose(fm.covariances_, c, atol=1e-9, rtol=1e-7)
    # Reproduction against the reference, and rigid motion of every frame.
    new_p = np.array([[0, 0, 0], [-0.27, 0.1, 0.05], [-0.21, 0.24, 0.05]], float)
    new_q = np.array([[0, 0, 0, 1], Rotation.from_euler("z", 0.3).as_quat(), Rotation.from_euler("x", 0.1).as_quat()])
    pm = tp.reproduce({k: {"position": p, "orientation": q} for k, p, q in zip(tp.frame_names_, new_p, new_q)})
    rt, rp, rq, rc = tp_reference.reproduce_pose(models, new_p, new_q)
    np.testing.assert_allclose(pm.means_t_, rt, atol=1e-9)
    np.testing.assert_allclose(pm.means_p_, rp, atol=1e-9)
    np.testing.assert_allclose(pm.means_q_, rq, atol=1e-9)
    np.testing.assert_allclose(pm.covariances_, rc, atol=1e-9, rtol=1e-7)
    M = Rotation.from_rotvec([0.3, -0.2, 0.8])
    c = np.array([0.05, -0.1, 0.2])
    moved = tp.reproduce({k: {"position": M.apply(p) + c, "orientation": (M * Rotation.from_quat(q)).as_quat()}
                          for k, p, q in zip(tp.frame_names_, new_p, new_q)})
    times = np.linspace(0.2, 7.8, 39)
    p0, q0, S0 = pm.regress(times)
    p1, q1, S1 = moved.regress(times)
    np.testing.assert_allclose(p1, M.apply(p0) + c, atol=1e-9)
    turned = (M * Rotation.from_quat(q0)).as_quat()
    assert np.abs(np.abs(np.sum(turned * q1, axis=1)) - 1).max() < 1e-12
    B = np.eye(6)
    B[:3, :3] = B[3:, 3:] = M.as_matrix()
    np.testing.assert_allclose(S1, B @ S0 @ B.T, atol=1e-9)


def test_a_pose_task_in_frames_plans_to_a_held_out_object(tmp_path):
    files = sorted((ICUB / "demos" / "reach_and_place").glob("*.csv"))
    folder = pose_demo_folder(tmp_path, files)
    cfg = icub_schedule()
    cfg["tasks"][0]["demos"] = [str(folder / "*.csv")]
    cfg["optimizer"] = {"method": "lbfgs", "max_evaluations": 10, "repetitions": 1}
    demo = HELD_OUT[1]
    cfg["tasks"][0]["frames_at_plan"] = {f: {"position": demo[2][f][0].tolist()} for f in FRAMES}
    r = taskseq.plan(cfg, threads=2)
    assert r.space == "pose"
    sel = (r.t >= GRASP[0]) & (r.t <= GRASP[1])
    assert np.linalg.norm(r.x[sel] - demo[2]["object"][0], axis=1).max() < 0.01
    assert r.orientation_error_max < 0.01
    # The same task with only the base frame is the plain pose plan.
    cfg["tasks"][0]["demos"] = [str(pose_demo_folder(tmp_path, files, keep_frames=False) / "*.csv")]
    cfg["tasks"][0].pop("frames_at_plan")
    cfg["tasks"][0]["frames"] = ["base"]
    framed = taskseq.plan(cfg, threads=1)
    cfg["tasks"][0].pop("frames")
    plain = taskseq.plan(cfg, threads=1)
    np.testing.assert_allclose(framed.x_ref, plain.x_ref, atol=1e-9)
    np.testing.assert_allclose(framed.x_ref_quat, plain.x_ref_quat, atol=1e-9)
    np.testing.assert_allclose(framed.q, plain.q, atol=1e-9)
