"""EM parity with scikit-learn: same initial weights/means/precisions -> same fit to 1e-8."""

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture as SkGMM

import taskseq


def trajectory_data(d_out: int, n_demos: int = 5, n: int = 300, seed: int = 0) -> np.ndarray:
    """Demonstration-like data: time column plus smooth outputs with per-demo variability."""
    rng = np.random.default_rng(seed)
    rows = []
    t = np.linspace(0.0, 5.0, n)
    for _ in range(n_demos):
        phase = rng.normal(0, 0.1, d_out)
        amp = 1.0 + rng.normal(0, 0.05, d_out)
        y = amp * np.sin(t[:, None] * (0.5 + 0.2 * np.arange(d_out)) + phase) + rng.normal(0, 0.01, (n, d_out))
        rows.append(np.column_stack([t, y]))
    return np.vstack(rows)


def blob_data(d: int, h: int, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 3, (h, d))
    labels = rng.integers(0, h, n)
    a = rng.normal(0, 0.5, (h, d, d))
    return centres[labels] + np.einsum("nij,nj->ni", a[labels], rng.normal(size=(n, d)))


def same_init(X: np.ndarray, h: int, seed: int):
    """An initialization both libraries accept: a few k-means-free responsibilities from random points."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(X), h, replace=False)
    means = X[idx] + 0.01
    cov = np.cov(X.T) + 1e-3 * np.eye(X.shape[1])
    prec = np.linalg.inv(cov)
    return np.full(h, 1.0 / h), means, np.stack([prec] * h)


CASES = [
    ("trajectory_D4", lambda: trajectory_data(3), 5),
    ("trajectory_D11", lambda: trajectory_data(10, seed=1), 5),
    ("blobs_D2", lambda: blob_data(2, 3, 600, 2), 3),
    ("blobs_D6", lambda: blob_data(6, 4, 2000, 3), 4),
    # Above the vectorized kernel's largest dimension (16): the blocked-matrix-product path.
    ("blobs_D20", lambda: blob_data(20, 3, 1500, 4), 3),
]


@pytest.mark.parametrize("name,make,h", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("tol,max_iter", [(1e-3, 100), (1e-6, 500)])
def test_same_init_em_reproduces_scikit_learn(name, make, h, tol, max_iter):
    X = make()
    w0, m0, p0 = same_init(X, h, 7)
    kw = dict(n_components=h, covariance_type="full", tol=tol, max_iter=max_iter, reg_covar=1e-6,
              weights_init=w0, means_init=m0, precisions_init=p0)
    sk = SkGMM(**kw).fit(X)
    ours = taskseq.GaussianMixture(**kw).fit(X)
    assert ours.n_iter_ == sk.n_iter_
    assert ours.converged_ == sk.converged_
    np.testing.assert_allclose(ours.weights_, sk.weights_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ours.means_, sk.means_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ours.covariances_, sk.covariances_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ours.precisions_cholesky_, sk.precisions_cholesky_, rtol=1e-8, atol=1e-8)
    assert abs(ours.score(X) - sk.score(X)) < 1e-8
    assert abs(ours.lower_bound_ - sk.lower_bound_) < 1e-8
    np.testing.assert_allclose(ours.score_samples(X), sk.score_samples(X), rtol=0, atol=1e-8)
    np.testing.assert_allclose(ours.predict_proba(X), sk.predict_proba(X), rtol=0, atol=1e-8)
    assert abs(ours.bic(X) - sk.bic(X)) < 1e-6 * abs(sk.bic(X))
    assert abs(ours.aic(X) - sk.aic(X)) < 1e-6 * abs(sk.aic(X))


def test_partial_user_init_fits_at_least_as_well_as_scikit_learn():
    """Only means_init given: both derive weights and covariances from k-means hard labels, whose random
    streams differ, so the fits are compared by score, not parameter by parameter."""
    X = blob_data(3, 3, 900, 4)
    _, m0, _ = same_init(X, 3, 1)
    ours = taskseq.GaussianMixture(3, means_init=m0, max_iter=300, tol=1e-8, random_state=0).fit(X)
    sk = SkGMM(3, means_init=m0, max_iter=300, tol=1e-8, random_state=0).fit(X)
    assert ours.converged_
    assert ours.score(X) > sk.score(X) - 1e-3


def test_time_init_gives_ordered_components_on_trajectories():
    X = trajectory_data(3)
    g = taskseq.GaussianMixture(5, init_params="time").fit(X)
    assert g.converged_
    # In time order as fitted (not sorted here), and well apart.
    assert np.all(np.diff(g.means_[:, 0]) > 0.3), g.means_[:, 0]


@pytest.mark.parametrize("init", ["kmeans", "k-means++", "random", "random_from_data", "time"])
def test_every_init_fits_as_well_as_scikit_learn_kmeans(init):
    X = blob_data(2, 3, 900, 5)
    if init == "time":
        X = trajectory_data(2)
    sk = SkGMM(3, n_init=3, random_state=0, max_iter=500).fit(X)
    ours = taskseq.GaussianMixture(3, init_params=init, n_init=3, random_state=0, max_iter=500, tol=1e-6).fit(X)
    assert ours.score(X) > sk.score(X) - 0.05


def test_sample_has_the_mixture_moments():
    g = taskseq.GaussianMixture.from_params([0.3, 0.7], [[0.0, 0.0], [3.0, 1.0]],
                                            [np.eye(2) * 0.5, np.array([[1.0, 0.3], [0.3, 0.4]])])
    g.random_state = 3
    X, labels = g.sample(200_000)
    assert X.shape == (200_000, 2) and labels.shape == (200_000,)
    assert abs(np.mean(labels == 0) - 0.3) < 0.01
    np.testing.assert_allclose(X.mean(axis=0), [2.1, 0.7], atol=0.02)
