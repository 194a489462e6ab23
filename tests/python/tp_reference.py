"""An independent numpy task-parameterized GMM (Calinon 2016, eqs. 3-5; docs/METHOD.md 8).

Written from the equations, not from taskseq's code: samples seen from each frame, EM with the
responsibilities shared across frames, scikit-learn's M-step conventions (``nk + 10 eps``,
``reg_covar`` on the diagonal, weights ``nk / n`` at initialization), convergence on the change of
the mean log-likelihood, the ``time`` initialization (equal bins over t), and the reproduction by
mapping each component to the base frame and multiplying the frames' Gaussians.
"""

import numpy as np
from scipy.spatial.transform import Rotation


def rotation(quat):
    return Rotation.from_quat(np.asarray(quat, dtype=float)).as_matrix()


def local_data(t, X, positions, quats):
    """Z (J, n, 4): [t, A_j' (x - b_j)] per frame; positions (J, n, 3), quats (J, n, 4)."""
    J, n = positions.shape[:2]
    Z = np.empty((J, n, 4))
    for j in range(J):
        A = Rotation.from_quat(quats[j]).as_matrix()  # (n, 3, 3)
        Z[j, :, 0] = t
        Z[j, :, 1:] = np.einsum("nji,nj->ni", A, X - positions[j])
    return Z


def log_gauss(Z, mu, S):
    d = Z.shape[1]
    L = np.linalg.cholesky(S)
    y = np.linalg.solve(L, (Z - mu).T)
    return -0.5 * np.sum(y * y, axis=0) - np.sum(np.log(np.diag(L))) - 0.5 * d * np.log(2 * np.pi)


def m_step(Z, R, reg):
    J, n, d = Z.shape
    nk = R.sum(axis=0) + 10 * np.finfo(float).eps
    means = np.einsum("nh,jnd->jhd", R, Z) / nk[None, :, None]
    covs = np.empty((J, R.shape[1], d, d))
    for j in range(J):
        for h in range(R.shape[1]):
            D = Z[j] - means[j, h]
            covs[j, h] = (R[:, h, None] * D).T @ D / nk[h] + reg * np.eye(d)
    return nk, means, covs


def fit(t, X, positions, quats, H, reg=1e-6, tol=1e-3, max_iter=100):
    """EM from the time-bin initialization; returns weights (H,), means (J, H, 4), covs (J, H, 4, 4), n_iter, lb."""
    Z = local_data(t, X, positions, quats)
    J, n, _ = Z.shape
    lo, hi = t.min(), t.max()
    bins = np.minimum(np.floor((t - lo) / (hi - lo) * H).astype(int), H - 1)
    R = np.zeros((n, H))
    R[np.arange(n), bins] = 1.0
    nk, means, covs = m_step(Z, R, reg)
    weights = nk / n
    lb = -np.inf
    for it in range(1, max_iter + 1):
        prev = lb
        logp = np.log(weights)[None, :] + sum(
            np.stack([log_gauss(Z[j], means[j, h], covs[j, h]) for h in range(H)], axis=1) for j in range(J))
        m = logp.max(axis=1, keepdims=True)
        lse = m[:, 0] + np.log(np.exp(logp - m).sum(axis=1))
        R = np.exp(logp - lse[:, None])
        lb = lse.mean()
        nk, means, covs = m_step(Z, R, reg)
        weights = nk / nk.sum()
        if abs(lb - prev) < tol:
            break
    return weights, means, covs, it, lb


def reproduce(means, covs, positions, quats):
    """Per component the product over frames of the Gaussians mapped to the base frame."""
    J, H, d = means.shape
    out_m, out_c = np.empty((H, d)), np.empty((H, d, d))
    for h in range(H):
        lam, eta = np.zeros((d, d)), np.zeros(d)
        for j in range(J):
            B = np.eye(d)
            B[1:, 1:] = rotation(quats[j])
            c = np.concatenate([[0.0], positions[j]])
            mu = B @ means[j, h] + c
            S = B @ covs[j, h] @ B.T
            P = np.linalg.inv(S)
            lam += P
            eta += P @ mu
        out_c[h] = np.linalg.inv(lam)
        out_m[h] = out_c[h] @ eta
    return out_m, out_c


# --- Pose models in frames (docs/METHOD.md 8.4), on pose_reference's manifold helpers. ---

def local_pose(p, q, positions, quats):
    """Per frame (p^(j), q^(j)) = (A' (p - b), q_A* ⊗ q); positions (J, n, 3), quats (J, n, 4)."""
    out = []
    for j in range(positions.shape[0]):
        A = Rotation.from_quat(quats[j])
        out.append((A.inv().apply(p - positions[j]), (A.inv() * Rotation.from_quat(q)).as_quat()))
    return out


def fit_pose(t, p, q, positions, quats, H, reg=1e-6, tol=1e-3, max_iter=100):
    """EM of the task-parameterized pose model from the time-bin initialization."""
    import pose_reference as pr

    frames = local_pose(p, q / np.linalg.norm(q, axis=1, keepdims=True), positions, quats)
    n = len(t)
    bins = np.minimum(np.floor((t - t.min()) / (t.max() - t.min()) * H).astype(int), H - 1)
    resp = np.eye(H)[bins]

    def m_step(resp, prev):
        nk = resp.sum(axis=0) + 10 * pr.EPS
        models = []
        for j, (pj, qj) in enumerate(frames):
            mt = resp.T @ t / nk
            mp = resp.T @ pj / nk[:, None]
            mq, covs = [], []
            for h in range(H):
                start = pr.chordal(qj, resp[:, h]) if prev is None else prev[j][3][h]
                m = pr.karcher(qj, resp[:, h], start)
                u = pr.tangent(t, pj, qj, mt[h], mp[h], m)
                covs.append((resp[:, h, None] * u).T @ u / nk[h] + reg * np.eye(7))
                mq.append(m)
            models.append((nk / nk.sum(), mt, mp, np.array(mq), np.array(covs)))
        return models

    def e_step(models):
        lp = np.tile(np.log(models[0][0]), (n, 1))
        for (w, mt, mp, mq, covs), (pj, qj) in zip(models, frames):
            for h in range(H):
                L = np.linalg.cholesky(covs[h])
                y = np.linalg.solve(L, pr.tangent(t, pj, qj, mt[h], mp[h], mq[h]).T)
                lp[:, h] += -0.5 * (7 * pr.LN_2PI + (y * y).sum(axis=0)) - np.log(np.diag(L)).sum()
        m = lp.max(axis=1, keepdims=True)
        lse = m[:, 0] + np.log(np.exp(lp - m).sum(axis=1))
        return lse.mean(), np.exp(lp - lse[:, None])

    models = m_step(resp, None)
    prev, n_iter = -np.inf, 0
    for it in range(1, max_iter + 1):
        lb, resp = e_step(models)
        models = m_step(resp, models)
        n_iter = it
        if abs(lb - prev) < tol:
            break
        prev = lb
    models = [(w, mt, mp, np.array([pr.canonical(x) for x in mq]), c) for w, mt, mp, mq, c in models]
    return models, n_iter, lb


def reproduce_pose(models, positions, quats, tol=1e-12, max_iter=50):
    """Per component: frames mapped to the base frame, multiplied by Gauss-Newton on R x R^3 x S^3."""
    import pose_reference as pr

    H = len(models[0][0])
    out_t, out_p, out_q, out_c = [], [], [], []
    for h in range(H):
        parts = []
        for (w, mt, mp, mq, covs), b, qa in zip(models, positions, quats):
            A = Rotation.from_quat(qa)
            B = np.eye(7)
            B[1:4, 1:4] = B[4:7, 4:7] = A.as_matrix()
            parts.append((mt[h], A.apply(mp[h]) + b, (A * Rotation.from_quat(mq[h])).as_quat(), B @ covs[h] @ B.T))
        precs = [np.linalg.inv(c) for *_, c in parts]
        S = np.linalg.inv(sum(precs))
        tt, pp, qq = parts[0][0], parts[0][1].copy(), parts[0][2]
        for _ in range(max_iter):
            g = sum(P @ np.r_[t_j - tt, p_j - pp, pr.log_at(qq, q_j)] for (t_j, p_j, q_j, _), P in zip(parts, precs))
            d = S @ g
            tt, pp, qq = tt + d[0], pp + d[1:4], pr.exp_at(qq, d[4:])
            if np.linalg.norm(d) < tol:
                break
        out_t.append(tt)
        out_p.append(pp)
        out_q.append(pr.canonical(qq))
        out_c.append(S)
    return np.array(out_t), np.array(out_p), np.array(out_q), np.array(out_c)
