"""A plan's optimization driven from outside, one batch at a time: :class:`AskTell`."""

from __future__ import annotations

import numbers
import os
from typing import Optional, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _json, _taskseq
from ._planning import PlanResult
from ._validation import _array

_METHODS = ("auto", "cmaes", "pi2-cma", "pi2")


class AskTell:
    """The plan's optimizer, asking for costs instead of computing them (docs/METHOD.md 11.7).

    The sampling optimizer of :func:`plan` hands out its batches of null-space parameters Theta
    (:meth:`ask`); you run each Theta's joint trajectory (:meth:`trajectory`) on the robot or
    in a simulator, score what was measured with the plan's own objective (:meth:`cost`), and
    hand the costs back (:meth:`tell`). When the optimizer has finished, :meth:`result` is the
    :class:`PlanResult` that :func:`plan` would have returned for those costs. Told the
    in-process costs ``cost(*trajectory(theta))``, it *is* :func:`plan` with the same method,
    seed and budget, bit for bit (``"auto"`` runs CMA-ES here, where :func:`plan` may pick L-BFGS:
    compare with ``optimizer.method = "cmaes"``). The optimizer's whole state is the costs told so far:
    :meth:`save` writes it and :meth:`load` goes on from it (after a crash, in another process).
    The ``taskseq ask`` / ``taskseq tell`` commands run the same loop through files.

    Parameters
    ----------
    schedule : str, os.PathLike or dict
        As :func:`plan`'s.
    method : str, optional
        ``"cmaes"``, ``"pi2-cma"``, ``"pi2"`` or ``"auto"`` (CMA-ES); overrides
        ``optimizer.method``. ``"lbfgs"`` is refused: no robot measures the gradient.
    seed : int, optional
        Overrides ``optimizer.seed``.

    Raises
    ------
    TaskseqError
        As :func:`plan` (bad schedule, demonstrations, URDF; plain IK that cannot track).
    ValueError
        A method that ask/tell cannot run, or a bad seed.

    Examples
    --------
    >>> opt = taskseq.AskTell("assets/icub/reach_and_place.json", method="cmaes")  # doctest: +SKIP
    >>> while not opt.done:                                                          # doctest: +SKIP
    ...     costs = [opt.cost(*robot.run(*opt.trajectory(theta))) for theta in opt.ask()]
    ...     opt.tell(costs)
    ...     opt.save("asktell.json")
    >>> result = opt.result()                                                        # doctest: +SKIP
    """

    _inner: _taskseq.AskTell

    def __init__(self, schedule: Union[str, os.PathLike[str], dict[str, object]], *,
                 method: Optional[str] = None, seed: Optional[int] = None) -> None:
        if method is not None and method not in _METHODS:
            if method == "lbfgs":
                raise ValueError("method: \"lbfgs\" needs the cost's gradient, which a robot does not measure; "
                                 "ask/tell runs \"cmaes\", \"pi2-cma\" or \"pi2\" (\"auto\" runs \"cmaes\")")
            raise ValueError(f"method: expected one of {list(_METHODS)} or None, got {method!r}")
        if seed is not None and (not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or seed < 0):
            raise ValueError(f"seed: must be an integer >= 0 or None, got {seed!r}")
        text, path, base = _json.schedule_source(schedule)
        self._inner = _taskseq.AskTell(text, path, base, method, None if seed is None else int(seed))

    @classmethod
    def load(cls, path: Union[str, os.PathLike[str]]) -> AskTell:
        """Goes on from a state written by :meth:`save` (or by ``taskseq tell``).

        The schedule's demonstrations and URDF are read again; they must give the same
        objective as when the state was saved.

        Parameters
        ----------
        path : str or os.PathLike
            The state file.

        Returns
        -------
        AskTell
            At the batch that was asked when the state was saved.

        Raises
        ------
        ValueError
            Not a state file, or a plan that changed since it was saved.
        OSError
            The file cannot be read.
        """
        self = cls.__new__(cls)
        self._inner = _taskseq.AskTell.load(os.fspath(path))
        return self

    def ask(self) -> Optional[NDArray[np.float64]]:
        """The Thetas to evaluate next, one per row, or None once the optimization is done.

        The first batch is Theta = 0 alone (plain IK); each later batch but the last starts
        with the search distribution's mean (its cost goes into the cost history) followed by
        the exploration samples; the last is the final mean.

        Returns
        -------
        numpy.ndarray, shape (population, n_params), or None
            Each row is Theta as O x d values, row-major (``theta.reshape(O, d)``).
        """
        return self._inner.ask()

    def trajectory(self, theta: ArrayLike, rate: Optional[float] = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The joint trajectory the robot should run for one Theta.

        Parameters
        ----------
        theta : array-like, shape (n_params,)
            A row of :meth:`ask`.
        rate : float, optional
            None: the plan's grid. Otherwise a controller's rate in Hz (in [1, 20000]): the
            natural cubic spline through the grid's postures, sampled every ``1 / rate`` s.

        Returns
        -------
        t : numpy.ndarray, shape (N,)
            Times in seconds, from the plan's first grid time.
        q : numpy.ndarray, shape (N, d)
            Joint positions in :attr:`joint_names` order; it starts at the plan's first posture
            and moves from there (bring the arm there at rest first).

        Raises
        ------
        ValueError
            A Theta of the wrong length or not finite, a bad rate.
        TaskseqError
            A rollout whose postures stop being finite: do not run it, tell ``inf`` as its cost.
        """
        t = _array(theta, "theta", 1, (self.n_params,))
        return self._inner.trajectory(t, None if rate is None else float(rate))

    def cost(self, t: ArrayLike, q: ArrayLike) -> float:
        """The plan's objective of a measured joint trajectory.

        The rows are interpolated linearly onto the plan's grid and scored as the optimizer
        scores a rollout; a posture that leaves ``ik.tracking_tolerance`` gives ``inf`` (a
        failed run, weighted 0 by the update).

        Parameters
        ----------
        t : array-like, shape (n,)
            Measurement times in the plan's time (seconds from its start), strictly increasing
            and covering the plan's grid.
        q : array-like, shape (n, d)
            Measured joint positions.

        Returns
        -------
        float
            The cost to :meth:`tell`; for ``trajectory(theta)`` it is the plan's cost of that
            Theta exactly (for ``trajectory(theta, rate)`` to rounding).

        Raises
        ------
        ValueError
            Shapes that do not match, values not finite, times that do not increase or do not
            cover the grid.
        """
        tt = _array(t, "t", 1)
        qq = _array(q, "q", 2, (tt.shape[0], len(self.joint_names)))
        return float(self._inner.cost(tt, qq))

    def tell(self, costs: ArrayLike) -> None:
        """Hands back the costs of the batch asked, in its order, and moves to the next batch.

        Parameters
        ----------
        costs : array-like, shape (population,)
            One cost per row of :meth:`ask`; ``inf`` for a run that failed.

        Returns
        -------
        None

        Raises
        ------
        ValueError
            A count that does not match the batch, a NaN, nothing asked. Nothing changes.
        """
        c = np.ascontiguousarray(costs, dtype=np.float64).reshape(-1)
        self._inner.tell(c)

    @property
    def best(self) -> Optional[tuple[NDArray[np.float64], float]]:
        """``(theta, cost)`` of the best mean whose cost was told so far (None before the first)."""
        return self._inner.best

    @property
    def done(self) -> bool:
        """Whether the optimizer has finished (:meth:`result` is ready)."""
        return self._inner.done

    @property
    def n_params(self) -> int:
        """Values per Theta (basis functions x joints)."""
        return self._inner.n_params

    @property
    def method(self) -> str:
        """The method that runs: ``"cmaes"``, ``"pi2-cma"`` or ``"pi2"``."""
        return self._inner.method

    @property
    def seed(self) -> int:
        """The seed of the exploration noise."""
        return self._inner.seed

    @property
    def batches_told(self) -> int:
        """How many batches were told so far."""
        return self._inner.batches_told

    @property
    def update(self) -> Optional[tuple[int, int]]:
        """The optimizer's last ``(repetition, update)`` (None before the first update)."""
        return self._inner.update

    @property
    def joint_names(self) -> list[str]:
        """The joints, in the order of a trajectory's columns."""
        return self._inner.joint_names

    def result(self) -> PlanResult:
        """The plan of the finished optimization, as :func:`plan` returns it.

        Returns
        -------
        PlanResult
            Its ``summary()["threads"]`` is 1 (the batches were evaluated one at a time).

        Raises
        ------
        ValueError
            Before :attr:`done`.
        TaskseqError
            Every cost told was ``inf``.
        """
        return PlanResult(self._inner.result())

    def save(self, path: Union[str, os.PathLike[str]]) -> None:
        """Writes the state (JSON: the schedule, seed and every cost told) atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The state file; :meth:`load` reads it.

        Returns
        -------
        None

        Raises
        ------
        OSError
            The file cannot be written.
        """
        self._inner.save(os.fspath(path))

    def __repr__(self) -> str:
        return (f"AskTell(method={self.method!r}, n_params={self.n_params}, batches_told={self.batches_told}, "
                f"done={self.done})")
