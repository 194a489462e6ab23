"""A plan at a controller's rate: :meth:`PlanResult.resample` and its :class:`Resampled`."""

from __future__ import annotations

import json
import numbers
from typing import Any, Iterator, Mapping, Optional, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validation import _array


class Resampled:
    """``(t, q, qd, qdd)`` at the controller's rate, with what the resampling did.

    Unpacks (and indexes) as four arrays: ``t`` (K,) seconds from the start, ``q``, ``qd``, ``qdd`` (K, d)
    positions, velocities and accelerations (central differences of ``q``, the arm at rest before
    the first and after the last sample). The attributes say where the parts are:
    ``plan_start`` and ``plan_end`` (seconds: the approach ends and the stop begins there),
    ``approach_duration``, ``stop_duration``, ``plan_duration_nominal`` (the plan's duration
    divided by the speed), ``stretch_duration`` (what slowing down for the limits added) and
    ``stretches``: one dict per slowed part, ``start``, ``end`` (output seconds),
    ``plan_start``, ``plan_end`` (plan seconds), ``factor`` (its rate relative to the speed),
    ``limit`` (``"velocity"``, ``"acceleration"`` or ``"jerk"``) and ``joint``.
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]
    plan_start: float
    plan_end: float
    approach_duration: float
    stop_duration: float
    plan_duration_nominal: float
    stretch_duration: float
    stretches: list[dict[str, Any]]

    def __init__(self, t: NDArray[np.float64], q: NDArray[np.float64], qd: NDArray[np.float64],
                 qdd: NDArray[np.float64], report: Mapping[str, Any]) -> None:
        self.t, self.q, self.qd, self.qdd = t, q, qd, qdd
        for key in ("plan_start", "plan_end", "approach_duration", "stop_duration",
                    "plan_duration_nominal", "stretch_duration"):
            setattr(self, key, float(report[key]))
        self.stretches = list(report["stretches"])

    def __iter__(self) -> Iterator[NDArray[np.float64]]:
        return iter((self.t, self.q, self.qd, self.qdd))

    def __len__(self) -> int:
        return 4

    def __getitem__(self, i: int) -> NDArray[np.float64]:
        return (self.t, self.q, self.qd, self.qdd)[i]

    def __repr__(self) -> str:
        return (f"Resampled({len(self.t)} samples of {self.q.shape[1]} joints over {self.t[-1]:.3f} s: "
                f"approach {self.approach_duration:.3f} s, plan {self.plan_end - self.plan_start:.3f} s "
                f"({len(self.stretches)} stretch(es), +{self.stretch_duration:.3f} s), stop {self.stop_duration:.3f} s)")


def _positive(value: object, name: str, upper: Optional[float] = None) -> float:
    """A real number (not a bool) that is finite and > 0 (and <= `upper`)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        extra = ' or "max"' if upper is not None else ""
        raise ValueError(f"{name}: expected a number{extra}, got {type(value).__name__} {value!r}")
    v = float(value)
    if not (v > 0.0 and np.isfinite(v)) or (upper is not None and v > upper):
        bounds = f'in (0, {upper:g}] or "max"' if upper is not None else "a finite number > 0"
        raise ValueError(f"{name}: must be {bounds}, got {value!r}")
    return v


def _start(start: Union[None, Mapping[str, float], ArrayLike], names: Sequence[str]) -> Optional[list[float]]:
    """``start`` as one position per joint in chain order: None, ``{joint: position}`` naming
    every joint, or an array of shape (d,)."""
    if start is None:
        return None
    if isinstance(start, Mapping):
        unknown = sorted(set(start) - set(names))
        if unknown:
            raise ValueError(f"start: unknown joint {unknown[0]!r}; the joints are: {', '.join(names)}")
        missing = [n for n in names if n not in start]
        if missing:
            raise ValueError(f"start: no position for joint {missing[0]!r} (every joint needs one: {', '.join(names)})")
        return [float(_array([start[n]], f"start[{n!r}]", 1)[0]) for n in names]
    return [float(v) for v in _array(start, "start", 1, (len(names),))]


def resample(inner: Any, names: Sequence[str], rate: object, speed: object,
             start: Union[None, Mapping[str, float], ArrayLike]) -> Resampled:
    """Checks the arguments of :meth:`PlanResult.resample` and runs it on the compiled result."""
    r = _positive(rate, "rate")
    s = None if isinstance(speed, str) and speed == "max" else _positive(speed, "speed", 1.0)
    t, q, qd, qdd, report = inner.resample(r, s, _start(start, names))
    for a in (t, q, qd, qdd):
        a.flags.writeable = False
    return Resampled(t, q, qd, qdd, json.loads(report))
