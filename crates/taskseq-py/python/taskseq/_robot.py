"""A URDF chain: forward kinematics and Jacobians, single and batched."""

from __future__ import annotations

import os
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _taskseq
from ._validation import _array


def _robot_from_state(text: str, base: str, tip: str, joints: Optional[list[str]],
                      locked: Optional[dict[str, float]]) -> Robot:
    """Rebuilds a pickled :class:`Robot`."""
    return Robot.from_urdf_string(text, base, tip, joints=joints, locked=locked)


class Robot:
    """A serial chain from a URDF: forward kinematics and Jacobians in the base-link frame.

    Build one with :meth:`from_urdf` (a file) or :meth:`from_urdf_string`. ``joints`` selects the
    active joints (default: every movable joint between base and tip); chain joints that are not
    active are locked at ``locked[name]``, else at 0 (or mid-limit where 0 is outside the limits).
    """

    _inner: _taskseq.Robot

    def __init__(self, inner: _taskseq.Robot) -> None:
        self._inner = inner

    def __reduce__(self) -> tuple[Callable[..., Robot], tuple[Any, ...]]:
        # Pickled as the URDF text and chain options it was built from (pickle, copy.deepcopy,
        # multiprocessing, joblib and Ray all go through this).
        return (_robot_from_state, self._inner._state())

    @classmethod
    def from_urdf(cls, path: Union[str, os.PathLike[str]], base: str, tip: str, joints: Optional[Sequence[str]] = None,
                  locked: Optional[Mapping[str, float]] = None) -> Robot:
        """A chain from a URDF file.

        Parameters
        ----------
        path : str or os.PathLike
        base, tip : str
            Link names: the chain runs from ``base`` to ``tip``.
        joints : list of str, optional
            The joints to plan (the others are locked at 0 or at ``locked``); default every movable joint.
        locked : dict of str to float, optional
            Values of locked joints.

        Returns
        -------
        Robot
        """
        return cls(_taskseq.Robot.from_urdf(str(path), base, tip, None if joints is None else list(joints),
                                            None if locked is None else {str(k): float(v) for k, v in dict(locked).items()}))

    @classmethod
    def from_urdf_string(cls, text: str, base: str, tip: str, joints: Optional[Sequence[str]] = None,
                         locked: Optional[Mapping[str, float]] = None) -> Robot:
        """A chain from URDF text (as :meth:`from_urdf`).

        Parameters
        ----------
        text : str
        base, tip : str
        joints : list of str, optional
        locked : dict of str to float, optional

        Returns
        -------
        Robot
        """
        return cls(_taskseq.Robot.from_urdf_string(text, base, tip, None if joints is None else list(joints),
                                                   None if locked is None else {str(k): float(v) for k, v in dict(locked).items()}))

    @property
    def joint_names(self) -> list[str]:
        """Active joint names, base to tip."""
        return self._inner.joint_names

    @property
    def dof(self) -> int:
        """Number of active joints d."""
        return self._inner.dof

    @property
    def lower(self) -> NDArray[np.float64]:
        """Lower joint limits (d,), -inf for continuous joints."""
        return self._inner.lower

    @property
    def upper(self) -> NDArray[np.float64]:
        """Upper joint limits (d,), +inf for continuous joints."""
        return self._inner.upper

    @property
    def base(self) -> str:
        """Base link name."""
        return self._inner.base

    @property
    def tip(self) -> str:
        """Tip link name."""
        return self._inner.tip

    def _q(self, q: ArrayLike) -> NDArray[np.float64]:
        return _array(q, "q", 1, (self.dof,))

    def _Q(self, Q: Any) -> NDArray[np.float64]:
        columns = getattr(Q, "columns", None)
        if columns is not None:
            # A DataFrame: its columns are matched to joint_names by name, in any order.
            names = [str(c) for c in columns]
            missing = [j for j in self.joint_names if j not in names]
            if missing:
                raise ValueError(f"Q: the DataFrame lacks the joint column(s) {missing}; its columns are {names}")
            Q = Q[self.joint_names].to_numpy(dtype=np.float64)
        return _array(Q, "Q", 2, (None, self.dof), f"(n, {self.dof})")

    def fk(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Tip position and rotation in the base frame.

        The argument is checked in the compiled module (shape, finiteness): about a microsecond per
        call for a float64 array (lists take a slower conversion path); see BENCHMARKS.md.

        Parameters
        ----------
        q : array_like, shape (dof,)
            Joint positions (rad, or m for prismatic joints), in ``joint_names`` order.

        Returns
        -------
        position : ndarray, shape (3,)
            Metres.
        rotation : ndarray, shape (3, 3)
        """
        return self._inner.fk(q)

    def jacobian(self, q: ArrayLike, full: bool = False) -> NDArray[np.float64]:
        """The geometric Jacobian at the tip, in the base frame.

        Parameters
        ----------
        q : array_like, shape (dof,)
        full : bool, default False
            False: the positional rows (3, dof); True: ``[linear; angular]`` (6, dof).

        Returns
        -------
        ndarray, shape (3, dof) or (6, dof)
        """
        return self._inner.jacobian(q, full is True or bool(full))

    def fk_batch(self, Q: ArrayLike) -> NDArray[np.float64]:
        """Tip positions for many configurations in one call.

        Parameters
        ----------
        Q : array_like or pandas.DataFrame, shape (n, dof)
            A DataFrame's columns are matched to ``joint_names`` by name, in any order.

        Returns
        -------
        ndarray, shape (n, 3)
        """
        return self._inner.fk_batch(self._Q(Q))

    def jacobian_batch(self, Q: ArrayLike, full: bool = False) -> NDArray[np.float64]:
        """Jacobians for many configurations in one call.

        Parameters
        ----------
        Q : array_like or pandas.DataFrame, shape (n, dof)
        full : bool, default False

        Returns
        -------
        ndarray, shape (n, 3, dof) or (n, 6, dof)
        """
        return self._inner.jacobian_batch(self._Q(Q), bool(full))

    def fk_jacobian_batch(self, Q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Forward kinematics and Jacobians in one pass over the rows of Q.

        Parameters
        ----------
        Q : array_like or pandas.DataFrame, shape (n, dof)
            Joint positions (rad or m); a DataFrame's columns are matched to ``joint_names``.

        Returns
        -------
        positions : ndarray, shape (n, 3)
            Tip positions in the base frame (m).
        rotations : ndarray, shape (n, 3, 3)
            Tip rotations in the base frame.
        jacobians : ndarray, shape (n, 6, dof)
            Geometric Jacobians, rows [linear; angular], in the base frame.
        """
        return self._inner.fk_jacobian_batch(self._Q(Q))

    def __repr__(self) -> str:
        return repr(self._inner)
