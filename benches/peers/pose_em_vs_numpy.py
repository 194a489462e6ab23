"""Manifold EM (R x R^3 x S^3, docs/METHOD.md 7.2): taskseq's PoseMixture against a vectorized
numpy implementation of the same iteration from the same (time) initialization. The peer is the
test suite's reference (tests/python/pose_reference.py) with its scipy `Rotation` log/exp maps
swapped for quaternion arithmetic on numpy arrays (Hamilton products and `arctan2` over all
samples at once, no per-call object construction), the fastest plain-numpy form we know; the
script first checks that both give the same model. Both run a fixed number of iterations
(tol = 0), so they do the same work. Prints the ratio numpy / taskseq. taskseq runs its E-step
(over sample blocks) and M-step (over components) on rayon's pool, 2 threads on this machine;
`RAYON_NUM_THREADS=1` gives the single-threaded ratio (numpy's elementwise operations are
single-threaded either way).

    .venv/bin/python benches/peers/pose_em_vs_numpy.py
"""

import pathlib
import sys

import numpy as np
from scipy.spatial.transform import Rotation as R

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "tests" / "python"))

import taskseq  # noqa: E402
import pose_reference as ref  # noqa: E402
from common import median_time, report  # noqa: E402


def data(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.tile(np.linspace(0, 2, n // 5), 5)
    p = np.c_[0.2 * t, 0.05 * np.sin(2 * t), 0.3 - 0.02 * t**2] + 0.002 * rng.standard_normal((len(t), 3))
    rv = np.c_[0.3 * t, -0.2 * t**2, 0.6 * np.sin(t)] + 0.01 * rng.standard_normal((len(t), 3))
    q = (R.from_rotvec(rv) * R.from_rotvec([0.4, -0.3, 1.2])).as_quat()
    return t, p, q


def np_log_at(mu, q):
    """Rotation vectors of q * mu^-1 over rows (hemisphere w >= 0), on numpy arrays."""
    mx, my, mz, mw = -mu[0], -mu[1], -mu[2], mu[3]
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rw = w * mw - x * mx - y * my - z * mz
    rx = w * mx + x * mw + y * mz - z * my
    ry = w * my - x * mz + y * mw + z * mx
    rz = w * mz + x * my - y * mx + z * mw
    sgn = np.where(rw < 0, -1.0, 1.0)
    v = np.stack([rx, ry, rz], axis=-1) * sgn[..., None]
    s = np.linalg.norm(v, axis=-1)
    f = np.where(s < 1e-8, 2.0 / np.abs(rw), 2.0 * np.arctan2(s, np.abs(rw)) / np.maximum(s, 1e-300))
    return v * f[..., None]


def np_exp_at(mu, xi):
    th = np.linalg.norm(xi)
    h = 0.5 * th
    v = xi * (np.sin(h) / th if th > 0 else 0.5)
    x, y, z, w = v[0], v[1], v[2], np.cos(h)
    bx, by, bz, bw = mu
    return np.array([w * bx + x * bw + y * bz - z * by, w * by - x * bz + y * bw + z * bx,
                     w * bz + x * by - y * bx + z * bw, w * bw - x * bx - y * by - z * bz])


def main():
    import os
    print(f"taskseq threads: {os.environ.get('RAYON_NUM_THREADS', os.cpu_count())}")
    t, p, q = data(1000)
    slow = ref.fit_em(t, p, q, 5, tol=0.0, max_iter=5)
    ref.log_at, ref.exp_at = np_log_at, np_exp_at
    fast = ref.fit_em(t, p, q, 5, tol=0.0, max_iter=5)
    ours = taskseq.PoseMixture(5, init_params="time", tol=0.0, max_iter=5).fit(t, p, q)
    for name in ("means_q", "covariances"):
        assert np.abs(fast[name] - slow[name]).max() < 1e-9, name
        assert np.abs(getattr(ours, name + "_") - fast[name]).max() < 1e-9, name

    iters = 20
    for n, h in [(1000, 5), (5000, 5), (5000, 10)]:
        t, p, q = data(n)
        pm = taskseq.PoseMixture(h, init_params="time", tol=0.0, max_iter=iters)
        ours = median_time(lambda: pm.fit(t, p, q), repeat=5)
        peer = median_time(lambda: ref.fit_em(t, p, q, h, tol=0.0, max_iter=iters), repeat=3, min_time=0.0)
        report(f"pose EM n={n} H={h} ({iters} iterations)", ours, peer, "numpy")


if __name__ == "__main__":
    main()
