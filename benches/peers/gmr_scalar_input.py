"""GMR on a scalar input (time), per call: taskseq's `regress` against a numpy GMR written for a
one-dimensional input, at D_out = 3, 4 and 10 and 10, 100, 1000 and 10 000 query times (issue #22).

With one input dimension the conditioning needs no solve: S_ii is a number, so the regression
coefficients are S_oi / S_ii and the responsibilities are one-dimensional normal densities, and the
moments are two einsums. That is the fastest plain-numpy GMR we know for this case (faster than
the general one in tests/python/test_gmr_parity.py); both sides run on one thread.

    python benches/peers/gmr_scalar_input.py
"""

import numpy as np
from threadpoolctl import threadpool_limits

import taskseq
from common import demos, median_time


def numpy_gmr_scalar(weights, means, covs, t, jitter=1e-8):
    """Conditional mean (T, D_out) and covariance (T, D_out, D_out) given dimension 0 = t (T,)."""
    mu_i, mu_o = means[:, 0], means[:, 1:]
    s_ii, s_oi, s_oo = covs[:, 0, 0], covs[:, 1:, 0], covs[:, 1:, 1:]
    gain = s_oi / s_ii[:, None]                                   # (H, D_out)
    s_cond = s_oo - gain[:, :, None] * s_oi[:, None, :]           # (H, D_out, D_out)
    d = t[:, None] - mu_i[None, :]                                # (T, H)
    logp = np.log(weights)[None, :] - 0.5 * (np.log(2 * np.pi * s_ii)[None, :] + d * d / s_ii[None, :])
    logp -= logp.max(axis=1, keepdims=True)
    h = np.exp(logp)
    h /= h.sum(axis=1, keepdims=True)                             # (T, H)
    mu_k = mu_o[None, :, :] + d[:, :, None] * gain[None, :, :]    # (T, H, D_out)
    mean = np.einsum("th,thd->td", h, mu_k)
    second = np.einsum("th,hde->tde", h, s_cond) + np.einsum("th,thd,the->tde", h, mu_k, mu_k)
    cov = second - mean[:, :, None] * mean[:, None, :]
    cov += jitter * np.eye(mu_o.shape[1])
    return mean, cov


def models():
    cart, joint = demos("pick_and_place")
    x4 = np.column_stack([cart, joint[:, 1]])                      # [t, x, y, z, q_0]: D_out = 4
    for name, X in [("D_out = 3", cart), ("D_out = 4", x4), ("D_out = 10", joint)]:
        yield name, taskseq.GaussianMixture(5, init_params="time", random_state=0).fit(X)


def main():
    print("| D_out | queries | taskseq regress [us] | scalar-input numpy [us] | ratio |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for name, g in models():
        w, m, c = g.weights_, g.means_, g.covariances_
        for n in (10, 100, 1000, 10000):
            ts = np.linspace(0, 15, n)
            mean, cov = g.regress(ts)
            mu_np, cov_np = numpy_gmr_scalar(w, m, c, ts)
            assert np.allclose(mean, mu_np, rtol=0, atol=1e-9), np.abs(mean - mu_np).max()
            assert np.allclose(cov, cov_np, rtol=0, atol=1e-9), np.abs(cov - cov_np).max()
            with threadpool_limits(limits=1):
                t_ours = median_time(lambda: g.regress(ts))
                t_np = median_time(lambda: numpy_gmr_scalar(w, m, c, ts))
            print(f"| {name[8:]} | {n} | {t_ours * 1e6:.1f} | {t_np * 1e6:.1f} | {t_np / t_ours:.1f}x |")


if __name__ == "__main__":
    main()
