"""A plan run on a robot, one control period at a time: :class:`Executor`."""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _taskseq
from ._planning import PlanResult


class Executor:
    """Runs a plan against the measured joint state at a control rate (docs/METHOD.md 11).

    ``start(q)`` joins the plan from where the arm is (at rest) by a time-optimal jerk-limited
    approach; each ``step(q)`` takes the measured posture and returns the positions to command
    for the next period. A step runs the plan's null-space IK from the measured posture toward
    the blended reference at the current phase, with the optimized null-space motion, and a
    per-joint filter keeps the commands inside the position, velocity, acceleration and jerk
    limits with continuous velocity and acceleration (:attr:`velocity`, :attr:`acceleration`).
    ``set_frame`` moves an object of a task-parameterized task while the arm runs; the new
    reference is computed in the background and blended in over ``executor.frame_blend_time``.
    The GIL is released during ``step``, which allocates nothing in the core.

    Parameters
    ----------
    result : PlanResult
        A plan with velocity and acceleration limits (``robot.velocity_limits`` or the URDF's,
        ``robot.acceleration_limits``; ``robot.jerk_limits`` optional).
    rate : float
        Control rate in Hz, in [1, 20000].

    Raises
    ------
    ValueError
        A bad rate, or a plan without the limits.

    Examples
    --------
    >>> exe = taskseq.Executor(result, rate=1000.0)  # doctest: +SKIP
    >>> exe.start(robot.q)                            # doctest: +SKIP
    >>> while not exe.done:                           # doctest: +SKIP
    ...     robot.command(exe.step(robot.q))
    """

    _inner: _taskseq.Executor

    def __init__(self, result: PlanResult, rate: float = 1000.0) -> None:
        if not isinstance(result, PlanResult):
            raise TypeError(f"result: expected a taskseq.PlanResult, got {type(result).__name__}")
        self._inner = _taskseq.Executor(result._inner, float(rate))

    def start(self, q: ArrayLike) -> None:
        """Joins the plan from the measured posture (at rest); restarts an executor that is done.

        Parameters
        ----------
        q : array-like, shape (d,)
            The measured joint positions, in ``PlanResult.joint_names`` order.

        Returns
        -------
        None

        Raises
        ------
        ValueError
            While the plan runs (before :attr:`done`); a posture of the wrong length, not
            finite, or outside the position limits less the executor's braking margin.
        """
        self._inner.start(np.asarray(q, dtype=np.float64))

    def step(self, q: ArrayLike) -> NDArray[np.float64]:
        """One control period: the positions to command next, from the measured posture.

        Parameters
        ----------
        q : array-like, shape (d,)
            The measured joint positions.

        Returns
        -------
        numpy.ndarray, shape (d,)
            The commanded positions; :attr:`velocity` and :attr:`acceleration` hold the rest of
            the command.

        Raises
        ------
        ValueError
            Before :meth:`start`, after :attr:`done`, or a posture of the wrong length or not
            finite. The executor stays usable.
        """
        return self._inner.step(np.asarray(q, dtype=np.float64))

    @property
    def position(self) -> NDArray[np.float64]:
        """The last commanded positions, shape (d,)."""
        return self._inner.position

    @property
    def velocity(self) -> NDArray[np.float64]:
        """The last commanded velocities, shape (d,)."""
        return self._inner.velocity

    @property
    def acceleration(self) -> NDArray[np.float64]:
        """The last commanded accelerations, shape (d,)."""
        return self._inner.acceleration

    def set_frame(self, task: str, frame: str, position: ArrayLike,
                  orientation: Optional[ArrayLike] = None, replan: bool = False) -> None:
        """Moves an object: frame ``frame`` of task ``task`` to a new pose in the base frame.

        Parameters
        ----------
        task : str
            A task with frames (``tasks[].frames``).
        frame : str
            One of its frames other than ``"base"``.
        position : array-like, shape (3,)
            The frame's new origin, metres.
        orientation : array-like, shape (4,), optional
            Its new orientation ``(qx, qy, qz, qw)`` (unit norm); None keeps the current one.
        replan : bool
            Also optimize the null-space motion again over the rest of the plan (a warm-started
            L-BFGS of Theta on the background thread, blended in when it finishes;
            :attr:`last_replan` reports its cost).

        Returns
        -------
        None

        Raises
        ------
        ValueError
            An unknown task or frame, the base frame, a position not finite, a quaternion whose
            norm is off 1.
        """
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        if p.shape != (3,):
            raise ValueError(f"position: expected 3 values, got shape {np.shape(position)}")
        o = None
        if orientation is not None:
            qo = np.asarray(orientation, dtype=np.float64).reshape(-1)
            if qo.shape != (4,):
                raise ValueError(f"orientation: expected 4 values (qx, qy, qz, qw), got shape {np.shape(orientation)}")
            o = [float(v) for v in qo]
        self._inner.set_frame(task, frame, [float(v) for v in p], o, bool(replan))

    @property
    def last_replan(self) -> Optional[tuple[float, float]]:
        """The last re-planning's cost over the rest of the plan, before and after (None before
        one finished)."""
        return self._inner.last_replan()

    def set_speed(self, speed: float) -> None:
        """Sets the speed factor; the executor moves to it at 0.5 s per unit.

        Parameters
        ----------
        speed : float
            1 is the plan's timing, 0 holds the phase, at most 10.

        Returns
        -------
        None

        Raises
        ------
        ValueError
            A factor outside [0, 10].
        """
        self._inner.set_speed(float(speed))

    @property
    def phase(self) -> float:
        """The plan time the executor is at, seconds (0 to :attr:`duration`)."""
        return self._inner.phase

    @property
    def duration(self) -> float:
        """The plan's duration, seconds."""
        return self._inner.duration

    @property
    def period(self) -> float:
        """The control period, seconds."""
        return self._inner.period

    @property
    def done(self) -> bool:
        """Whether the plan has run to its end and the arm is at rest."""
        return self._inner.done

    @property
    def stage(self) -> str:
        """``"idle"``, ``"approach"``, ``"track"``, ``"settle"`` or ``"done"``."""
        return self._inner.stage

    @property
    def frame_change_computing(self) -> bool:
        """Whether a :meth:`set_frame` is still being computed in the background."""
        return self._inner.frame_change_computing

    @property
    def frame_change_pending(self) -> bool:
        """Whether a :meth:`set_frame` has not fully reached the commands yet."""
        return self._inner.frame_change_pending

    @property
    def limits(self) -> dict[str, NDArray[np.float64]]:
        """The limits every command holds: ``lower``, ``upper``, ``velocity``, ``acceleration``
        and ``jerk`` (inf for none), one value per joint."""
        return self._inner.limits()

    def stats(self) -> dict[str, Any]:
        """What the executor counted since :meth:`start`.

        Returns
        -------
        dict
            ``steps``, ``overruns`` (steps longer than a period), ``max_step_s``,
            ``step_p50_s`` and ``step_p99_s`` (the core's step time quantiles, to the
            microsecond), ``limited`` ((step, joint) pairs the limits changed) and ``swaps``
            (frame changes that reached the commands).
        """
        return self._inner.stats()

    def __repr__(self) -> str:
        return (f"Executor({self.stage}, phase {self.phase:.3f} of {self.duration:.3f} s, "
                f"{1.0 / self.period:g} Hz)")
