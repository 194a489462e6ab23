"""EM: taskseq.GaussianMixture against scikit-learn on the same data and initialization, one thread.

Both start from the same weights/means/precisions (the `time` initialization, computed here in
numpy) and run with the same tol and max_iter; the script checks they reach the same parameters
and iteration count, then prints the median fit time of each and the ratio.

    python benches/peers/em_vs_sklearn.py
"""

import numpy as np
from sklearn.mixture import GaussianMixture as SkGMM
from threadpoolctl import threadpool_limits

import taskseq
from common import demos, median_time, report


def time_init(X, h, reg=1e-6):
    t = X[:, 0]
    bins = np.minimum(((t - t.min()) / (t.max() - t.min()) * h).astype(int), h - 1)
    w = np.array([np.mean(bins == k) for k in range(h)])
    mu = np.array([X[bins == k].mean(axis=0) for k in range(h)])
    prec = np.array([np.linalg.inv(np.cov(X[bins == k].T, bias=True) + reg * np.eye(X.shape[1])) for k in range(h)])
    return w, mu, prec


def main():
    cart, joint = demos("pick_and_place")
    with threadpool_limits(limits=1):
        for name, X in [("EM fit 5000 x 4, H = 5", cart), ("EM fit 5000 x 11, H = 5", joint)]:
            w, mu, prec = time_init(X, 5)
            kw = dict(n_components=5, tol=1e-3, max_iter=100, weights_init=w, means_init=mu, precisions_init=prec)
            sk = SkGMM(**kw).fit(X)
            ours = taskseq.GaussianMixture(**kw).fit(X)
            assert ours.n_iter_ == sk.n_iter_, (ours.n_iter_, sk.n_iter_)
            assert np.allclose(ours.means_, sk.means_, atol=1e-8)
            t_ours = median_time(lambda: taskseq.GaussianMixture(**kw).fit(X))
            t_sk = median_time(lambda: SkGMM(**kw).fit(X))
            report(f"{name} ({sk.n_iter_} iterations)", t_ours, t_sk, "scikit-learn")
            kw100 = {**kw, "tol": 0.0}
            t_ours = median_time(lambda: taskseq.GaussianMixture(**kw100).fit(X))
            t_sk = median_time(lambda: SkGMM(**kw100).fit(X))
            report(f"{name} (100 iterations, tol = 0)", t_ours, t_sk, "scikit-learn")


if __name__ == "__main__":
    main()
