"""Whole-sequence demonstrations made from known switch times, for the sequence model's tests.

A demonstration performs K tasks in order; each task has its own character (a straight reach, a
wipe that oscillates, a slow place, a lift) and a nominal duration, scaled per demonstration by a
factor drawn in [1 - warp, 1 + warp]. The features are the hand position (3) and ten joint-like
channels, moving at a steady pace from waypoint to waypoint with uniform noise; the truth is the
time each task starts.
"""

import numpy as np

DT = 0.01
DIM = 13
#: Nominal durations (s) and the character of each task, in order of use.
TASKS = [(4.0, "reach"), (6.0, "wipe"), (5.0, "place"), (3.5, "lift")]


def waypoints(k: int) -> np.ndarray:
    """The K + 1 waypoints the tasks move between (deterministic)."""
    return np.array([[((i * 7 + j * 3) % 5) * 0.1 - 0.2 for j in range(DIM)] for i in range(k + 1)])


def demonstration(rng: np.random.Generator, n_tasks: int = 3, warp: float = 0.2, noise: float = 1e-3,
                  slow: dict = None, pause: dict = None, rest: float = 0.0,
                  revisit: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One demonstration: (t, X, switch times). `slow` maps a task index to an extra duration
    factor; `pause` maps a task index to seconds the hand rests at the middle of that task;
    `rest` is the seconds it rests at the end of every task (part of that task); `revisit`
    sends the last task back through the posture where the first one ended."""
    moving = np.array([TASKS[k][0] * rng.uniform(1 - warp, 1 + warp) * (slow or {}).get(k, 1.0)
                       for k in range(n_tasks)])
    held = np.array([(pause or {}).get(k, 0.0) + rest for k in range(n_tasks)])
    durations = moving + held
    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    n = int(round(durations.sum() / DT))
    t = np.arange(n) * DT
    w = waypoints(n_tasks)
    if revisit and n_tasks >= 3:
        w[n_tasks - 1] = w[1] + 0.3 * (w[n_tasks] - w[1])
    X = np.empty((n, DIM))
    for i, ti in enumerate(t):
        k = min(int(np.searchsorted(starts, ti, side="right")) - 1, n_tasks - 1)
        local = ti - starts[k]
        mid, p = 0.5 * moving[k], (pause or {}).get(k, 0.0)
        # The motion's own clock: halted during the pause, and after the end.
        clock = local if local < mid else (mid if local < mid + p else local - p)
        s = np.clip(clock / moving[k], 0.0, 1.0)
        X[i] = w[k] + s * (w[k + 1] - w[k])
        if TASKS[k][1] == "wipe":
            X[i, :3] += 0.05 * np.sin(2 * np.pi * 1.5 * min(clock, moving[k]))
        if TASKS[k][1] == "lift":
            X[i, 2] += 0.08 * np.sin(np.pi * s)
    X += noise * rng.uniform(-1, 1, X.shape)
    return t, X, starts[1:]


def demonstrations(count: int, n_tasks: int = 3, seed: int = 0, **kw) -> list:
    """`count` demonstrations (t, X, switch times)."""
    rng = np.random.default_rng(seed)
    return [demonstration(rng, n_tasks, **kw) for _ in range(count)]


def switch_error(found: list, truth: list, durations: list) -> float:
    """Mean absolute switch-time error relative to the mean duration."""
    err = np.mean([abs(a - b) for f, tr in zip(found, truth) for a, b in zip(f, tr)])
    return float(err / np.mean(durations))


def hmm_switch_times(demos, n_tasks: int, states_per_task: int = 3, seed: int = 0) -> tuple[list, object]:
    """The switch times a well-started left-to-right Gaussian HMM (hmmlearn) finds: means and
    covariances start from an equal split of each demonstration, self-transitions from the
    states' mean length; Baum-Welch keeps the left-to-right zeros. Returns them and the model."""
    from hmmlearn.hmm import GaussianHMM

    S = n_tasks * states_per_task
    X = np.concatenate([x for _, x in demos])
    lengths = [len(x) for _, x in demos]
    parts = [[x[s * len(x) // S:(s + 1) * len(x) // S] for s in range(S)] for _, x in demos]
    means = np.array([np.concatenate([p[s] for p in parts]).mean(axis=0) for s in range(S)])
    covs = np.array([np.cov(np.concatenate([p[s] for p in parts]).T) + 1e-6 * np.eye(X.shape[1]) for s in range(S)])
    stay = 1.0 - S / np.mean(lengths)
    trans = np.zeros((S, S))
    for s in range(S):
        trans[s, s] = stay if s < S - 1 else 1.0
        if s < S - 1:
            trans[s, s + 1] = 1.0 - stay
    hmm = GaussianHMM(S, covariance_type="full", init_params="", params="tmc", n_iter=100, tol=1e-4,
                      random_state=seed, min_covar=1e-6)
    hmm.startprob_ = np.eye(S)[0]
    hmm.transmat_ = trans
    hmm.means_ = means
    hmm.covars_ = covs
    hmm.fit(X, lengths)
    found = []
    for t, x in demos:
        states = hmm.predict(x)
        tasks = np.minimum(states // states_per_task, n_tasks - 1)
        # A task the HMM never reaches switches at the demonstration's end.
        found.append([(t[np.argmax(tasks >= k)] if (tasks >= k).any() else t[-1]) - t[0] for k in range(1, n_tasks)])
    return found, hmm
