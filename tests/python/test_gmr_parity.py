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


def test_regress_scalar_list_and_array_inputs_agree_with_numpy(fitted):
    g = fitted[0]
    ts = np.linspace(0.0, 1.0, 7)
    ref_mu, ref_cov = numpy_gmr(g.weights_, g.means_, g.covariances_, ts[:, None], [0])
    ref_cov = ref_cov + 1e-8 * np.eye(ref_cov.shape[1])
    for x in (ts, ts[:, None], list(ts), tuple(ts), np.asfortranarray(ts[:, None])):
        mu, cov = g.regress(x)
        np.testing.assert_allclose(mu, ref_mu, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cov, ref_cov, rtol=0, atol=1e-12)
    # Strided input (every other row) goes through the checked path.
    mu, _ = g.regress(np.repeat(ts, 2)[::2])
    np.testing.assert_allclose(mu, ref_mu, rtol=0, atol=1e-12)
    # A number: one Gaussian, without the query axis.
    for t in (0.3, np.float64(0.3), 0.3 * np.ones(())):
        mu, cov = g.regress(t)
        assert mu.shape == (g.means_.shape[1] - 1,) and cov.shape == (mu.size, mu.size)
        np.testing.assert_array_equal(mu, g.regress(np.array([0.3]))[0][0])


def test_regress_rebuilds_its_model_when_the_parameters_change(fitted):
    import copy
    import pickle

    g = copy.deepcopy(fitted[0])
    ts = np.linspace(0.0, 1.0, 5)
    before, _ = g.regress(ts)
    # The fitted arrays are read-only once regress compiled them: no silent in-place change.
    with pytest.raises(ValueError, match="read-only"):
        g.means_[0, 1] += 1.0
    # Assigning new parameters is seen at the next call.
    means = g.means_.copy()
    means[:, 1:] += 0.5
    g.means_ = means
    after, _ = g.regress(ts)
    np.testing.assert_allclose(after, before + 0.5, rtol=0, atol=1e-12)
    # Other in_dims / cov_jitter are other models, not stale ones.
    _, c0 = g.regress(ts, cov_jitter=0.0)
    _, c1 = g.regress(ts, cov_jitter=1e-3)
    np.testing.assert_allclose(c1 - c0, np.broadcast_to(1e-3 * np.eye(c0.shape[1]), c0.shape), rtol=0, atol=1e-12)
    # Pickling skips the compiled cache; the copy regresses the same.
    back = pickle.loads(pickle.dumps(g))
    np.testing.assert_array_equal(back.regress(ts)[0], after)
    # Refitting replaces the arrays, so the cache follows.
    X = np.column_stack([np.linspace(0, 1, 200), np.sin(np.linspace(0, 3, 200)), np.cos(np.linspace(0, 3, 200))])
    g2 = taskseq.GaussianMixture(2, init_params="time").fit(X)
    m1, _ = g2.regress(ts)
    g2.fit(X[::-1].copy())
    np.testing.assert_allclose(g2.regress(ts)[0], numpy_gmr(g2.weights_, g2.means_, g2.covariances_, ts[:, None], [0])[0],
                               rtol=0, atol=1e-12)


def test_regress_input_errors_name_the_argument(fitted):
    g = fitted[0]
    with pytest.raises(ValueError, match=r"X_in: value nan at index \(2,\) is not finite"):
        g.regress(np.array([0.1, 0.2, np.nan]))
    with pytest.raises(ValueError, match=r"X_in: value inf is not finite"):
        g.regress(float("inf"))
    with pytest.raises(ValueError, match=r"X_in: value -inf at index \(1, 0\) is not finite"):
        g.regress(np.array([[0.1], [-np.inf]]))
    with pytest.raises(ValueError, match=r"X_in: expected an array of shape \(T, 1\)"):
        g.regress(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="cov_jitter"):
        g.regress([0.1], cov_jitter=-1.0)
