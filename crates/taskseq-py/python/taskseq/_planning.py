"""The whole method on a schedule: :func:`plan` and its :class:`PlanResult`."""

from __future__ import annotations

import json
import numbers
import os
from typing import Any, Callable, Literal, Mapping, Optional, Union, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _json, _motion, _taskseq
from ._motion import Resampled
from ._progress import _ProgressBar
from ._taskseq import TaskseqError
from ._validation import _array

#: The arrays of every plan, and those of pose plans only (None for position plans).
_ArrayName = Literal["t", "q", "x", "x_ref", "x_ref_cov", "q_ik", "activations", "cost_history", "theta"]
_PoseArrayName = Literal["x_quat", "x_ref_quat", "x_ref_pose_cov"]


class PlanResult:
    """The outcome of :func:`plan`: the optimized and plain-IK trajectories, references and costs.

    Arrays: ``t`` (N,), ``q`` (N, d) the optimized joints q*, ``x`` (N, 3) = FK(q*), ``x_ref`` (N, 3)
    and ``x_ref_cov`` (N, 3, 3) the blended Cartesian reference, ``q_ik`` (N, d) plain IK (Theta = 0),
    ``activations`` (N, K), ``cost_history`` (repetitions, updates + 1), ``theta`` (O, d).
    Floats: ``cost_initial`` (Theta = 0), ``cost_final`` (the returned plan), ``tracking_error_max``.
    Pose plans (``space == "pose"``) add ``x_quat`` (N, 4) = the FK orientation of q*, ``x_ref_quat``
    (N, 4) the blended orientation (both ``(qx, qy, qz, qw)`` with ``qw >= 0``), ``x_ref_pose_cov``
    (N, 6, 6) the blended covariance on ``[position; rotation vector]`` and
    ``orientation_error_max`` (radians); these are None for position plans.
    """

    _inner: _taskseq.PlanResult
    _arrays: dict[str, Optional[NDArray[np.float64]]]

    def __init__(self, inner: _taskseq.PlanResult) -> None:
        self._inner = inner
        self._arrays = {}

    def __reduce__(self) -> tuple[type[PlanResult], tuple[_taskseq.PlanResult]]:
        # Pickle and deepcopy carry the compiled result (bit-exact, CBOR); the read-only array
        # cache is rebuilt on first access.
        return (PlanResult, (self._inner,))

    @overload
    def _array(self, name: _ArrayName) -> NDArray[np.float64]: ...

    @overload
    def _array(self, name: _PoseArrayName) -> Optional[NDArray[np.float64]]: ...

    def _array(self, name: str) -> Optional[NDArray[np.float64]]:
        # Built once from the core result and returned read-only: an access in a loop costs a
        # dict lookup, and a write raises instead of being silently lost on the next access.
        if name in self._arrays:
            return self._arrays[name]
        a: Optional[NDArray[np.float64]] = getattr(self._inner, name)
        if a is not None:
            a.flags.writeable = False
        self._arrays[name] = a
        return a

    @property
    def t(self) -> NDArray[np.float64]:
        """Grid times (N,), read-only."""
        return self._array("t")

    @property
    def q(self) -> NDArray[np.float64]:
        """Optimized joint trajectory q* (N, d), read-only."""
        return self._array("q")

    @property
    def x(self) -> NDArray[np.float64]:
        """Achieved positions FK(q*) (N, 3), read-only."""
        return self._array("x")

    @property
    def x_ref(self) -> NDArray[np.float64]:
        """Blended Cartesian mean (N, 3), read-only."""
        return self._array("x_ref")

    @property
    def x_ref_cov(self) -> NDArray[np.float64]:
        """Blended Cartesian covariance (N, 3, 3), read-only."""
        return self._array("x_ref_cov")

    @property
    def q_ik(self) -> NDArray[np.float64]:
        """Plain IK trajectory, Theta = 0 (N, d), read-only."""
        return self._array("q_ik")

    @property
    def activations(self) -> NDArray[np.float64]:
        """Task activations (N, K); rows sum to 1; read-only."""
        return self._array("activations")

    @property
    def cost_history(self) -> NDArray[np.float64]:
        """Noise-free cost per repetition and update (R, U + 1); NaN after an early stop; read-only."""
        return self._array("cost_history")

    @property
    def theta(self) -> NDArray[np.float64]:
        """The best null-space parameters Theta (O, d), read-only."""
        return self._array("theta")

    @property
    def space(self) -> str:
        '''"position" or "pose": what the hand tracks.'''
        return self._inner.space

    @property
    def x_quat(self) -> Optional[NDArray[np.float64]]:
        """Pose plans: FK orientation of q* (N, 4), (qx, qy, qz, qw) with qw >= 0, read-only; None for position plans."""
        return self._array("x_quat")

    @property
    def x_ref_quat(self) -> Optional[NDArray[np.float64]]:
        """Pose plans: blended orientation (N, 4), (qx, qy, qz, qw) with qw >= 0, read-only; None for position plans."""
        return self._array("x_ref_quat")

    @property
    def x_ref_pose_cov(self) -> Optional[NDArray[np.float64]]:
        """Pose plans: blended covariance on [position; rotation vector] (N, 6, 6), read-only; None for position plans."""
        return self._array("x_ref_pose_cov")

    @property
    def orientation_error_max(self) -> Optional[float]:
        """Pose plans: max angle (rad) between FK(q*) and the orientation reference; None for position plans."""
        return self._inner.orientation_error_max

    @property
    def cost_initial(self) -> float:
        """J_KL of Theta = 0 (plain IK)."""
        return self._inner.cost_initial

    @property
    def cost_final(self) -> float:
        """J_KL of the returned plan."""
        return self._inner.cost_final

    @property
    def tracking_error_max(self) -> float:
        """max |FK(q*) - x_ref| in metres."""
        return self._inner.tracking_error_max

    @property
    def joint_names(self) -> list[str]:
        """Active joint names, chain order."""
        return self._inner.joint_names

    @property
    def task_names(self) -> list[str]:
        """Task names, schedule order."""
        return self._inner.task_names

    def task_references(self) -> dict[str, dict[str, NDArray[np.float64]]]:
        """Per-task GMR references on the plan's grid.

        Returns
        -------
        dict
            ``{task: {"x_mean" (N, 3), "x_cov" (N, 3, 3), "q_mean" (N, d), "q_cov" (N, d, d)}}`` as
            numpy arrays (metres, radians); pose tasks add ``"quat_mean"`` (N, 4) and ``"pose_cov"``
            (N, 6, 6).
        """
        return self._inner.task_references()

    def summary(self) -> dict[str, Any]:
        """The same dict as the CLI's summary.json.

        Returns
        -------
        dict
            Costs, tracking errors (metres; radians for orientations), limit violations, the optimizer
            that ran and why, per-start reports, timings (seconds) and warnings.
        """
        summary: dict[str, Any] = json.loads(self._inner.summary_json())
        return summary

    def resample(self, rate: float = 1000.0, speed: Union[float, Literal["max"]] = 1.0,
                 start: Union[None, Mapping[str, float], ArrayLike] = None) -> Resampled:
        """The plan at a controller's rate, within the joints' velocity, acceleration and jerk limits.

        One trajectory in three parts (docs/METHOD.md 10): an approach from ``start`` (at rest) to
        the plan's first state, time-optimal under the limits (Ruckig); the plan at ``speed``,
        joined by a C² cubic spline and slowed down locally where it would break a limit (see
        ``stretches``); a stop to rest at the plan's last position.

        Parameters
        ----------
        rate : float
            Output rate in Hz (> 0): 1000 for a Franka, 125-500 for UR arms and the iCub.
        speed : float or "max"
            In (0, 1]: time runs ``1 / speed`` times slower (velocities scale by ``speed``,
            accelerations by its square, jerks by its cube). 0.1-0.25 for a first run.
            ``"max"``: the fastest time law along the plan's path that the limits allow, from
            rest at its first posture to rest at its last (a path retime, not a uniform factor).
        start : dict or array-like, optional
            Where the arm is, at rest: ``{joint: position}`` for every joint, or (d,) in
            ``joint_names`` order. Default: the plan's first posture.

        Returns
        -------
        Resampled
            Unpacks as ``t, q, qd, qdd``; its attributes report the parts and the stretches.

        Raises
        ------
        ValueError
            A bad ``rate``, ``speed`` or ``start`` (a missing or unknown joint, a position outside
            its limits).
        TaskseqError
            A joint without a velocity or acceleration limit (``robot.acceleration_limits``), or
            a plan outside its position limits.
        """
        return _motion.resample(self._inner, self.joint_names, rate, speed, start)

    def write_mcap(self, path: Union[str, os.PathLike[str]], format: str = "ros2", start_time: float = 0.0) -> None:
        """Writes the CLI's MCAP log (plan.mcap) to `path`, atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The output file.
        format : {"ros2", "foxglove-json"}
            ``"ros2"`` (default): CDR-encoded ROS 2 messages (Foxglove, Rerun, rosbags,
            ``ros2 bag play``); ``"foxglove-json"``: JSON messages (Foxglove), as ``--log-format``.
        start_time : float
            Seconds added to every log time and header stamp (>= 0), as ``--start-time``.
        """
        self._inner.write_mcap(os.fspath(path), format, float(start_time))

    def write_executed_mcap(self, path: Union[str, os.PathLike[str]], t: ArrayLike, q: ArrayLike,
                            start_time: float = 0.0) -> None:
        """Writes what ran on the robot (e.g. an :class:`Executor`'s commands) as a ROS 2 MCAP, atomically.

        The log opens in Rerun (``rerun plan.mcap``), Foxglove and rosbags like the plan's own:
        ``/robot_description`` and ``/tf_static`` once, then per sample ``/tf`` (the robot at the
        executed joints), ``/joint_states`` and ``/cartesian/achieved`` (the hand by FK).

        Parameters
        ----------
        path : str or os.PathLike
            The output file.
        t : array-like, shape (K,)
            Sample times in seconds, increasing and >= 0.
        q : array-like, shape (K, d)
            Executed joint positions, in ``joint_names`` order.
        start_time : float
            Seconds added to every time (>= 0).

        Raises
        ------
        ValueError
            Shapes that do not match, times not increasing, values not finite.
        """
        tt = np.asarray(t, dtype=np.float64)
        qq = np.asarray(q, dtype=np.float64)
        if tt.ndim != 1 or qq.ndim != 2 or qq.shape != (len(tt), len(self.joint_names)):
            raise ValueError(f"t, q: expected shapes (K,) and (K, {len(self.joint_names)}), got {tt.shape} and {qq.shape}")
        self._inner.write_executed_mcap(os.fspath(path), tt, qq, float(start_time))

    def write_csv(self, path: Union[str, os.PathLike[str]]) -> None:
        """Writes the CLI's trajectory CSV, atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The output file: columns ``t, <joints>, x, y, z, ref_x, ref_y, ref_z`` (pose plans add
            ``qx, qy, qz, qw, ref_qx, ref_qy, ref_qz, ref_qw``).
        """
        self._inner.write_csv(os.fspath(path))

    def __repr__(self) -> str:
        return repr(self._inner)


def _pose_part(key: str, value: ArrayLike, where: str) -> Any:
    """A ``position`` (3,) or ``orientation`` (4,) of a frame or via-point, as a list."""
    if key == "position":
        return _array(value, f"{where}['position']", 1, (3,)).tolist()
    return _array(value, f"{where}['orientation']", 1, (4,), "(4,) as (qx, qy, qz, qw)").tolist()


def _pose(value: Any, name: str) -> dict[str, Any]:
    """A frame's pose of ``frames_at_plan``: a dict with ``position`` (3,) and optional
    ``orientation`` (4,), or a position alone."""
    if not isinstance(value, dict):
        return {"position": _array(value, name, 1, (3,)).tolist()}
    unknown = sorted(set(value) - {"position", "orientation"})
    if unknown:
        raise ValueError(f"{name}: unknown key {unknown[0]!r} (a pose has 'position' and 'orientation')")
    return {k: _pose_part(k, v, name) for k, v in value.items() if v is not None}


def _via_points(value: object, name: str) -> list[dict[str, Any]]:
    """A task's ``via`` list: dicts with ``t``, ``position`` (3,), ``std`` and optional
    ``orientation`` (4,), ``orientation_std``, ``width``."""
    if isinstance(value, dict) or not isinstance(value, (list, tuple)):
        raise ValueError(f"{name}: expected a list of via-point dicts [{{'t': ..., 'position': (3,), 'std': ...}}, ...], "
                         f"got {type(value).__name__}")
    points = []
    for i, point in enumerate(value):
        where = f"{name}[{i}]"
        if not isinstance(point, dict):
            raise ValueError(f"{where}: expected a dict {{'t': ..., 'position': (3,), 'std': ...}}, got {type(point).__name__}")
        points.append({k: (_pose_part(k, v, where) if k in ("position", "orientation") else _json.to_json(v, f"{where}['{k}']"))
                       for k, v in point.items() if v is not None})
    return points


def _task_overrides(cfg: dict[str, Any], frames_at_plan: Any, via: Any) -> dict[str, Any]:
    """The schedule dict with `frames_at_plan` and `via` ({task name: value}) put into its tasks;
    a value of the wrong shape is a ``ValueError`` naming the argument and the shape expected."""
    tasks: Any = cfg.get("tasks")
    names = [t.get("name") for t in tasks] if isinstance(tasks, list) else []
    for field, overrides in (("frames_at_plan", frames_at_plan), ("via", via)):
        if overrides is None:
            continue
        if not isinstance(overrides, dict):
            raise ValueError(f"{field}: expected a dict {{task name: value}}, got {type(overrides).__name__}")
        for name, value in overrides.items():
            if name not in names:
                raise ValueError(f"{field}: {name!r} names no task of the schedule; the tasks are {names}")
            task = tasks[names.index(name)]
            where = f"{field}[{name!r}]"
            if field == "frames_at_plan":
                if not isinstance(value, dict):
                    raise ValueError(f"{where}: expected a dict {{frame: {{'position': (3,), 'orientation': (4,)}}}}, "
                                     f"got {type(value).__name__}")
                merged = dict(task.get("frames_at_plan", {}))
                for frame, pose in value.items():
                    merged[frame] = _pose(pose, f"{where}[{frame!r}]")
                task["frames_at_plan"] = merged
            else:
                task["via"] = _via_points(value, where)
    return cfg


def plan(schedule: Union[str, os.PathLike[str], dict[str, Any]], *, threads: Optional[int] = None,
         seed: Optional[int] = None, frames_at_plan: Optional[dict[str, dict[str, Any]]] = None,
         via: Optional[dict[str, list[dict[str, Any]]]] = None,
         progress: Union[None, bool, Callable[[dict[str, Any]], Any]] = None) -> PlanResult:
    """Runs the whole method on a schedule and returns a :class:`PlanResult`.

    The GIL is released while planning, so plans can run in parallel threads.

    Parameters
    ----------
    schedule : str, os.PathLike or dict
        A schedule JSON file (relative paths inside resolve against its folder) or a dict of the
        same schema (relative paths resolve against the current directory).
    threads : int, optional
        Rollout pool size (default: all cores); results do not depend on it.
    seed : int, optional
        Overrides ``optimizer.seed``.
    frames_at_plan : dict, optional
        ``{task name: {frame: {"position": (3,), "orientation": (4,)}}}`` (or ``{frame:
        position}``), merged into the task's ``frames_at_plan`` without rewriting the schedule
        (docs/METHOD.md 8).
    via : dict, optional
        ``{task name: [{"t": ..., "position": (3,), "std": ..., ...}]}``: the task's whole list of
        via-points. numpy arrays are accepted in both overrides; a value of the wrong shape, a
        NaN or an infinity is a ``ValueError`` naming it (``via['wipe'][0]['position']``).
    progress : None, True or callable, optional
        True: a progress bar on stderr (tqdm's when installed; hidden when stderr is not a
        terminal); a callable gets a dict ``{"repetition", "update", "cost", "done", "total"}``
        after every optimizer update (from the planning threads; an exception it raises stops the
        plan and is raised here).

    Returns
    -------
    PlanResult

    Raises
    ------
    TaskseqError
        Bad schedule, demonstrations or URDF (the message names the file, field and value).
    KeyboardInterrupt
        On Ctrl-C, which stops the running plan within a fraction of a second.
    """
    callback: Optional[Callable[[dict[str, Any]], Any]]
    bar: Optional[_ProgressBar]
    if progress is None or progress is False:
        callback, bar = None, None
    elif progress is True:
        bar = _ProgressBar()
        callback = bar
    elif callable(progress):
        callback, bar = progress, None
    else:
        raise ValueError(f"progress: expected None, True or a callable, got {type(progress).__name__}")
    try:
        return _plan(schedule, threads, seed, frames_at_plan, via, callback)
    finally:
        if bar is not None:
            bar.close()


def _plan(schedule: Union[str, os.PathLike[str], dict[str, Any]], threads: Optional[int], seed: Optional[int],
          frames_at_plan: Any, via: Any, callback: Optional[Callable[[dict[str, Any]], Any]]) -> PlanResult:
    """:func:`plan` without its progress-bar bookkeeping."""
    if threads is not None and (not isinstance(threads, numbers.Integral) or threads < 1):
        raise ValueError(f"threads: must be an integer >= 1 or None, got {threads!r}")
    if seed is not None and (not isinstance(seed, numbers.Integral) or seed < 0):
        raise ValueError(f"seed: must be an integer >= 0 or None, got {seed!r}")
    if frames_at_plan is not None or via is not None:
        if isinstance(schedule, (str, os.PathLike)):
            path = os.fspath(schedule)
            with open(path, encoding="utf-8") as f:
                try:
                    cfg = json.load(f)
                except json.JSONDecodeError as exc:
                    raise TaskseqError(f"{path}:{exc.lineno}:{exc.colno}: {exc.msg}") from None
            base = os.path.dirname(os.path.abspath(path))
            cfg = _task_overrides(cfg, frames_at_plan, via)
            text = _json.dumps(cfg, "schedule")
            return PlanResult(_taskseq.plan(text, path, base, threads, seed, callback))
        if isinstance(schedule, dict):
            schedule = _task_overrides(_json.to_json(schedule, "schedule"), frames_at_plan, via)
    if isinstance(schedule, dict):
        text = _json.dumps(schedule, "schedule")
        inner = _taskseq.plan(text, None, os.getcwd(), threads, seed, callback)
    elif isinstance(schedule, (str, os.PathLike)):
        path = os.fspath(schedule)
        with open(path, encoding="utf-8") as f:
            text = f.read()
        base = os.path.dirname(os.path.abspath(path))
        inner = _taskseq.plan(text, path, base, threads, seed, callback)
    else:
        raise ValueError(f"schedule: expected a path or a dict, got {type(schedule).__name__}")
    return PlanResult(inner)
