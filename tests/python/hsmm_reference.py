"""Independent numpy reference for a strictly left-to-right hidden semi-Markov model.

Model
-----
* S states visited in the fixed order 0..S-1, each exactly once.
* A demonstration has T samples x_0..x_{T-1} (rows of D features), uniform time step dt.
* A segmentation cuts [0, T) into S consecutive non-empty segments: state s covers the
  samples [tau_s, tau_{s+1}) with tau_0 = 0, tau_S = T and durations
  d_s = tau_{s+1} - tau_s, 1 <= d_s <= d_max.
* P(segmentation, data) = prod_s p_s(d_s) * prod_s prod_{u in segment s} N(x_u; mu_s, Sigma_s).
* Emissions are full-covariance Gaussians:
      ln N(x; mu, Sigma) = -0.5 (D ln(2 pi) + ln det Sigma + (x-mu)' Sigma^{-1} (x-mu)).
* Durations are discrete over d = 1..d_max:
      p_s(d) = f_s(d dt) / sum_{d'=1}^{d_max} f_s(d' dt),
  with f_s the normal density N(x; mu_s, sigma_s^2) ("gaussian") or the log-normal
  density exp(-(ln x - mu_s)^2 / (2 sigma_s^2)) / (x sigma_s sqrt(2 pi)) ("lognormal").
* Likelihood L = sum over all segmentations of P(segmentation, data).

Everything is computed in the log domain. The array conventions are
    logE : (T, S)      logE[u, s] = ln N(x_u; mu_s, Sigma_s)
    logP : (S, d_max)  logP[s, d-1] = ln p_s(d)

Run this file directly to check the recursions against brute-force enumeration.
"""

import itertools

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import logsumexp

LOG_2PI = np.log(2.0 * np.pi)


def _lse(values):
    """ln sum exp(values); -inf for an empty list or when every value is -inf."""
    values = np.asarray(values, dtype=float)
    if values.size == 0 or np.all(values == -np.inf):
        return -np.inf
    return float(logsumexp(values))


# --------------------------------------------------------------------------- durations


def duration_logpmf(kind, mu, sigma, dt, d_max):
    """ln p(d) for d = 1..d_max, returned as a (d_max,) array (index d-1).

    p(d) = f(d dt) / sum_{d'=1}^{d_max} f(d' dt), where f is
      "gaussian":  N(x; mu, sigma^2), x in seconds;
      "lognormal": exp(-(ln x - mu)^2 / (2 sigma^2)) / (x sigma sqrt(2 pi)).
    """
    x = np.arange(1, d_max + 1, dtype=float) * dt
    if kind == "gaussian":
        log_f = -0.5 * LOG_2PI - np.log(sigma) - (x - mu) ** 2 / (2.0 * sigma**2)
    elif kind == "lognormal":
        log_x = np.log(x)
        log_f = -0.5 * LOG_2PI - np.log(sigma) - log_x - (log_x - mu) ** 2 / (2.0 * sigma**2)
    else:
        raise ValueError(f"unknown duration kind {kind!r}")
    return log_f - logsumexp(log_f)


# --------------------------------------------------------------------------- emissions


def log_emissions(X, means, covs):
    """(T, S) array of ln N(x_u; mu_s, Sigma_s).

    ln N(x; mu, Sigma) = -0.5 (D ln(2 pi) + ln det Sigma + (x-mu)' Sigma^{-1} (x-mu)),
    evaluated through the Cholesky factor Sigma = L L'.
    X: (T, D), means: (S, D), covs: (S, D, D).
    """
    X = np.asarray(X, dtype=float)
    T, D = X.shape
    S = len(means)
    out = np.empty((T, S))
    for s in range(S):
        chol = np.linalg.cholesky(covs[s])
        log_det = 2.0 * np.sum(np.log(np.diag(chol)))
        z = solve_triangular(chol, (X - means[s]).T, lower=True)  # (D, T)
        mahalanobis = np.sum(z**2, axis=0)
        out[:, s] = -0.5 * (D * LOG_2PI + log_det + mahalanobis)
    return out


# --------------------------------------------------------------------------- inference


def _segment_logs(logE):
    """Cumulative sums C (T+1, S) with C[t, s] = sum_{u<t} logE[u, s].

    The emission log-density of state s over the samples [a, b) is C[b, s] - C[a, s].
    """
    T, S = logE.shape
    C = np.zeros((T + 1, S))
    C[1:] = np.cumsum(logE, axis=0)
    return C


def _forward(logE, logP):
    """alpha (S, T+1): alpha[s, t] = ln P(x_{<t}, state s ends exactly at t).

    "Ends at t" means the last sample of state s is t-1 (t is an exclusive end).
    alpha[0, t] = ln p_0(t) + sum_{u<t} logE[u, 0]                      (t <= d_max)
    alpha[s, t] = lse_d  alpha[s-1, t-d] + ln p_s(d) + sum_{u=t-d}^{t-1} logE[u, s]
    """
    T, S = logE.shape
    d_max = logP.shape[1]
    C = _segment_logs(logE)
    alpha = np.full((S, T + 1), -np.inf)
    for t in range(1, min(d_max, T) + 1):
        alpha[0, t] = logP[0, t - 1] + C[t, 0]
    for s in range(1, S):
        for t in range(1, T + 1):
            terms = []
            for d in range(1, min(d_max, t) + 1):
                prev = alpha[s - 1, t - d]
                if prev == -np.inf:
                    continue
                terms.append(prev + logP[s, d - 1] + C[t, s] - C[t - d, s])
            alpha[s, t] = _lse(terms)
    return alpha


def _backward(logE, logP):
    """beta (S, T+1): beta[s, t] = ln P(x_{>=t} | state s ends exactly at t).

    Given that state s ends at t, states s+1..S-1 must cover exactly [t, T).
    beta[S-1, T] = 0 and beta[S-1, t] = -inf for t < T;
    beta[s, t] = lse_d  ln p_{s+1}(d) + sum_{u=t}^{t+d-1} logE[u, s+1] + beta[s+1, t+d].
    """
    T, S = logE.shape
    d_max = logP.shape[1]
    C = _segment_logs(logE)
    beta = np.full((S, T + 1), -np.inf)
    beta[S - 1, T] = 0.0
    for s in range(S - 2, -1, -1):
        for t in range(0, T + 1):
            terms = []
            for d in range(1, min(d_max, T - t) + 1):
                nxt = beta[s + 1, t + d]
                if nxt == -np.inf:
                    continue
                terms.append(logP[s + 1, d - 1] + C[t + d, s + 1] - C[t, s + 1] + nxt)
            beta[s, t] = _lse(terms)
    return beta


def forward_backward(logE, logP):
    """Posterior quantities of the left-to-right HSMM.

    logE: (T, S) emission log-densities, logP: (S, d_max) duration log-pmfs.
    Returns (logL, gamma, eta):
      logL  = ln L = alpha[S-1, T];
      gamma (T, S): gamma[u, s] = P(sample u is in state s | data);
      eta (S, d_max): eta[s, d-1] = P(state s has duration d | data).
    The posterior of "state s occupies exactly [t, t+d)" is
      exp(start[s, t] + ln p_s(d) + sum_{u=t}^{t+d-1} logE[u, s] + beta[s, t+d] - logL),
    with start[0, 0] = 0 (start[0, t>0] = -inf) and start[s, t] = alpha[s-1, t] for s > 0.
    """
    logE = np.asarray(logE, dtype=float)
    logP = np.asarray(logP, dtype=float)
    T, S = logE.shape
    d_max = logP.shape[1]
    C = _segment_logs(logE)
    alpha = _forward(logE, logP)
    beta = _backward(logE, logP)
    logL = float(alpha[S - 1, T])
    if logL == -np.inf:
        raise ValueError("no segmentation has non-zero probability (need S <= T <= S*d_max)")

    gamma = np.zeros((T, S))
    eta = np.zeros((S, d_max))
    for s in range(S):
        # occupancy[t] accumulates +p at the segment start t and -p at its end t+d;
        # its running sum over t is then the probability that sample t is in state s.
        occupancy = np.zeros(T + 1)
        for t in range(T):
            if s == 0:
                log_start = 0.0 if t == 0 else -np.inf
            else:
                log_start = alpha[s - 1, t]
            if log_start == -np.inf:
                continue
            for d in range(1, min(d_max, T - t) + 1):
                log_post = (log_start + logP[s, d - 1] + C[t + d, s] - C[t, s]
                            + beta[s, t + d] - logL)
                if log_post == -np.inf:
                    continue
                p = np.exp(log_post)
                eta[s, d - 1] += p
                occupancy[t] += p
                occupancy[t + d] -= p
        gamma[:, s] = np.cumsum(occupancy)[:T]
    return logL, gamma, eta


def viterbi(logE, logP):
    """Most probable segmentation.

    Returns (starts, logp): starts[s] is the first sample index of state s
    (starts[0] = 0), logp the log of prod_s p_s(d_s) * prod_u N(x_u; mu_s(u), Sigma_s(u)).
    delta[s, t] is the max-product analogue of alpha[s, t]; back[s, t] stores the
    duration of state s achieving it.
    """
    logE = np.asarray(logE, dtype=float)
    logP = np.asarray(logP, dtype=float)
    T, S = logE.shape
    d_max = logP.shape[1]
    C = _segment_logs(logE)
    delta = np.full((S, T + 1), -np.inf)
    back = np.zeros((S, T + 1), dtype=int)
    for t in range(1, min(d_max, T) + 1):
        delta[0, t] = logP[0, t - 1] + C[t, 0]
        back[0, t] = t
    for s in range(1, S):
        for t in range(1, T + 1):
            for d in range(1, min(d_max, t) + 1):
                prev = delta[s - 1, t - d]
                if prev == -np.inf:
                    continue
                value = prev + logP[s, d - 1] + C[t, s] - C[t - d, s]
                if value > delta[s, t]:
                    delta[s, t] = value
                    back[s, t] = d
    logp = float(delta[S - 1, T])
    if logp == -np.inf:
        raise ValueError("no segmentation has non-zero probability (need S <= T <= S*d_max)")
    starts = [0] * S
    end = T
    for s in range(S - 1, -1, -1):
        starts[s] = int(end - back[s, end])
        end = starts[s]
    assert starts[0] == 0
    return starts, logp


# --------------------------------------------------------------------------- M-step


def m_step(demos, gammas, etas, kind, dt, reg_covar):
    """Re-estimate the parameters from the posteriors of several demonstrations.

    demos: list of (T_i, D) arrays; gammas: list of matching (T_i, S) arrays;
    etas: (S, d_max) eta summed over the demonstrations.
      means_s = sum_u gamma_us x_u / sum_u gamma_us                (all demos pooled)
      covs_s  = sum_u gamma_us (x_u - means_s)(x_u - means_s)' / sum_u gamma_us + reg_covar I
    Durations with weights w_d = eta_s(d):
      "gaussian":  mu = sum w d dt / sum w, var = sum w (d dt - mu)^2 / sum w,
                   sigma = max(sqrt(var), dt);
      "lognormal": the same on y = ln(d dt), sigma = max(sqrt(var_y), dt / exp(mu)).
    Returns (means (S, D), covs (S, D, D), mus (S,), sigmas (S,)).
    """
    X = np.concatenate([np.asarray(x, dtype=float) for x in demos], axis=0)
    G = np.concatenate([np.asarray(g, dtype=float) for g in gammas], axis=0)
    etas = np.asarray(etas, dtype=float)
    S = G.shape[1]
    D = X.shape[1]
    d_max = etas.shape[1]

    means = np.zeros((S, D))
    covs = np.zeros((S, D, D))
    for s in range(S):
        w = G[:, s]
        means[s] = w @ X / w.sum()
        diff = X - means[s]
        covs[s] = (w[:, None] * diff).T @ diff / w.sum() + reg_covar * np.eye(D)

    seconds = np.arange(1, d_max + 1, dtype=float) * dt
    mus = np.zeros(S)
    sigmas = np.zeros(S)
    for s in range(S):
        w = etas[s]
        if kind == "gaussian":
            y = seconds
        elif kind == "lognormal":
            y = np.log(seconds)
        else:
            raise ValueError(f"unknown duration kind {kind!r}")
        mu = np.sum(w * y) / np.sum(w)
        var = np.sum(w * (y - mu) ** 2) / np.sum(w)
        floor = dt if kind == "gaussian" else dt / np.exp(mu)
        mus[s] = mu
        sigmas[s] = max(np.sqrt(var), floor)
    return means, covs, mus, sigmas


# --------------------------------------------------------------------------- self-check


def _brute_force(logE, logP):
    """Enumerate every segmentation; return (logL, gamma, eta, best_starts, best_logp)."""
    T, S = logE.shape
    d_max = logP.shape[1]
    segmentations = []
    log_probs = []
    for cuts in itertools.combinations(range(1, T), S - 1):
        taus = (0,) + cuts + (T,)
        durations = np.diff(taus)
        if np.any(durations > d_max):
            continue
        lp = 0.0
        for s in range(S):
            lp += logP[s, durations[s] - 1] + logE[taus[s]:taus[s + 1], s].sum()
        segmentations.append(taus)
        log_probs.append(lp)
    log_probs = np.array(log_probs)
    logL = logsumexp(log_probs)
    gamma = np.zeros((T, S))
    eta = np.zeros((S, d_max))
    for taus, lp in zip(segmentations, log_probs):
        p = np.exp(lp - logL)
        for s in range(S):
            gamma[taus[s]:taus[s + 1], s] += p
            eta[s, taus[s + 1] - taus[s] - 1] += p
    best = int(np.argmax(log_probs))
    return logL, gamma, eta, [int(v) for v in segmentations[best][:S]], float(log_probs[best]), len(log_probs)


def _self_check():
    from scipy.stats import lognorm, multivariate_normal, norm

    rng = np.random.default_rng(0)
    T, S, D, dt = 8, 3, 2, 0.1
    tol = 1e-12

    # Emissions and duration pmfs against scipy.stats.
    X = rng.normal(size=(T, D))
    means = rng.normal(size=(S, D))
    A = rng.normal(size=(S, D, D))
    covs = A @ np.transpose(A, (0, 2, 1)) + 0.5 * np.eye(D)
    logE = log_emissions(X, means, covs)
    for s in range(S):
        ref = multivariate_normal(means[s], covs[s]).logpdf(X)
        assert np.allclose(logE[:, s], ref, atol=tol, rtol=0), "log_emissions"
    x = np.arange(1, 7) * dt
    ref = norm(0.3, 0.15).logpdf(x)
    assert np.allclose(duration_logpmf("gaussian", 0.3, 0.15, dt, 6), ref - logsumexp(ref), atol=tol)
    ref = lognorm(s=0.4, scale=np.exp(-1.2)).logpdf(x)
    assert np.allclose(duration_logpmf("lognormal", -1.2, 0.4, dt, 6), ref - logsumexp(ref), atol=tol)

    # Recursions against brute-force enumeration.
    n_cases = 0
    for kind in ("gaussian", "lognormal"):
        for d_max in (3, 4, 6, 10):  # 3 is tight (only d=3,3,2 perms), 10 > T
            for trial in range(3):
                X = rng.normal(size=(T, D)) * 2.0
                means = rng.normal(size=(S, D)) * 2.0
                A = rng.normal(size=(S, D, D))
                covs = A @ np.transpose(A, (0, 2, 1)) + 0.3 * np.eye(D)
                if kind == "gaussian":
                    mus = rng.uniform(0.1, 0.5, size=S)
                    sigmas = rng.uniform(0.05, 0.3, size=S)
                else:
                    mus = np.log(rng.uniform(0.1, 0.5, size=S))
                    sigmas = rng.uniform(0.2, 0.8, size=S)
                logE = log_emissions(X, means, covs)
                logP = np.stack([duration_logpmf(kind, mus[s], sigmas[s], dt, d_max)
                                 for s in range(S)])

                logL, gamma, eta = forward_backward(logE, logP)
                starts, logp = viterbi(logE, logP)
                bL, bgamma, beta_, bstarts, blogp, n_seg = _brute_force(logE, logP)

                assert abs(logL - bL) < tol, (kind, d_max, logL, bL)
                assert np.max(np.abs(gamma - bgamma)) < tol, (kind, d_max, "gamma")
                assert np.max(np.abs(eta - beta_)) < tol, (kind, d_max, "eta")
                assert starts == bstarts, (kind, d_max, starts, bstarts)
                assert abs(logp - blogp) < tol, (kind, d_max, logp, blogp)
                assert np.allclose(gamma.sum(axis=1), 1.0, atol=tol)
                assert np.allclose(eta.sum(axis=1), 1.0, atol=tol)
                n_cases += 1
                print(f"{kind:9s} d_max={d_max:2d} trial={trial} segmentations={n_seg:2d} "
                      f"logL={logL:.6f} viterbi={starts} ok")

    # M-step sanity: hard (one-hot) posteriors give plain sample statistics.
    X1, X2 = rng.normal(size=(5, D)), rng.normal(size=(4, D))
    g1 = np.eye(S)[[0, 0, 1, 2, 2]]
    g2 = np.eye(S)[[0, 1, 1, 2]]
    eta = np.zeros((S, 4))  # demo 1 durations (2, 1, 2), demo 2 durations (1, 2, 1)
    eta[0, [1, 0]] += 1
    eta[1, [0, 1]] += 1
    eta[2, [1, 0]] += 1
    m, c, mu, sg = m_step([X1, X2], [g1, g2], eta, "gaussian", dt, 1e-6)
    pooled0 = np.vstack([X1[:2], X2[:1]])
    assert np.allclose(m[0], pooled0.mean(axis=0), atol=tol)
    assert np.allclose(c[0], np.cov(pooled0.T, bias=True) + 1e-6 * np.eye(D), atol=tol)
    assert np.isclose(mu[1], 0.15) and np.isclose(sg[1], dt)  # std 0.05 floored at dt
    _, _, mu, sg = m_step([X1, X2], [g1, g2], eta, "lognormal", dt, 1e-6)
    y = np.log([0.2, 0.1])
    assert np.isclose(mu[0], y.mean()) and np.isclose(sg[0], max(y.std(), dt / np.exp(y.mean())))

    print(f"self-check passed: {n_cases} brute-force cases, tolerance {tol}")


if __name__ == "__main__":
    _self_check()
