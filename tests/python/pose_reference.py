"""An independent numpy/scipy implementation of the pose model (docs/METHOD.md 7), written from the
equations for the tests: EM on R x R^3 x S^3, manifold GMR on time, and the weighted product on
R^3 x S^3. Exp/Log are scipy's ``Rotation`` (rotation vectors, quaternions scalar last), so the
quaternion algebra is not taskseq's either.
"""

import numpy as np
from scipy.linalg import solve_triangular
from scipy.spatial.transform import Rotation as R

EPS = np.finfo(float).eps
LN_2PI = np.log(2 * np.pi)


def log_at(mu, q):
    """Log_mu(q) = rotation vector of q * mu^-1 (angle in [0, pi]); q (n, 4) or (4,)."""
    return (R.from_quat(q) * R.from_quat(mu).inv()).as_rotvec()


def exp_at(mu, xi):
    """Exp(xi) * mu as quaternions."""
    return (R.from_rotvec(xi) * R.from_quat(mu)).as_quat()


def canonical(q):
    q = np.array(q, dtype=float)
    return -q if q[3] < 0 else q


def chordal(q, w):
    ref = q[np.argmax(w)]
    s = np.where((q @ ref < 0)[:, None], -1.0, 1.0) * q
    m = (w[:, None] * s).sum(axis=0)
    return m / np.linalg.norm(m)


def karcher(q, w, start, tol=1e-12, max_iter=20):
    mu = start
    for _ in range(max_iter):
        step = (w[:, None] * log_at(mu, q)).sum(axis=0) / w.sum()
        mu = exp_at(mu, step)
        if np.linalg.norm(step) < tol:
            break
    return mu


def tangent(t, p, q, mt, mp, mq):
    return np.c_[t - mt, p - mp, log_at(mq, q)]


def fit_em(t, p, q, n_components, reg_covar=1e-6, tol=1e-3, max_iter=100):
    """EM with the `time` initialization (equal bins over t), scikit-learn's update order."""
    n, h = len(t), n_components
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    bins = np.minimum(np.floor((t - t.min()) / (t.max() - t.min()) * h).astype(int), h - 1)
    resp = np.eye(h)[bins]
    model = None

    def m_step(resp, prev_q):
        nk = resp.sum(axis=0) + 10 * EPS
        w = nk / nk.sum()
        mt = resp.T @ t / nk
        mp = resp.T @ p / nk[:, None]
        mq, covs = [], []
        for k in range(h):
            start = chordal(q, resp[:, k]) if prev_q is None else prev_q[k]
            m = karcher(q, resp[:, k], start)
            u = tangent(t, p, q, mt[k], mp[k], m)
            covs.append((resp[:, k, None] * u).T @ u / nk[k] + reg_covar * np.eye(7))
            mq.append(m)
        return w, mt, mp, np.array(mq), np.array(covs)

    def e_step(model):
        w, mt, mp, mq, covs = model
        lp = np.empty((n, h))
        for k in range(h):
            L = np.linalg.cholesky(covs[k])
            y = solve_triangular(L, tangent(t, p, q, mt[k], mp[k], mq[k]).T, lower=True)
            lp[:, k] = np.log(w[k]) - 0.5 * (7 * LN_2PI + (y * y).sum(axis=0)) - np.log(np.diag(L)).sum()
        m = lp.max(axis=1, keepdims=True)
        lse = m[:, 0] + np.log(np.exp(lp - m).sum(axis=1))
        return lse.mean(), np.exp(lp - lse[:, None])

    model = m_step(resp, None)
    prev, n_iter = -np.inf, 0
    for it in range(1, max_iter + 1):
        lb, resp = e_step(model)
        model = m_step(resp, model[3])
        n_iter = it
        if abs(lb - prev) < tol:
            break
        prev = lb
    w, mt, mp, mq, covs = model
    return dict(weights=w, means_t=mt, means_p=mp, means_q=np.array([canonical(m) for m in mq]),
                covariances=covs, n_iter=n_iter, lower_bound=lb)


def left_jacobian_inv(phi):
    th = np.linalg.norm(phi)
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    c = 1 / 12 + th**2 / 720 if th < 1e-4 else 1 / th**2 - (1 + np.cos(th)) / (2 * th * np.sin(th))
    return np.eye(3) - 0.5 * K + c * K @ K


def gmr(weights, means_t, means_p, means_q, covariances, tq):
    """Per query time: condition each component in its tangent space, Karcher-combine."""
    h = len(weights)
    out_p, out_q, out_c = [], [], []
    for t in np.atleast_1d(tq):
        lw = np.array([np.log(weights[k]) - 0.5 * (LN_2PI + np.log(covariances[k][0, 0]))
                       - 0.5 * (t - means_t[k]) ** 2 / covariances[k][0, 0] for k in range(h)])
        w = np.exp(lw - lw.max())
        w /= w.sum()
        ps, qs, cs = [], [], []
        for k in range(h):
            S = covariances[k]
            m = S[1:, 0] / S[0, 0] * (t - means_t[k])
            ps.append(means_p[k] + m[:3])
            qs.append(exp_at(means_q[k], m[3:]))
            cs.append(S[1:, 1:] - np.outer(S[1:, 0], S[0, 1:]) / S[0, 0])
        ps, qs = np.array(ps), np.array(qs)
        pbar = w @ ps
        qbar = karcher(qs, w, qs[np.argmax(w)])
        cov = np.zeros((6, 6))
        for k in range(h):
            d = np.r_[ps[k] - pbar, log_at(qbar, qs[k])]
            T = np.eye(6)
            T[3:, 3:] = left_jacobian_inv(d[3:])
            cov += w[k] * (T @ cs[k] @ T.T + np.outer(d, d))
        out_p.append(pbar)
        out_q.append(canonical(qbar))
        out_c.append(cov)
    return np.array(out_p), np.array(out_q), np.array(out_c)


def product(positions, quaternions, covariances, weights, tol=1e-12, max_iter=30):
    """Gauss-Newton for min sum_k pi_k |[p - p_k; Log_{q_k}(q)]|^2_{Lambda_k} at one step."""
    act = [k for k in range(len(weights)) if weights[k] > 0]
    lam = [np.linalg.inv(covariances[k]) for k in act]
    Lam = sum(weights[k] * l for k, l in zip(act, lam))
    S = np.linalg.inv(Lam)
    k0 = int(np.argmax(weights))
    p, q = positions[k0].copy(), quaternions[k0].copy()
    for it in range(1, max_iter + 1):
        g = sum(weights[k] * l @ np.r_[positions[k] - p, log_at(q, quaternions[k])] for k, l in zip(act, lam))
        delta = S @ g
        p = p + delta[:3]
        q = exp_at(q, delta[3:])
        if np.linalg.norm(delta) < tol:
            break
    return p, canonical(q), S, it
