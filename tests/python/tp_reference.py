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
