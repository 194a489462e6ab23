"""A port of libfranka's joint rate limiter (`limitRate`, src/rate_limiting.cpp) and the Panda's
published limits as it applies them: what a Franka accepts at 1 kHz. Used by
test_controller_rate.py, test_panda.py and scripts/panda_showcase.py."""

import numpy as np

# libfranka's joint limits for the Panda, as its rate limiter applies them: the published
# velocity, acceleration and jerk limits less kLimitEps = 1e-3 (rate_limiting.h).
LIMIT_EPS = 1e-3
V = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]) - LIMIT_EPS
A = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]) - LIMIT_EPS
J = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]) - LIMIT_EPS
LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
DT = 1e-3


def limit_rate(max_v, max_a, max_j, commanded, last_q, last_v, last_a):
    """libfranka's `limitRate` for joint positions (rate_limiting.cpp), ported: the commanded
    velocity by a backward difference, its jerk limited, then its acceleration limited to what
    can still brake before the velocity limit."""
    v_cmd = (commanded - last_q) / DT
    jerk = ((v_cmd - last_v) / DT - last_a) / DT
    a = last_a + np.clip(jerk, -max_j, max_j) * DT
    safe_max = np.minimum((max_j / max_a) * (max_v - last_v), max_a)
    safe_min = np.maximum((max_j / max_a) * (-max_v - last_v), -max_a)
    v = last_v + np.clip(a, safe_min, safe_max) * DT
    return last_q + v * DT


def franka_stream(q):
    """The positions a Franka would execute for the commanded stream `q` (K, 7): libfranka's
    limiter applied sample by sample, its state the last limited command (at rest before)."""
    out = np.empty_like(q)
    last_q, last_v, last_a = q[0].copy(), np.zeros(7), np.zeros(7)
    for k in range(len(q)):
        limited = limit_rate(V, A, J, q[k], last_q, last_v, last_a)
        v = (limited - last_q) / DT
        last_a = (v - last_v) / DT
        last_q, last_v = limited, v
        out[k] = limited
    return out


def backward_rates(q):
    """Velocity, acceleration and jerk by backward differences, the arm at rest before."""
    padded = np.vstack([q[:1], q[:1], q[:1], q])
    v = np.diff(padded, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    return v[2:], a[1:], j


def assert_within_limits(q):
    v, a, j = backward_rates(q)
    assert np.all(q >= LOWER) and np.all(q <= UPPER)
    tol = 1e-9
    assert np.all(np.abs(v) <= V * (1 + tol)), np.max(np.abs(v) / V)
    assert np.all(np.abs(a) <= A * (1 + tol)), np.max(np.abs(a) / A)
    assert np.all(np.abs(j) <= J * (1 + tol) + 1e-4), np.max(np.abs(j) / J)
