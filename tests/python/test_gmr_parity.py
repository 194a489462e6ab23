"""GMR parity with gmr's GMM.condition(...).to_mvn() and a vectorized numpy implementation, to 1e-9."""

import numpy as np
import pytest
from gmr import GMM as GmrGMM

import taskseq
from test_gmm_parity import trajectory_data


def numpy_gmr(weights, means, covs, x_in, in_dims):
    """Straight vectorized numpy GMR (centred covariance form)."""
    d = means.shape[1]
    i = np.array(in_dims)
    o = np.array([k for k in range(d) if k not in in_dims])
    s_ii = covs[:, i][:, :, i]
    s_oi = covs[:, o][:, :, i]
    s_oo = covs[:, o][:, :, o]
    gain = np.einsum("hab,hbc->hac", s_oi, np.linalg.inv(s_ii))
    cond = s_oo - np.einsum("hab,hcb->hac", gain, s_oi)
    diff = x_in[:, None, :] - means[None, :, i]
    sol = np.einsum("hab,thb->tha", np.linalg.inv(s_ii), diff)
    logw = np.log(weights) - 0.5 * np.einsum("tha,tha->th", diff, sol) - 0.5 * (len(i) * np.log(2 * np.pi) + np.linalg.slogdet(s_ii)[1])
    logw -= logw.max(axis=1, keepdims=True)
    w = np.exp(logw)
    w /= w.sum(axis=1, keepdims=True)
    m = means[None, :, o] + np.einsum("hab,thb->tha", gain, diff)
    mu = np.einsum("th,tha->ta", w, m)
    dm = m - mu[:, None, :]
    cov = np.einsum("th,hab->tab", w, cond) + np.einsum("th,tha,thb->tab", w, dm, dm)
    return mu, cov


@pytest.fixture(scope="module")
def fitted():
    X = trajectory_data(3, seed=3)
    return taskseq.GaussianMixture(5, init_params="time").fit(X), X


def test_gmr_matches_gmr_condition_to_mvn(fitted):
    g, _ = fitted
    peer = GmrGMM(n_components=5, priors=g.weights_, means=g.means_, covariances=g.covariances_)
    ts = np.linspace(-0.5, 5.5, 57)
    mean, cov = g.regress(ts, in_dims=(0,), cov_jitter=0.0)
    assert mean.shape == (57, 3) and cov.shape == (57, 3, 3)
    for k, t in enumerate(ts):
        mvn = peer.condition([0], np.array([t])).to_mvn()
        np.testing.assert_allclose(mean[k], mvn.mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cov[k], mvn.covariance, rtol=0, atol=1e-9)


def test_gmr_matches_numpy_with_two_input_dims(fitted):
    g, _ = fitted
    rng = np.random.default_rng(0)
    x_in = np.column_stack([rng.uniform(0, 5, 100), rng.uniform(-1, 1, 100)])
    mean, cov = g.regress(x_in, in_dims=(0, 2), cov_jitter=0.0)
    mu_np, cov_np = numpy_gmr(g.weights_, g.means_, g.covariances_, x_in, [0, 2])
    np.testing.assert_allclose(mean, mu_np, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cov, cov_np, rtol=0, atol=1e-9)


def test_default_jitter_is_added_to_the_diagonal(fitted):
    g, _ = fitted
    m0, c0 = g.regress([1.0], cov_jitter=0.0)
    m1, c1 = g.regress([1.0])
    np.testing.assert_allclose(c1 - c0, 1e-8 * np.eye(3)[None], atol=1e-15)
    np.testing.assert_array_equal(m0, m1)


def test_weights_stay_finite_far_from_the_data(fitted):
    g, _ = fitted
    mean, cov = g.regress([1e6, -1e6])
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
