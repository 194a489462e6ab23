"""The product of the frames' time conditionals, `product="conditional"` (docs/METHOD.md 8.7).

Peer: an independent numpy/scipy implementation of 8.7's equations written from the text (this
file only; it shares nothing with tp_reference.py). The library's fitted per-frame Gaussians are
the input of both: each component's frame Gaussians are mapped to the base frame (8.3 for
positions, 8.4 for poses), and the conditionals `y | t` of the frames are multiplied under the
first frame's time marginal (8.7). Compared to 1e-9 (absolute) on weights, means, quaternions (up
to sign) and covariances.

Conventions (7.1): quaternions (qx, qy, qz, qw), Hamilton product, left perturbation
`q = Exp(xi) ⊗ mu`, `Log_mu(q) = 2 log(q ⊗ mu*)` (base-frame rotation vectors); scipy's
`Rotation` composes `P * Q` as the matrix product P Q, i.e. the quaternion product p ⊗ q.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import taskseq

TOL = 1e-9
H = 4  # components
N_DEMOS = 5
N_SAMPLES = 80
DURATION = 2.0

# Plan-time poses the demonstrations did not pair: the object moved one way and turned, the
# target moved the other way (and, for poses, turned and tilted), so the frames disagree in the
# middle of the motion.
NEW_OBJECT_P = np.array([0.49, -0.13, 0.08])
NEW_OBJECT_Q = Rotation.from_euler("z", 0.7).as_quat()
NEW_TARGET_P = np.array([0.22, 0.33, 0.18])
NEW_TARGET_Q = Rotation.from_euler("zx", [-0.6, 0.25]).as_quat()


# --- Synthetic demonstrations ---------------------------------------------------------------


def demonstrations(seed, target_rotates):
    """N_DEMOS reaches from near the object to near the target (each object's position and yaw
    vary between demonstrations), with a hand orientation that turns from one held relative to
    the object to one held relative to the target. Returns stacked t, X, Q and per-sample frame
    positions and orientations."""
    rng = np.random.default_rng(seed)
    t_all, X_all, Q_all, po_all, qo_all, pt_all, qt_all = [], [], [], [], [], [], []
    grip_o = Rotation.from_euler("xyz", [np.pi, 0.2, 0.0])  # hand relative to the object
    grip_t = Rotation.from_euler("xyz", [np.pi - 0.4, -0.3, 0.5])  # hand relative to the target
    for _ in range(N_DEMOS):
        p_o = np.array([0.42, -0.2, 0.1]) + rng.uniform(-0.06, 0.06, 3)
        r_o = Rotation.from_euler("z", rng.uniform(-0.7, 0.7))
        p_t = np.array([0.3, 0.25, 0.15]) + rng.uniform(-0.06, 0.06, 3)
        angles = [rng.uniform(-0.7, 0.7), rng.uniform(-0.3, 0.3) if target_rotates else 0.0]
        r_t = Rotation.from_euler("zx", angles) if target_rotates else Rotation.from_euler("z", 0.0)
        t = np.linspace(0.0, DURATION, N_SAMPLES)
        s = 3 * (t / DURATION) ** 2 - 2 * (t / DURATION) ** 3
        start = p_o + r_o.apply([0.05, 0.0, 0.03])
        end = p_t + r_t.apply([-0.04, 0.02, 0.05])
        x = (1 - s)[:, None] * start + s[:, None] * end
        x[:, 2] += 0.12 * np.sin(np.pi * s)
        x += 1e-3 * rng.standard_normal(x.shape)
        # Orientation: slerp from r_o * grip_o to r_t * grip_t, plus small noise.
        q0, q1 = r_o * grip_o, r_t * grip_t
        rel = (q1 * q0.inv()).as_rotvec()
        rots = Rotation.from_rotvec(s[:, None] * rel[None, :] + 0.01 * rng.standard_normal((N_SAMPLES, 3))) * q0
        t_all.append(t)
        X_all.append(x)
        Q_all.append(rots.as_quat())
        po_all.append(np.tile(p_o, (N_SAMPLES, 1)))
        qo_all.append(np.tile(r_o.as_quat(), (N_SAMPLES, 1)))
        pt_all.append(np.tile(p_t, (N_SAMPLES, 1)))
        qt_all.append(np.tile(r_t.as_quat(), (N_SAMPLES, 1)))
    cat = np.concatenate
    return cat(t_all), cat(X_all), cat(Q_all), cat(po_all), cat(qo_all), cat(pt_all), cat(qt_all)


def assert_positive_definite(covs, floor=1e-7):
    eig = np.linalg.eigvalsh(np.asarray(covs))
    assert eig.min() > floor, eig.min()


@pytest.fixture(scope="module")
def position_model():
    """Positions, 2 frames: the object turns between demonstrations, the target only moves."""
    t, X, _, p_o, q_o, p_t, _ = demonstrations(11, target_rotates=False)
    tp = taskseq.TaskParameterizedGMM(H, init_params="time", random_state=0, reg_covar=1e-6)
    tp.fit(t, X, {"object": (p_o, q_o), "target": (p_t, None)})
    assert list(tp.frame_names_) == ["object", "target"]
    assert_positive_definite(tp.covariances_.reshape(-1, 4, 4))
    new = {"object": (NEW_OBJECT_P, NEW_OBJECT_Q), "target": (NEW_TARGET_P, None)}
    poses = [(NEW_OBJECT_P, NEW_OBJECT_Q), (NEW_TARGET_P, None)]
    return tp, new, poses


@pytest.fixture(scope="module")
def pose_model():
    """Poses, 2 frames, both turning between demonstrations."""
    t, X, Q, p_o, q_o, p_t, q_t = demonstrations(23, target_rotates=True)
    tp = taskseq.TaskParameterizedGMM(H, init_params="time", random_state=0, reg_covar=1e-6)
    tp.fit(t, X, {"object": (p_o, q_o), "target": (p_t, q_t)}, quaternions=Q)
    assert list(tp.frame_names_) == ["object", "target"]
    assert len(tp.frames_) == 2
    for fm in tp.frames_:
        assert_positive_definite(fm.covariances_)
    new = {"object": (NEW_OBJECT_P, NEW_OBJECT_Q), "target": (NEW_TARGET_P, NEW_TARGET_Q)}
    poses = [(NEW_OBJECT_P, NEW_OBJECT_Q), (NEW_TARGET_P, NEW_TARGET_Q)]
    return tp, new, poses


# --- The reference: 8.3 / 8.4 mapping ----------------------------------------------------------


def rotation_matrix(q):
    return np.eye(3) if q is None else Rotation.from_quat(q).as_matrix()


def map_position_gaussian(mu, S, position, orientation):
    """8.3: `mu = B mu^(j) + c`, `S = B S^(j) B'`, `B = blockdiag(1, A)`, `c = [0; b]`."""
    B = np.eye(4)
    B[1:, 1:] = rotation_matrix(orientation)
    c = np.concatenate([[0.0], position])
    return B @ mu + c, B @ S @ B.T


def map_pose_gaussian(mt, mp, mq, S, position, orientation):
    """8.4: `mu_p = A mu_p^(j) + b`, `mu_q = q_A ⊗ mu_q^(j)`, `S = B S B'`, `B = blockdiag(1, A, A)`."""
    A = rotation_matrix(orientation)
    rA = Rotation.identity() if orientation is None else Rotation.from_quat(orientation)
    B = np.eye(7)
    B[1:4, 1:4] = A
    B[4:, 4:] = A
    return mt, A @ mp + np.asarray(position, float), (rA * Rotation.from_quat(mq)).as_quat(), B @ S @ B.T


def exp_left(xi, q):
    """`Exp(xi) ⊗ q` (7.1)."""
    return (Rotation.from_rotvec(xi) * Rotation.from_quat(q)).as_quat()


def log_at(mu, q):
    """`Log_mu(q) = 2 log(q ⊗ mu*)`, the shorter way round (|Log| <= π; scipy flips w >= 0)."""
    return (Rotation.from_quat(q) * Rotation.from_quat(mu).inv()).as_rotvec()


def canonical(q):
    """qw >= 0 (7.1's output convention), for the reference's own outputs."""
    q = np.asarray(q, float)
    return -q if q[3] < 0 else q


# --- The reference: 8.7 -------------------------------------------------------------------------


def conditional_product_position(mus, Ss):
    """8.7 for one component, from the frames' base-frame Gaussians `mus` (J, 4), `Ss` (J, 4, 4)."""
    mu_t, S_tt = mus[0][0], Ss[0][0, 0]  # the first frame's time marginal
    L_sum = np.zeros((3, 3))
    La_sum = np.zeros(3)
    Lb_sum = np.zeros(3)
    for mu, S in zip(mus, Ss):
        b = S[1:, 0] / S[0, 0]
        C = S[1:, 1:] - np.outer(b, b) * S[0, 0]
        a = mu[1:] + b * (mu_t - mu[0])
        L = np.linalg.inv(C)
        L_sum += L
        La_sum += L @ a
        Lb_sum += L @ b
    C = np.linalg.inv(L_sum)
    a = C @ La_sum
    b = C @ Lb_sum
    mean = np.concatenate([[mu_t], a])
    cov = np.empty((4, 4))
    cov[0, 0] = S_tt
    cov[0, 1:] = cov[1:, 0] = S_tt * b
    cov[1:, 1:] = C + S_tt * np.outer(b, b)
    return mean, cov


def gauss_newton_pose_product(vectors, quats, precisions, start, max_iter=50, tol=1e-12, info=False):
    """7.4's Gauss-Newton product with unit weights of Gaussians on R^k × S³ given by their
    Euclidean parts `vectors` (k,), orientations and precisions over [vector; rotation vector]:
    minimize `sum_j |[v_j - v; Log_q(q_j)]|²_{P_j}`, `delta = inv(sum P_j) sum_j P_j r_j`,
    `v += delta_v`, `q = Exp(delta_R) ⊗ q`, stop when |delta| < tol or after max_iter steps
    (50 in 8.4, 7.4's 30 in 8.7). With `info`, also whether a step fell below `tol`."""
    k = len(vectors[0])
    v = np.array(vectors[start], float)
    q = np.array(quats[start], float)
    P_sum = sum(precisions)
    converged = False
    for _ in range(max_iter):
        r = sum(P @ np.concatenate([vj - v, log_at(q, qj)]) for P, vj, qj in zip(precisions, vectors, quats))
        delta = np.linalg.solve(P_sum, r)
        v = v + delta[:k]
        q = exp_left(delta[k:], q)
        if np.linalg.norm(delta) < tol:
            converged = True
            break
    out = (v, canonical(q), np.linalg.inv(P_sum))
    return out + (converged,) if info else out


def conditional_product_pose(mts, mps, mqs, Ss, max_iter=30):
    """8.7 for one pose component from the frames' base-frame Gaussians (8.4's mapping)."""
    mu_t, S_tt = mts[0], Ss[0][0, 0]
    a_p, a_q, Ls, bs = [], [], [], []
    for mt, mp, mq, S in zip(mts, mps, mqs, Ss):
        b = S[1:, 0] / S[0, 0]
        C = S[1:, 1:] - np.outer(b, b) * S[0, 0]
        d = b * (mu_t - mt)
        a_p.append(mp + d[:3])
        a_q.append(exp_left(d[3:], mq))
        Ls.append(np.linalg.inv(C))
        bs.append(b)
    # "from the last frame's mean"
    p, q, C = gauss_newton_pose_product(a_p, a_q, Ls, start=len(Ls) - 1, max_iter=max_iter)
    b = C @ sum(L @ bj for L, bj in zip(Ls, bs))
    cov = np.empty((7, 7))
    cov[0, 0] = S_tt
    cov[0, 1:] = cov[1:, 0] = S_tt * b
    cov[1:, 1:] = C + S_tt * np.outer(b, b)
    return mu_t, p, q, cov


def joint_product_position(mus, Ss):
    """8.3's product of the joint Gaussians (a check of the mapping, not of 8.7)."""
    Ls = [np.linalg.inv(S) for S in Ss]
    cov = np.linalg.inv(sum(Ls))
    return cov @ sum(L @ m for L, m in zip(Ls, mus)), cov


def joint_product_pose(mts, mps, mqs, Ss):
    """8.4's Gauss-Newton product with time included, from the first frame's mean; the last
    value says whether it converged (steps below 1e-12 within 50 iterations)."""
    vectors = [np.concatenate([[mt], mp]) for mt, mp in zip(mts, mps)]
    v, q, cov, ok = gauss_newton_pose_product(vectors, list(mqs), [np.linalg.inv(S) for S in Ss], start=0,
                                              info=True)
    return v[0], v[1:], q, cov, ok


def mapped_position_components(tp, poses):
    """Per component h, the frames' base-frame Gaussians (lists over frames)."""
    out = []
    for h in range(tp.n_components):
        mus, Ss = [], []
        for j, (p, q) in enumerate(poses):
            mu, S = map_position_gaussian(tp.means_[j, h], tp.covariances_[j, h], p, q)
            mus.append(mu)
            Ss.append(S)
        out.append((mus, Ss))
    return out


def mapped_pose_components(tp, poses):
    out = []
    for h in range(tp.n_components):
        mts, mps, mqs, Ss = [], [], [], []
        for fm, (p, q) in zip(tp.frames_, poses):
            mt, mp, mq, S = map_pose_gaussian(fm.means_t_[h], fm.means_p_[h], fm.means_q_[h],
                                              fm.covariances_[h], p, q)
            mts.append(mt)
            mps.append(mp)
            mqs.append(mq)
            Ss.append(S)
        out.append((mts, mps, mqs, Ss))
    return out


def quaternion_distance(q1, q2):
    """Componentwise distance up to sign, per row."""
    q1, q2 = np.atleast_2d(q1), np.atleast_2d(q2)
    return np.minimum(np.abs(q1 - q2).max(axis=1), np.abs(q1 + q2).max(axis=1))


# --- Tests -------------------------------------------------------------------------------------


def test_positions_conditional_product_matches_the_reference(position_model):
    tp, new, poses = position_model
    comps = mapped_position_components(tp, poses)
    # The mapping itself, through the default joint product of 8.3.
    joint = tp.reproduce(new, product="joint")
    for h, (mus, Ss) in enumerate(comps):
        m, c = joint_product_position(mus, Ss)
        np.testing.assert_allclose(joint.means_[h], m, rtol=0, atol=TOL)
        np.testing.assert_allclose(joint.covariances_[h], c, rtol=0, atol=TOL)
    # 8.7.
    gm = tp.reproduce(new, product="conditional")
    assert isinstance(gm, taskseq.GaussianMixture)
    assert gm.means_.shape == (H, 4) and gm.covariances_.shape == (H, 4, 4)
    ref = [conditional_product_position(mus, Ss) for mus, Ss in comps]
    ref_m = np.array([r[0] for r in ref])
    ref_c = np.array([r[1] for r in ref])
    assert_positive_definite(ref_c, floor=0.0)
    np.testing.assert_allclose(gm.weights_, tp.weights_, rtol=0, atol=TOL)
    np.testing.assert_allclose(gm.means_, ref_m, rtol=0, atol=TOL)
    np.testing.assert_allclose(gm.covariances_, ref_c, rtol=0, atol=TOL)


def test_poses_conditional_product_matches_the_reference(pose_model):
    tp, new, poses = pose_model
    comps = mapped_pose_components(tp, poses)
    # The mapping of 8.4, through its joint product, on the components where that Gauss-Newton
    # converges. (At these frame poses it does not for one component: with time included, the
    # frames' disagreement keeps its steps of order 1 for hundreds of iterations, and the 50th
    # iterate is an arbitrary point that agrees with the library's only by rounding luck; the
    # joint product is not what this file tests.)
    joint = tp.reproduce(new, product="joint")
    checked = 0
    for h, (mts, mps, mqs, Ss) in enumerate(comps):
        rt, rp, rq, rc, ok = joint_product_pose(mts, mps, mqs, Ss)
        if not ok:
            continue
        checked += 1
        assert abs(joint.means_t_[h] - rt) < TOL
        np.testing.assert_allclose(joint.means_p_[h], rp, rtol=0, atol=TOL)
        assert quaternion_distance(joint.means_q_[h], rq).max() < TOL
        np.testing.assert_allclose(joint.covariances_[h], rc, rtol=0, atol=TOL)
    assert checked >= 2
    # 8.7. The frames' conditional orientations are about 1.5 rad apart at these poses, so for
    # some components 8.7's Gauss-Newton needs more than 30 steps to get below 1e-12: the
    # iteration cap matters and the reference uses the text's, 7.4's 30.
    pm = tp.reproduce(new, product="conditional")
    assert isinstance(pm, taskseq.PoseMixture)
    ref = [conditional_product_pose(*c) for c in comps]
    ref_t = np.array([r[0] for r in ref])
    ref_p = np.array([r[1] for r in ref])
    ref_q = np.array([r[2] for r in ref])
    ref_c = np.array([r[3] for r in ref])
    assert_positive_definite(ref_c, floor=0.0)
    np.testing.assert_allclose(pm.weights_, tp.weights_, rtol=0, atol=TOL)
    np.testing.assert_allclose(pm.means_t_, ref_t, rtol=0, atol=TOL)
    # The covariance does not depend on the Gauss-Newton end point (C and b come from the C_j, b_j).
    np.testing.assert_allclose(pm.covariances_, ref_c, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.linalg.norm(pm.means_q_, axis=1), 1.0, rtol=0, atol=1e-12)
    dp = np.abs(pm.means_p_ - ref_p).max()
    dq = quaternion_distance(pm.means_q_, ref_q).max()
    if max(dp, dq) >= TOL:
        # Diagnose: which iteration cap would the library's means match?
        diag = []
        for cap in (30, 50, 200):
            r = [conditional_product_pose(*c, max_iter=cap) for c in comps]
            diag.append(f"cap {cap}: position {np.abs(pm.means_p_ - np.array([x[1] for x in r])).max():.3g}, "
                        f"quaternion {quaternion_distance(pm.means_q_, np.array([x[2] for x in r])).max():.3g}")
        pytest.fail(f"8.7 pose means differ from the reference (30 Gauss-Newton steps at most): position {dp:.3g}, "
                    f"quaternion {dq:.3g}; library vs reference with Gauss-Newton capped at " + "; ".join(diag))


def test_one_frame_conditional_equals_joint():
    t, X, Q, p_o, q_o, _, _ = demonstrations(5, target_rotates=False)
    pos = taskseq.TaskParameterizedGMM(3, init_params="time", random_state=0, reg_covar=1e-6)
    pos.fit(t, X, {"object": (p_o, q_o)})
    new = {"object": (NEW_OBJECT_P, NEW_OBJECT_Q)}
    a, b = pos.reproduce(new, product="joint"), pos.reproduce(new, product="conditional")
    np.testing.assert_allclose(b.weights_, a.weights_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.means_, a.means_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.covariances_, a.covariances_, rtol=0, atol=1e-12)
    # ... and both are the mapped Gaussian (8.3, one frame: as is).
    for h in range(3):
        m, c = map_position_gaussian(pos.means_[0, h], pos.covariances_[0, h], NEW_OBJECT_P, NEW_OBJECT_Q)
        np.testing.assert_allclose(b.means_[h], m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.covariances_[h], c, rtol=0, atol=1e-12)

    pose = taskseq.TaskParameterizedGMM(3, init_params="time", random_state=0, reg_covar=1e-6)
    pose.fit(t, X, {"object": (p_o, q_o)}, quaternions=Q)
    a, b = pose.reproduce(new, product="joint"), pose.reproduce(new, product="conditional")
    np.testing.assert_allclose(b.weights_, a.weights_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.means_t_, a.means_t_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.means_p_, a.means_p_, rtol=0, atol=1e-12)
    assert quaternion_distance(b.means_q_, a.means_q_).max() < 1e-12
    np.testing.assert_allclose(b.covariances_, a.covariances_, rtol=0, atol=1e-12)


def test_positions_conditional_is_the_product_of_the_frames_conditionals(position_model):
    """8.7's claim for positions: each reproduced component's `y | t` is the product of the frames'
    mapped conditionals at every t, and its time marginal is the first frame's."""
    tp, new, poses = position_model
    gm = tp.reproduce(new, product="conditional")
    comps = mapped_position_components(tp, poses)
    times = np.array([0.05, 0.4, 0.9, 1.3, 1.95])
    ref_mix = []  # per component, per time: (m, C) of the frames' product
    for h, (mus, Ss) in enumerate(comps):
        mu, S = gm.means_[h], gm.covariances_[h]
        # Time marginal: the first frame's (mu_t, S_tt); time is not transformed by 8.3's map.
        assert abs(mu[0] - tp.means_[0, h, 0]) < 1e-12
        assert abs(S[0, 0] - tp.covariances_[0, h, 0, 0]) < 1e-12
        gain = S[1:, 0] / S[0, 0]
        C_lib = S[1:, 1:] - np.outer(S[1:, 0], S[0, 1:]) / S[0, 0]
        per_t = []
        for t in times:
            m_lib = mu[1:] + gain * (t - mu[0])
            Ls, Lm = [], []
            for mu_j, S_j in zip(mus, Ss):
                m_j = mu_j[1:] + S_j[1:, 0] / S_j[0, 0] * (t - mu_j[0])
                C_j = S_j[1:, 1:] - np.outer(S_j[1:, 0], S_j[0, 1:]) / S_j[0, 0]
                L = np.linalg.inv(C_j)
                Ls.append(L)
                Lm.append(L @ m_j)
            C = np.linalg.inv(sum(Ls))
            m = C @ sum(Lm)
            np.testing.assert_allclose(m_lib, m, rtol=0, atol=TOL, err_msg=f"h={h} t={t}")
            np.testing.assert_allclose(C_lib, C, rtol=0, atol=TOL, err_msg=f"h={h} t={t}")
            per_t.append((m, C))
        ref_mix.append(per_t)
    # Hence GMR of the reproduction (2.2) is the mixture of these products with the first frame's
    # time weights eta_h N(t | mu_t, S_tt).
    mean, cov = gm.regress(times, cov_jitter=0.0)
    mu_t = tp.means_[0, :, 0]
    s_tt = tp.covariances_[0, :, 0, 0]
    logw = np.log(tp.weights_)[None, :] - 0.5 * np.log(2 * np.pi * s_tt)[None, :] \
        - 0.5 * (times[:, None] - mu_t[None, :]) ** 2 / s_tt[None, :]
    w = np.exp(logw - logw.max(axis=1, keepdims=True))
    w /= w.sum(axis=1, keepdims=True)
    for i in range(len(times)):
        ms = np.array([ref_mix[h][i][0] for h in range(H)])
        m = w[i] @ ms
        S = sum(w[i, h] * (ref_mix[h][i][1] + np.outer(ms[h] - m, ms[h] - m)) for h in range(H))
        np.testing.assert_allclose(mean[i], m, rtol=0, atol=TOL)
        np.testing.assert_allclose(cov[i], S, rtol=0, atol=TOL)


def test_joint_differs_from_conditional_and_bad_product_is_refused(position_model, pose_model):
    tp, new, _ = position_model
    joint = tp.reproduce(new)  # the default
    explicit = tp.reproduce(new, product="joint")
    np.testing.assert_array_equal(joint.covariances_, explicit.covariances_)
    cond = tp.reproduce(new, product="conditional")
    # The joint product's covariance is below every frame's (inv(sum_j inv S_j) <= S_j), so its
    # time variance is below the first frame's, which the conditional product keeps.
    ratio = joint.covariances_[:, 0, 0] / cond.covariances_[:, 0, 0]
    assert ratio.max() < 0.9, ratio
    assert np.abs(joint.means_ - cond.means_).max() > 1e-3
    # Same for poses.
    tpp, newp, _ = pose_model
    jp, cp = tpp.reproduce(newp, product="joint"), tpp.reproduce(newp, product="conditional")
    ratio = jp.covariances_[:, 0, 0] / cp.covariances_[:, 0, 0]
    assert ratio.max() < 0.9, ratio
    assert np.abs(jp.means_p_ - cp.means_p_).max() > 1e-3
    for model, frames in ((tp, new), (tpp, newp)):
        for bad in ("Conditional", "product", "", "joint "):
            with pytest.raises(ValueError, match="product"):
                model.reproduce(frames, product=bad)
