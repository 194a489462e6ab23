"""Task-parameterized mixtures: one model seen from several object frames, reproduced for new
frame poses (docs/METHOD.md 8)."""

from __future__ import annotations

from typing import Any, Optional, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _taskseq
from ._base import NotFittedError
from ._mixture import GaussianMixture, _em, _EmSettings
from ._pose import PoseMixture
from ._validation import _array, _floats


def _frame_arrays(frames: Any, n: Optional[int],
                  name: str) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]]:
    """Frame poses as (names, positions (J, m, 3), quaternions (J, m, 4)); m = n, or 1 for one pose."""
    if isinstance(frames, dict):
        names = [str(k) for k in frames]
        items = list(frames.values())
    elif isinstance(frames, (list, tuple)):
        names = [f"frame_{j}" for j in range(len(frames))]
        items = list(frames)
    else:
        raise ValueError(f"{name}: expected a dict {{name: (position, orientation)}} or a list of (position, orientation), got {type(frames).__name__}")
    if not items:
        raise ValueError(f"{name}: give at least one frame")
    m = 1 if n is None else n
    positions, quats = [], []
    for key, item in zip(names, items):
        if isinstance(item, dict):
            unknown = set(item) - {"position", "orientation"}
            if unknown:
                raise ValueError(f"{name}[{key!r}]: unknown key(s) {sorted(unknown)}; expected 'position' and optionally 'orientation'")
            pos, quat = item.get("position"), item.get("orientation")
        elif isinstance(item, (list, tuple)) and len(item) == 2 and np.ndim(item[0]) >= 1:
            pos, quat = item
        else:
            pos, quat = item, None
        pos = _floats(pos, f"{name}[{key!r}].position")
        if pos.shape == (3,):
            pos = np.broadcast_to(pos, (m, 3))
        pos = _array(pos, f"{name}[{key!r}].position", 2, (m, 3), f"(3,) or ({m}, 3)")
        quat = np.array([0.0, 0.0, 0.0, 1.0]) if quat is None else _floats(quat, f"{name}[{key!r}].orientation")
        if quat.shape == (4,):
            quat = np.broadcast_to(quat, (m, 4))
        quat = _array(quat, f"{name}[{key!r}].orientation", 2, (m, 4), f"(4,) or ({m}, 4), (qx, qy, qz, qw)")
        positions.append(pos)
        quats.append(quat)
    return names, np.ascontiguousarray(np.stack(positions)), np.ascontiguousarray(np.stack(quats))


class TaskParameterizedGMM(_EmSettings):
    """A Gaussian mixture on ``[t, x, y, z]`` learned in several frames at once (docs/METHOD.md 8).

    Each sample's position is seen from every frame ``j`` as ``A_j' (p - b_j)`` (``A_j``, ``b_j``:
    the frame's orientation and origin in the base frame at that sample). EM shares the components
    across frames: one responsibility per sample and component from the product of the frames'
    densities, one Gaussian per frame and component. :meth:`reproduce` maps every component to the
    base frame for new frame poses and multiplies the frames' Gaussians, which gives a plain
    :class:`GaussianMixture` whose :meth:`GaussianMixture.regress` on time is the adapted path.
    Include a frame equal to the base frame (position ``(0, 0, 0)``) for parts of the motion that do
    not move with any object, such as a rest pose.

    Given hand orientations (``quaternions=`` in :meth:`fit`) the model is on time × position ×
    orientation instead (a :class:`PoseMixture` per frame, docs/METHOD.md 8.4): each frame sees
    ``q_A* ⊗ q``, and :meth:`reproduce` returns a :class:`PoseMixture` whose orientations turn with
    the frames.

    Parameters are :class:`GaussianMixture`'s (``init_params`` initializes on the samples stacked
    across frames; ``"time"`` bins the time column). Fitted attributes: ``weights_`` (H,),
    ``frame_names_``, ``space_`` (``"position"`` or ``"pose"``), ``converged_``, ``n_iter_``,
    ``lower_bound_``, ``lower_bounds_`` (one per EM iteration); for positions ``means_`` (J, H, 4) and ``covariances_`` (J, H, 4, 4) in each
    frame's coordinates, for poses ``frames_`` (J fitted :class:`PoseMixture`, frame coordinates).

    Examples
    --------
    >>> tp = TaskParameterizedGMM(5, init_params="time").fit(t, X, {"base": ([0, 0, 0], None),
    ...                                                          "object": (object_positions, None)})
    >>> gm = tp.reproduce({"base": [0, 0, 0], "object": [0.3, 0.1, 0.05]})
    >>> mean, cov = gm.regress(t_plan)
    """

    weights_: NDArray[np.float64]
    means_: NDArray[np.float64]
    covariances_: NDArray[np.float64]
    frame_names_: list[str]
    space_: str
    frames_: list[PoseMixture]
    converged_: bool
    n_iter_: int
    lower_bound_: float
    lower_bounds_: list[float]

    def __repr__(self) -> str:
        return f"TaskParameterizedGMM(n_components={self.n_components}, init_params={self.init_params!r})"

    def fit(self, t: ArrayLike, X: ArrayLike, frames: Any,
            quaternions: Optional[ArrayLike] = None) -> TaskParameterizedGMM:
        """Fits the model; returns self.

        Parameters
        ----------
        t : array_like, shape (n,)
            Sample times, seconds.
        X : array_like, shape (n, 3)
            Hand positions in the base frame, metres.
        frames : dict or list
            Per frame its pose in the base frame: ``{name: (position, orientation)}`` (or a list of
            such pairs, or a dict ``{"position": ..., "orientation": ...}`` per frame), position
            (3,) or (n, 3) metres, orientation ``(qx, qy, qz, qw)`` (4,) or (n, 4), or None for the
            identity. A (3,) or (4,) value holds for every sample.
        quaternions : array_like, shape (n, 4), optional
            Hand orientations ``(qx, qy, qz, qw)``: fit a pose model (time × position ×
            orientation) instead of a position model.
        """
        GaussianMixture._check_settings(self)
        t = _array(t, "t", 1)
        X = _array(X, "X", 2, (t.shape[0], 3), f"({t.shape[0]}, 3)")
        names, positions, quats = _frame_arrays(frames, t.shape[0], "frames")
        self.frame_names_ = names
        if quaternions is not None:
            Q = _array(quaternions, "quaternions", 2, (t.shape[0], 4), f"({t.shape[0]}, 4) as (qx, qy, qz, qw)")
            out = _taskseq.tp_pose_fit(t, X, Q, positions, quats, _em(self))
            self.frames_ = []
            for d in out["frames"]:
                pm = PoseMixture(int(self.n_components))
                pm._set(d)
                self.frames_.append(pm)
            self.weights_ = self.frames_[0].weights_
            self.space_ = "pose"
            for name in ("means_", "covariances_"):
                self.__dict__.pop(name, None)
        else:
            out = _taskseq.tpgmm_fit(t, X, positions, quats, _em(self))
            self.weights_ = out["weights"]
            self.means_ = out["means"]
            self.covariances_ = out["covariances"]
            self.space_ = "position"
            self.__dict__.pop("frames_", None)
        self.converged_ = bool(out["converged"])
        self.n_iter_ = int(out["n_iter"])
        self.lower_bound_ = float(out["lower_bound"])
        self.lower_bounds_ = list(out["lower_bounds"])
        return self

    def reproduce(self, frames: Any, product: str = "joint") -> Union[GaussianMixture, PoseMixture]:
        """The mixture in the base frame for new frame poses.

        Parameters
        ----------
        frames : dict or list
            One pose per frame, as in :meth:`fit` but with a single position (3,) and orientation
            (4,) or None each; a dict must name the fitted frames (``frame_names_``).
        product : {"joint", "conditional"}, default "joint"
            How a component's frame Gaussians are multiplied (docs/METHOD.md 8.7): the product of
            the joint Gaussians on time and space, or of the frames' time conditionals under their
            shared time marginal (a schedule's ``gmm.frames_product``), which keeps GMR from
            switching components abruptly where the frames disagree.

        Returns
        -------
        GaussianMixture or PoseMixture
            H components over ``[t, x, y, z]`` (a :class:`PoseMixture` for a pose model);
            ``.regress(t)`` gives the adapted path.
        """
        if not hasattr(self, "space_"):
            raise NotFittedError("this TaskParameterizedGMM is not fitted yet; call fit(t, X, frames) first")
        if product not in ("joint", "conditional"):
            raise ValueError(f"product must be 'joint' or 'conditional', got {product!r}")
        if isinstance(frames, dict):
            unknown = [k for k in frames if k not in self.frame_names_]
            missing = [k for k in self.frame_names_ if k not in frames]
            if unknown or missing:
                raise ValueError(f"frames: the model's frames are {self.frame_names_}; "
                                 f"unknown {unknown}, missing {missing}")
            frames = {k: frames[k] for k in self.frame_names_}
        _, positions, quats = _frame_arrays(frames, None, "frames")
        if positions.shape[0] != len(self.frame_names_):
            raise ValueError(f"frames: {positions.shape[0]} poses for a model of {len(self.frame_names_)} frames")
        if self.space_ == "pose":
            out = _taskseq.tp_pose_reproduce([f._params() for f in self.frames_], positions, quats, product)
            pm = PoseMixture(int(self.n_components))
            pm._set(out)
            return pm
        w, m, c = _taskseq.tpgmm_reproduce(self.weights_, self.means_, self.covariances_, positions, quats,
                                           product)
        return GaussianMixture.from_params(w, m, c)
