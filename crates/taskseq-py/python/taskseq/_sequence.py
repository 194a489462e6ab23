"""The sequence of tasks learned from demonstrations of the whole job: :class:`SequenceModel` and
:func:`learn_sequence`, which turns it into a schedule."""

from __future__ import annotations

import json
import numbers
import os
from typing import Any, Optional, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _json, _taskseq
from ._base import NotFittedError
from ._validation import _array


def _demo(t: ArrayLike, X: ArrayLike, name: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    tt = _array(t, f"{name} t", 1)
    xx = _array(X, f"{name} X", 2)
    if xx.shape[0] != tt.shape[0]:
        raise ValueError(f"{name}: {tt.shape[0]} times but X has {xx.shape[0]} rows")
    return tt, xx


class SequenceModel:
    """A hidden semi-Markov model of K tasks performed in order (docs/METHOD.md 12).

    Each task is a left-to-right chain of ``states_per_task`` Gaussian states over the features
    (hand position, joints, ...), each state with an explicit duration, visited once each in
    order; EM fits it to several demonstrations of the whole sequence, each performed at its own
    pace. :meth:`predict` then cuts a demonstration into its tasks, and the switch times of the
    training demonstrations give :meth:`activations` on a plan's time grid.

    Parameters
    ----------
    n_tasks : int
        K, the number of tasks; every demonstration performs them in the same order.
    states_per_task : int
        Gaussian states per task (default 3).
    duration : {"gaussian", "lognormal"}
        The states' duration distribution (in seconds).
    init : {"equal-split", "kmeans"}
        How EM starts: every demonstration cut into equal parts, or k-means clusters ordered by
        time (seeded by ``seed``). With several states per task, a one-state-per-task model is
        fitted first and its segmentation starts the full one.
    reg_covar : float
        Added to every covariance's diagonal.
    max_iter : int
        EM iterations at most.
    tol : float
        Convergence threshold on the mean log-likelihood per sample.
    seed : int
        Seed of the k-means start.

    Attributes
    ----------
    switch_times_ : list of numpy.ndarray
        Per training demonstration, its K - 1 switch times (s from its first sample).
    switch_times_mean_, switch_times_std_ : numpy.ndarray, shape (K - 1,)
        Their mean and standard deviation over the demonstrations.
    duration_ : float
        The demonstrations' mean duration (s).
    means_ : numpy.ndarray, shape (S, D)
    covariances_ : numpy.ndarray, shape (S, D, D)
    durations_ : list of dict
        Per state ``{"mean", "std"}`` in seconds.
    n_iter_, converged_, lower_bound_
        As scikit-learn's mixtures (the lower bound is the mean log-likelihood per sample).

    Examples
    --------
    >>> model = taskseq.SequenceModel(3, states_per_task=3).fit([(t1, X1), (t2, X2)])  # doctest: +SKIP
    >>> model.predict(t1, X1)         # the task of each sample               # doctest: +SKIP
    >>> model.activations(np.arange(0, 15, 0.01))                             # doctest: +SKIP
    """

    def __init__(self, n_tasks: int, *, states_per_task: int = 3, duration: str = "gaussian",
                 init: str = "equal-split", reg_covar: float = 1e-6, max_iter: int = 100, tol: float = 1e-4,
                 seed: int = 0) -> None:
        for name, value, low in (("n_tasks", n_tasks, 1), ("states_per_task", states_per_task, 1),
                                 ("max_iter", max_iter, 1), ("seed", seed, 0)):
            if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
        if duration not in ("gaussian", "lognormal"):
            raise ValueError(f"duration: expected 'gaussian' or 'lognormal', got {duration!r}")
        if init not in ("equal-split", "kmeans"):
            raise ValueError(f"init: expected 'equal-split' or 'kmeans', got {init!r}")
        self.n_tasks = int(n_tasks)
        self.states_per_task = int(states_per_task)
        self.duration = duration
        self.init = init
        self.reg_covar = float(reg_covar)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.seed = int(seed)
        self._inner: Optional[_taskseq.SequenceModel] = None

    def fit(self, demos: Sequence[tuple[ArrayLike, ArrayLike]]) -> SequenceModel:
        """Fits the model by EM to demonstrations of the whole sequence.

        Parameters
        ----------
        demos : list of (t, X)
            Each ``t`` (n,) on one uniform step shared by every demonstration, ``X`` (n, D).

        Returns
        -------
        SequenceModel
            self, fitted.

        Raises
        ------
        ValueError
            Bad arrays (naming ``demos[i]``), steps that differ, a demonstration too short to
            hold every task (at least two samples per state).
        TaskseqError
            A state that explains no sample (more states than the data support) or a
            degenerate fit.
        """
        if isinstance(demos, tuple) or not isinstance(demos, Sequence):
            raise ValueError("demos: expected a list of (t, X) pairs")
        pairs = [_demo(*d, f"demos[{i}]") for i, d in enumerate(demos)]
        inner = _taskseq.SequenceModel.fit(pairs, self.n_tasks, self.states_per_task, self.duration, self.init,
                                           self.reg_covar, self.max_iter, self.tol, self.seed)
        times, mean, std, duration = inner.switch_stats(pairs)
        self._inner = inner
        self.switch_times_ = [np.asarray(s, dtype=np.float64) for s in times]
        self.switch_times_mean_ = np.asarray(mean, dtype=np.float64)
        self.switch_times_std_ = np.asarray(std, dtype=np.float64)
        self.duration_ = float(duration)
        self.means_ = self._inner.means
        self.covariances_ = self._inner.covariances
        self.durations_ = [{"mean": m, "std": s} for (_, _, m, s) in self._inner.durations]
        self.n_iter_ = self._inner.n_iter
        self.converged_ = self._inner.converged
        self.lower_bound_ = self._inner.lower_bound
        return self

    def _fitted(self) -> _taskseq.SequenceModel:
        if self._inner is None:
            raise NotFittedError("This SequenceModel instance is not fitted yet. Call 'fit' first.")
        return self._inner

    def predict(self, t: ArrayLike, X: ArrayLike) -> NDArray[np.intp]:
        """The task of each sample of a demonstration, by the most probable segmentation.

        Parameters
        ----------
        t : array-like, shape (n,)
        X : array-like, shape (n, D)

        Returns
        -------
        numpy.ndarray, shape (n,)
            Task indices 0 .. K - 1, non-decreasing.

        Raises
        ------
        ValueError
            Bad arrays, another time step or dimension than the model's.
        TaskseqError
            A demonstration whose durations the model gives no probability.
        """
        return np.asarray(self._fitted().segment(*_demo(t, X, "X")), dtype=np.intp)

    def switch_times(self, t: ArrayLike, X: ArrayLike) -> NDArray[np.float64]:
        """The K - 1 times at which a demonstration hands over to the next task (in its time).

        Parameters
        ----------
        t : array-like, shape (n,)
        X : array-like, shape (n, D)

        Returns
        -------
        numpy.ndarray, shape (K - 1,)
        """
        return np.asarray(self._fitted().switch_times(*_demo(t, X, "X")), dtype=np.float64)

    def score(self, t: ArrayLike, X: ArrayLike) -> float:
        """The log-likelihood of a demonstration under the model.

        Parameters
        ----------
        t : array-like, shape (n,)
        X : array-like, shape (n, D)

        Returns
        -------
        float

        Raises
        ------
        TaskseqError
            A demonstration no segmentation of which has a finite probability under the model.
        """
        return float(self._fitted().posteriors(*_demo(t, X, "X"))[0])

    def predict_proba(self, t: ArrayLike, X: ArrayLike) -> NDArray[np.float64]:
        """The posterior probability of each state at each sample.

        Parameters
        ----------
        t : array-like, shape (n,)
        X : array-like, shape (n, D)

        Returns
        -------
        numpy.ndarray, shape (n, S)
            S = ``n_tasks * states_per_task``; rows sum to 1.
        """
        return self._fitted().posteriors(*_demo(t, X, "X"))[1]

    def activations(self, t: ArrayLike) -> NDArray[np.float64]:
        """Task activations on a time grid from the learned switch times (docs/METHOD.md 12.4).

        Task k is active between its switches, each a Gaussian CDF of the switch's mean time and
        spread over the training demonstrations (at least the model's time step).

        Parameters
        ----------
        t : array-like, shape (N,)
            Times from the sequence's start (s).

        Returns
        -------
        numpy.ndarray, shape (N, K)
            Rows sum to 1.
        """
        inner = self._fitted()
        return _taskseq.sequence_activations(list(self.switch_times_mean_), list(self.switch_times_std_),
                                             _array(t, "t", 1), inner.dt)

    def __repr__(self) -> str:
        return (f"SequenceModel(n_tasks={self.n_tasks}, states_per_task={self.states_per_task}, "
                f"duration={self.duration!r})")


def learn_sequence(schedule: Union[str, os.PathLike[str], dict[str, Any]],
                   demos: Sequence[Union[str, os.PathLike[str], tuple[ArrayLike, ArrayLike]]], n_tasks: int,
                   out: Union[None, str, os.PathLike[str]] = None, *, names: Optional[Sequence[str]] = None,
                   states_per_task: int = 3, duration: str = "gaussian", init: str = "equal-split",
                   reg_covar: float = 1e-6, max_iter: int = 100, tol: float = 1e-4, seed: int = 0,
                   topic: str = "/joint_states", space: Optional[str] = None) -> dict[str, Any]:
    """Learns the task sequence of demonstrations of the whole job and builds its schedule.

    The Python face of ``taskseq sequence learn`` (docs/METHOD.md 12.5): the demonstrations are
    resampled onto the base schedule's ``time.dt``, a :class:`SequenceModel` over the hand
    position (FK) and the joints cuts each into its ``n_tasks`` tasks, each task's parts are
    re-timed to the mean timing, and the schedule gets one task per learned task (``start`` its
    mean start, demonstrations ``<name>/demo_*.csv``) and ``activation.keyframes`` from the
    switch times and their spread.

    Parameters
    ----------
    schedule : str, os.PathLike or dict
        The base schedule: ``robot``, ``time.dt`` and optionally ``ik``, ``optimizer``,
        ``executor`` (its ``tasks`` and ``activation`` are replaced; a base task named like a
        learned one lends it its ``gmm``). A file's relative paths resolve against its folder, a
        dict's against the current directory.
    demos : list
        Demonstrations of the whole sequence, the tasks in the same order in each: paths (CSV
        files with ``t`` and the chain's joints, bag folders, ``.mcap`` files or glob patterns,
        relative to the current directory) or ``(t, q)`` pairs of arrays (``q`` of shape
        ``(len(t), n_joints)`` in the chain's joint order). When every item is a path they are
        expanded together as the CLI's ``--demos`` are (sorted, without repeats); otherwise
        item by item, in order (``demo_<i>`` follows that order).
    n_tasks : int
        K, the number of tasks.
    out : str or os.PathLike, optional
        Also write the folder ``taskseq sequence learn`` writes (``schedule.json``,
        ``segmentation.json``, ``<name>/demo_<i>.csv``; the figure is the CLI's), replaced whole;
        ``taskseq.plan(out / "schedule.json")`` then plans it.
    names : list of str, optional
        The tasks' names (default ``task_1`` .. ``task_K``): letters, digits, ``_`` and ``-``.
    states_per_task, duration, init, reg_covar, max_iter, tol, seed
        The :class:`SequenceModel`'s settings.
    topic : str
        The joint-state topic of bags and ``.mcap`` files.
    space : {None, "position", "pose"}
        What the learned tasks imitate: ``"pose"`` writes their demonstrations with the hand's FK
        orientation and plans pose tasks. Default: ``"pose"`` when every demonstration file has
        quaternion columns ``qx, qy, qz, qw``, else ``"position"``.

    Returns
    -------
    dict
        The schedule. Its tasks' ``demos`` name the files written under ``out`` (relative to
        it), so it plans once ``out`` is written. The segmentation (each demonstration's switch
        times, the tasks' durations) is ``out / "segmentation.json"``; :class:`SequenceModel`
        gives it in memory.

    Warns
    -----
    UserWarning
        For what of the base's tasks is not used, and demonstrations whose positions disagree
        with FK under ``robot.allow_fk_mismatch``.

    Raises
    ------
    ValueError
        Bad settings or arrays, naming the argument; an ``out`` that holds an input.
    TaskseqError
        Bad files (the message names the file), a demonstration too short for the model or with
        no segmentation under it, EM failures.
    KeyboardInterrupt
        On Ctrl-C, which stops EM.
    """
    settings = SequenceModel(n_tasks, states_per_task=states_per_task, duration=duration, init=init,
                             reg_covar=reg_covar, max_iter=max_iter, tol=tol, seed=seed)
    if isinstance(demos, (str, os.PathLike)) or not isinstance(demos, Sequence) or len(demos) == 0:
        raise ValueError("demos: expected a non-empty list of paths or (t, q) pairs")
    inputs: list[Any] = []
    for i, d in enumerate(demos):
        if isinstance(d, (str, os.PathLike)):
            inputs.append(os.fspath(d))
        elif isinstance(d, tuple) and len(d) == 2:
            t = _array(d[0], f"demos[{i}] t", 1)
            q = _array(d[1], f"demos[{i}] q", 2)
            if q.shape[0] != t.shape[0]:
                raise ValueError(f"demos[{i}]: {t.shape[0]} times but q has {q.shape[0]} rows")
            inputs.append((t, q))
        else:
            raise ValueError(f"demos[{i}]: expected a path or a (t, q) pair, got {type(d).__name__}")
    task_names = [] if names is None else [str(n) for n in names]
    text, path, base = _json.schedule_source(schedule)
    model = ((settings.n_tasks, settings.states_per_task), settings.duration, settings.init,
             (settings.reg_covar, settings.max_iter, settings.tol), settings.seed)
    if space not in (None, "position", "pose"):
        raise ValueError(f"space: expected None, 'position' or 'pose', got {space!r}")
    result = _taskseq.learn_sequence(text, path, base, inputs, task_names, str(topic), space, model,
                                     None if out is None else os.fspath(out))
    learned: dict[str, Any] = json.loads(result)
    return learned
