"""Mixtures on time x position x orientation and their Gaussian product (docs/METHOD.md 7)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _taskseq
from ._base import NotFittedError
from ._mixture import GaussianMixture, _em, _EmSettings
from ._validation import _array, _floats


class PoseMixture(_EmSettings):
    """Gaussian mixture on time × position × orientation (R × R³ × S³), fitted by EM on the manifold.

    Each component has a mean time, position and unit quaternion and a 7×7 covariance on the
    tangent vector ``[t - mu_t, p - mu_p, Log_mu_q(q)]`` (base-frame rotation vectors in radians,
    docs/METHOD.md 7). Quaternions are ``(qx, qy, qz, qw)``, scalar last as in ROS and scipy; the
    sign of a quaternion row never matters. The settings are :class:`GaussianMixture`'s
    (``init_params``: ``"kmeans"``, ``"k-means++"``, ``"random"``, ``"random_from_data"``, ``"time"``;
    the Euclidean ``*_init`` arguments do not apply).

    >>> import numpy as np, taskseq
    >>> t = np.linspace(0, 1, 100)
    >>> p = np.c_[0.2 * t, 0 * t, 0 * t + 0.3]
    >>> q = np.c_[0 * t, 0 * t, np.sin(0.4 * t), np.cos(0.4 * t)]   # turning about z
    >>> pm = taskseq.PoseMixture(3, init_params="time").fit(t, p, q)
    >>> pos, quat, cov = pm.regress([0.5])
    >>> bool(abs(quat[0, 2] - np.sin(0.2)) < 1e-3), cov.shape
    (True, (1, 6, 6))
    """

    weights_: NDArray[np.float64]
    means_t_: NDArray[np.float64]
    means_p_: NDArray[np.float64]
    means_q_: NDArray[np.float64]
    covariances_: NDArray[np.float64]
    converged_: bool
    n_iter_: int
    lower_bound_: float
    lower_bounds_: list[float]
    karcher_iter_max_: int

    def __repr__(self) -> str:
        return f"PoseMixture(n_components={self.n_components}, init_params={self.init_params!r})"

    @staticmethod
    def _data(t: ArrayLike, positions: ArrayLike,
              quaternions: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        t = _array(t, "t", 1, shape_text="(n,)")
        n = t.shape[0]
        return (t, _array(positions, "positions", 2, (n, 3), f"({n}, 3)"),
                _array(quaternions, "quaternions", 2, (n, 4), f"({n}, 4) as (qx, qy, qz, qw)"))

    def fit(self, t: ArrayLike, positions: ArrayLike, quaternions: ArrayLike) -> PoseMixture:
        """Fits the mixture by EM on the manifold; returns self.

        Parameters
        ----------
        t : array_like, shape (n,)
            Times, seconds.
        positions : array_like, shape (n, 3)
            Hand positions, metres.
        quaternions : array_like, shape (n, 4)
            Orientations ``(qx, qy, qz, qw)``; the sign of a row does not matter.

        Returns
        -------
        PoseMixture
            self, with ``weights_`` (H,), ``means_t_`` (H,), ``means_p_`` (H, 3), ``means_q_`` (H, 4),
            ``covariances_`` (H, 7, 7), ``converged_``, ``n_iter_``, ``lower_bound_``, ``lower_bounds_`` (one per EM iteration).
        """
        GaussianMixture._check_settings(self)
        t, p, q = self._data(t, positions, quaternions)
        out = _taskseq.pose_gmm_fit(t, p, q, _em(self))
        self._set(out)
        return self

    def _set(self, out: dict[str, Any]) -> None:
        for name in ("weights", "means_t", "means_p", "means_q", "covariances"):
            setattr(self, name + "_", out[name])
        self.converged_ = bool(out.get("converged", False))
        self.n_iter_ = int(out.get("n_iter", 0))
        self.lower_bound_ = float(out.get("lower_bound", -np.inf))
        self.lower_bounds_ = list(out.get("lower_bounds", []))
        self.karcher_iter_max_ = int(out.get("karcher_iter_max", 0))

    @classmethod
    def from_params(cls, weights: ArrayLike, means_t: ArrayLike, means_p: ArrayLike, means_q: ArrayLike,
                    covariances: ArrayLike) -> PoseMixture:
        """A mixture from its parameters (validated by the core).

        Parameters
        ----------
        weights : array_like, shape (H,)
        means_t : array_like, shape (H,)
        means_p : array_like, shape (H, 3)
        means_q : array_like, shape (H, 4)
            Unit quaternions ``(qx, qy, qz, qw)``.
        covariances : array_like, shape (H, 7, 7)
            On ``[t, position, rotation vector]``.

        Returns
        -------
        PoseMixture
        """
        weights = _array(weights, "weights", 1, shape_text="(H,)")
        h = weights.shape[0]
        params = (weights, _array(means_t, "means_t", 1, (h,)), _array(means_p, "means_p", 2, (h, 3)),
                  _array(means_q, "means_q", 2, (h, 4)), _array(covariances, "covariances", 3, (h, 7, 7)))
        # Validates through the core (unit quaternions, positive definite covariances).
        _taskseq.pose_gmr_predict(*params, params[1][:1])
        pm = cls(n_components=h)
        pm._set(dict(zip(("weights", "means_t", "means_p", "means_q", "covariances"), params)))
        return pm

    def _params(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                               NDArray[np.float64]]:
        if not hasattr(self, "means_q_"):
            raise NotFittedError("this PoseMixture is not fitted yet; call fit(t, positions, quaternions) or use from_params")
        return self.weights_, self.means_t_, self.means_p_, self.means_q_, self.covariances_

    def score_samples(self, t: ArrayLike, positions: ArrayLike, quaternions: ArrayLike) -> NDArray[np.float64]:
        """Log-density at each pose sample (on the tangent coordinates of docs/METHOD.md 7).

        Parameters
        ----------
        t : array_like, shape (n,)
        positions : array_like, shape (n, 3)
        quaternions : array_like, shape (n, 4)

        Returns
        -------
        ndarray, shape (n,)
        """
        return _taskseq.pose_gmm_score(*self._params(), *self._data(t, positions, quaternions))[0]

    def score(self, t: ArrayLike, positions: ArrayLike, quaternions: ArrayLike) -> float:
        """Mean log-likelihood of the pose samples.

        Parameters
        ----------
        t : array_like, shape (n,)
        positions : array_like, shape (n, 3)
        quaternions : array_like, shape (n, 4)

        Returns
        -------
        float
        """
        return float(np.mean(self.score_samples(t, positions, quaternions)))

    def predict_proba(self, t: ArrayLike, positions: ArrayLike, quaternions: ArrayLike) -> NDArray[np.float64]:
        """Posterior probability of each component for each pose sample.

        Parameters
        ----------
        t : array_like, shape (n,)
        positions : array_like, shape (n, 3)
        quaternions : array_like, shape (n, 4)

        Returns
        -------
        ndarray, shape (n, n_components)
        """
        return _taskseq.pose_gmm_score(*self._params(), *self._data(t, positions, quaternions))[1]

    def regress(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Manifold GMR on time (docs/METHOD.md 7.3).

        Parameters
        ----------
        t : array_like, shape (T,)
            Query times, seconds.

        Returns
        -------
        positions : ndarray, shape (T, 3)
        quaternions : ndarray, shape (T, 4)
            The weighted Karcher mean pose of the conditioned components, ``(qx, qy, qz, qw)``.
        covariances : ndarray, shape (T, 6, 6)
            In the tangent space at that mean, ordered ``[position; rotation vector]`` (m², rad²).
        """
        t = _array(np.atleast_1d(_floats(t, "t")), "t", 1, shape_text="(T,)")
        return _taskseq.pose_gmr_predict(*self._params(), t)


def pose_product(positions: ArrayLike, quaternions: ArrayLike, covariances: ArrayLike,
                 weights: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                                              NDArray[np.int64]]:
    """Activation-weighted product of K pose Gaussians at T steps on R³ × S³ (docs/METHOD.md 7.4).

    Solved by Gauss-Newton in the tangent space of the current estimate to 1e-12; a step with one
    non-zero weight returns that task's Gaussian.

    Parameters
    ----------
    positions : array_like, shape (K, T, 3)
    quaternions : array_like, shape (K, T, 4)
    covariances : array_like, shape (K, T, 6, 6)
        On ``[position; rotation vector]``.
    weights : array_like, shape (K, T)

    Returns
    -------
    positions : ndarray, shape (T, 3)
    quaternions : ndarray, shape (T, 4)
    covariances : ndarray, shape (T, 6, 6)
    iterations : ndarray of int, shape (T,)
    """
    positions = _array(positions, "positions", 3, shape_text="(K, T, 3)")
    k, t, _ = positions.shape
    out = _taskseq.pose_product(positions, _array(quaternions, "quaternions", 3, (k, t, 4)),
                                _array(covariances, "covariances", 4, (k, t, 6, 6)), _array(weights, "weights", 2, (k, t)))
    return out[0], out[1], out[2], np.asarray(out[3])
