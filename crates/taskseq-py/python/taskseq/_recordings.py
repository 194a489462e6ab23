"""Robot recordings to demonstrations: joint states from bags and MCAP logs, resampling and
cutting, alignment by dynamic time warping."""

from __future__ import annotations

import os
from typing import Optional, Sequence, Union, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _taskseq
from ._robot import Robot
from ._validation import _floats


def read_joint_states(path: Union[str, os.PathLike[str]],
                      topic: str = "/joint_states") -> tuple[NDArray[np.float64], list[str], NDArray[np.float64], int]:
    """Reads a recorded joint trajectory.

    Parameters
    ----------
    path : str or os.PathLike
        A ROS 2 bag folder (``metadata.yaml`` and ``.mcap`` storage) or an ``.mcap`` file (a bag's
        storage file, or a taskseq plan log in either format).
    topic : str
        The ``sensor_msgs/msg/JointState`` (or ``foxglove.JointStates``) topic.

    Returns
    -------
    t : ndarray, shape (n,)
        Seconds from the first sample (header stamps; log times where a stamp is 0).
    names : list of str
        Joint names, the columns of ``Q``.
    Q : ndarray, shape (n, len(names))
        Joint positions (rad or m).
    start_ns : int
        Absolute stamp of the first sample, nanoseconds.
    """
    return _taskseq.read_joint_states(os.fspath(path), topic)


def demos_from_joints(robot: Robot, t: ArrayLike, Q: ArrayLike, *, rate: float = 100.0,
                      segments: Optional[Sequence[tuple[float, float]]] = None, at_rest: bool = False,
                      rest_speed: float = 0.05, rest_duration: float = 0.5,
                      ) -> list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
    """Demonstrations from joint samples, as ``taskseq demos import`` makes them.

    Parameters
    ----------
    robot : Robot
        The chain; ``Q``'s columns are its ``joint_names``.
    t : array_like, shape (n,)
        Strictly increasing sample times in seconds.
    Q : array_like, shape (n, robot.dof)
        Joint positions.
    rate : float
        Resampling rate in Hz (linear interpolation from ``t[0]``).
    segments : list of (float, float), optional
        Time windows to keep, seconds from ``t[0]``.
    at_rest : bool
        Cut at rests: every joint slower than ``rest_speed`` for at least ``rest_duration`` s.

    Returns
    -------
    list of (t, x, q)
        Per demonstration: times from 0 (m,), hand positions by FK (m, 3), joints (m, dof).

    Raises
    ------
    ValueError
        A non-positive or non-finite ``rate``, ``rest_speed`` or ``rest_duration``; windows that
        are not finite, reversed or overlapping (they may touch); an empty ``segments`` list
        (None keeps the whole recording).
    TaskseqError
        A rate that gives fewer than 2 samples, or more than this machine's memory holds (with
        the estimate); a window holding fewer than 2 samples; with ``at_rest``, a recording with
        no motion between rests.

    Warns
    -----
    UserWarning
        A window reaching past the recording, clipped to it.
    """
    Q = np.ascontiguousarray(_floats(Q, "Q"))
    t = np.ascontiguousarray(_floats(t, "t"))
    # A taskseq.Robot, or (undocumented) the compiled robot it wraps.
    inner = cast("_taskseq.Robot", robot._inner if hasattr(robot, "_inner") else robot)
    return _taskseq.demos_from_joints(inner, t, Q, float(rate),
                                  None if segments is None else [(float(a), float(b)) for a, b in segments],
                                  bool(at_rest), float(rest_speed), float(rest_duration))


def align_dtw(reference: ArrayLike, Q: ArrayLike) -> NDArray[np.float64]:
    """Aligns ``Q`` (m, d) to ``reference`` (n, d) by dynamic time warping.

    The optimal warping path uses the Euclidean distance between joint vectors; row ``i`` of the
    result is the mean of the rows of ``Q`` the path matches to row ``i`` of ``reference``, so
    the result is (n, d): on the reference's times, the demonstration with its timing removed.

    Parameters
    ----------
    reference : array_like, shape (n, d)
        The demonstration to align to (numbers only).
    Q : array_like, shape (m, d)
        The demonstration to align.

    Returns
    -------
    ndarray, shape (n, d)
        ``Q`` on ``reference``'s samples.

    Raises
    ------
    TaskseqError
        When the n x m cost matrix would not fit in memory (with the estimate).
    """
    return _taskseq.align_dtw(np.ascontiguousarray(_floats(reference, "reference")), np.ascontiguousarray(_floats(Q, "Q")))
