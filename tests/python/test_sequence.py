"""The learned task sequence (docs/METHOD.md 12): switch times found from generated whole-sequence
demonstrations, the forward-backward and one EM step against an independent numpy HSMM
(tests/python/hsmm_reference.py, written from the equations), and bad input refused."""

import numpy as np
import pytest

import hsmm_reference as ref
import taskseq
from sequence_data import DT, demonstrations, switch_error


@pytest.mark.parametrize("n_tasks, count", [(2, 5), (3, 10), (4, 6)])
def test_switch_times_are_found_within_2_percent(n_tasks, count):
    data = demonstrations(count, n_tasks, seed=n_tasks)
    model = taskseq.SequenceModel(n_tasks).fit([(t, X) for t, X, _ in data])
    err = switch_error(model.switch_times_, [s for _, _, s in data], [len(t) * DT for t, _, _ in data])
    print(f"K = {n_tasks}, {count} demonstrations: switch error {100 * err:.3f} % of the duration")
    assert err <= 0.005  # the issue asks 2 %; this guards what is reached (0.05-0.1 %)
    for (t, X, _), found in zip(data, model.switch_times_):
        labels = model.predict(t, X)
        assert (np.diff(labels) >= 0).all() and labels[0] == 0 and labels[-1] == n_tasks - 1
        np.testing.assert_array_equal(t[np.flatnonzero(np.diff(labels)) + 1], found)
    pi = model.activations(np.arange(0, model.duration_, DT))
    np.testing.assert_allclose(pi.sum(axis=1), 1.0, atol=1e-12)
    assert pi.shape[1] == n_tasks


def small_model(kind):
    """A model fitted to three short demonstrations of two tasks, two states each."""
    data = demonstrations(3, 2, seed=11, noise=2e-2)
    demos = [(t[::8], X[::8, :2]) for t, X, _ in data]  # 0.08 s steps, ~120 samples, D = 2
    model = taskseq.SequenceModel(2, states_per_task=2, duration=kind, reg_covar=1e-4).fit(demos)
    return model, demos


def reference_tables(model, kind):
    """The model's parameters in the reference's form."""
    logP = np.stack([ref.duration_logpmf(kind, mu, sigma, model._inner.dt, model._inner.d_max)
                     for mu, sigma, _, _ in model._inner.durations])
    return logP


@pytest.mark.parametrize("kind", ["gaussian", "lognormal"])
def test_forward_backward_and_viterbi_equal_an_independent_numpy_hsmm(kind):
    model, demos = small_model(kind)
    logP = reference_tables(model, kind)
    for t, X in demos:
        logE = ref.log_emissions(X, model.means_, model.covariances_)
        logL, gamma, _ = ref.forward_backward(logE, logP)
        assert abs(model.score(t, X) - logL) <= 1e-9 * abs(logL)
        np.testing.assert_allclose(model.predict_proba(t, X), gamma, rtol=0, atol=1e-9)
        starts, _ = ref.viterbi(logE, logP)
        assert list(model._inner.segment_states(t, X)) == list(starts)


@pytest.mark.parametrize("kind", ["gaussian", "lognormal"])
def test_one_em_step_equals_the_reference_updates(kind):
    """From the documented start (equal split; spread at least a quarter of the mean), one
    E-step and M-step by the reference give the model after one iteration."""
    data = demonstrations(3, 2, seed=5, noise=2e-2)
    demos = [(t[::8], X[::8, :2]) for t, X, _ in data]
    reg, S = 1e-4, 2
    model = taskseq.SequenceModel(2, states_per_task=1, duration=kind, reg_covar=reg, max_iter=1).fit(demos)
    dt, d_max = model._inner.dt, max(len(t) for t, _ in demos)
    # The start: each demonstration cut into S equal parts.
    cuts = [[s * len(t) // S for s in range(S)] + [len(t)] for t, _ in demos]
    means, covs, mus, sigmas = [], [], [], []
    for s in range(S):
        rows = np.concatenate([X[c[s]:c[s + 1]] for (_, X), c in zip(demos, cuts)])
        means.append(rows.mean(axis=0))
        covs.append(np.cov(rows.T, bias=True) + reg * np.eye(2))
        lengths = np.array([(c[s + 1] - c[s]) * dt for c in cuts])
        y = lengths if kind == "gaussian" else np.log(lengths)
        mu, sd = y.mean(), y.std()
        floor = dt if kind == "gaussian" else dt / np.exp(mu)
        sd = max(sd, floor)
        sd = max(sd, 0.25 * mu if kind == "gaussian" else 0.25)
        mus.append(mu)
        sigmas.append(sd)
    logP = np.stack([ref.duration_logpmf(kind, m, s, dt, d_max) for m, s in zip(mus, sigmas)])
    gammas, eta = [], np.zeros((S, d_max))
    for _, X in demos:
        _, g, e = ref.forward_backward(ref.log_emissions(X, np.array(means), np.array(covs)), logP)
        gammas.append(g)
        eta += e
    m, c, mu, sigma = ref.m_step([X for _, X in demos], gammas, eta, kind, dt, reg)
    np.testing.assert_allclose(model.means_, m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(model.covariances_, c, rtol=0, atol=1e-9)
    got = np.array([(a, b) for a, b, _, _ in model._inner.durations])
    np.testing.assert_allclose(got[:, 0], mu, rtol=1e-9)
    np.testing.assert_allclose(got[:, 1], sigma, rtol=1e-9)


def test_bad_input_is_refused_naming_the_demonstration():
    data = demonstrations(3, 3, seed=2)
    demos = [(t, X) for t, X, _ in data]
    with pytest.raises(ValueError, match=r"demos\[1\]"):
        taskseq.SequenceModel(3).fit([demos[0], (demos[1][0][:5], demos[1][1][:5])])
    bad = demos[2][1].copy()
    bad[7, 3] = np.nan
    with pytest.raises(ValueError, match=r"demos\[2\] X: value nan"):
        taskseq.SequenceModel(3).fit([demos[0], demos[1], (demos[2][0], bad)])
    with pytest.raises(ValueError, match="uniform"):
        t = demos[0][0].copy()
        t[10] += 0.004
        taskseq.SequenceModel(3).fit([(t, demos[0][1])])
    with pytest.raises(ValueError, match="n_tasks"):
        taskseq.SequenceModel(0)
    with pytest.raises(taskseq.NotFittedError):
        taskseq.SequenceModel(3).predict(*demos[0])
    # K larger than the data support: a demonstration too short for K tasks of 3 states.
    with pytest.raises(ValueError, match="cannot hold 40 tasks"):
        taskseq.SequenceModel(40).fit([(t[:200], X[:200]) for t, X in demos])


def test_on_clean_data_a_well_started_hmm_segments_about_as_well():
    """The baseline the ambiguous cases are measured against: hmmlearn's left-to-right HMM."""
    from sequence_data import hmm_switch_times

    data = demonstrations(10, 3, seed=3)
    demos = [(t, X) for t, X, _ in data]
    truth, durations = [s for _, _, s in data], [len(t) * DT for t, _, _ in data]
    hsmm = switch_error(taskseq.SequenceModel(3).fit(demos).switch_times_, truth, durations)
    hmm = switch_error(hmm_switch_times(demos, 3)[0], truth, durations)
    print(f"clean data, switch error: HSMM {100 * hsmm:.3f} %, well-started HMM {100 * hmm:.3f} %")
    assert hsmm <= 0.02 and hmm <= 0.05


AMBIGUOUS = {
    "a task much slower in one demonstration": dict(slow={1: 2.0}),
    "a pause mid-task, like the rests between tasks": dict(pause={1: 1.0}, rest=0.8),
    "two tasks through the same posture": dict(revisit=True),
}


@pytest.mark.parametrize("case", list(AMBIGUOUS))
def test_explicit_durations_earn_their_keep_where_the_features_are_ambiguous(case):
    """Switch-time error at least 30 % below the well-started HMM's, side by side."""
    from sequence_data import demonstration, hmm_switch_times

    rng = np.random.default_rng(len(case))
    kw = AMBIGUOUS[case]
    if "slow" in kw:  # one demonstration of eight is slow
        data = [demonstration(rng, 3) for _ in range(7)] + [demonstration(rng, 3, **kw)]
    else:
        data = [demonstration(rng, 3, **kw) for _ in range(8)]
    demos = [(t, X) for t, X, _ in data]
    truth, durations = [s for _, _, s in data], [len(t) * DT for t, _, _ in data]
    hsmm = switch_error(taskseq.SequenceModel(3).fit(demos).switch_times_, truth, durations)
    hmm = switch_error(hmm_switch_times(demos, 3)[0], truth, durations)
    print(f"{case}: switch error HSMM {100 * hsmm:.3f} %, well-started HMM {100 * hmm:.3f} % "
          f"({100 * (1 - hsmm / hmm):.0f} % lower)")
    assert hsmm <= 0.02 and hsmm <= 0.7 * hmm
