"""taskseq: learn several tasks from demonstrations and sequence them on a redundant robot arm.

The Python face of the taskseq Rust core. Its names mirror the libraries users already know:

- :class:`GaussianMixture` has scikit-learn's constructor arguments, attributes and methods, plus
  :meth:`GaussianMixture.regress` (Gaussian mixture regression) and the ``"time"`` initialization;
- :func:`gaussian_product`, :func:`kl_gaussian`, :func:`kl_variational` are the blending and cost
  primitives of the method (docs/METHOD.md sections 3.1 and 3.6);
- :class:`PoseMixture` and :func:`pose_product` are the same on time × position × orientation
  (quaternions ``(qx, qy, qz, qw)``, docs/METHOD.md 7);
- :class:`TaskParameterizedGMM` learns a mixture in several object frames at once and reproduces
  it for new frame poses (docs/METHOD.md 8);
- :class:`Robot` is a URDF chain with forward kinematics and Jacobians, single and batched;
- :func:`plan` runs the whole method on a schedule (the CLI's schema) and returns a
  :class:`PlanResult` with numpy arrays, the CLI's summary, MCAP log and trajectory CSV.

Every array argument accepts anything numpy converts to float64; shapes and finiteness are checked
with a ``ValueError`` naming the argument. Errors from the core raise :class:`TaskseqError`, a
``ValueError`` subclass. Computations release the GIL.
"""

from __future__ import annotations

import json
import numbers
import os
import secrets
import warnings
from typing import Optional, Sequence

import numpy as np

from . import _json, _taskseq
from ._taskseq import TaskseqError

__version__ = _taskseq.__version__

__all__ = [
    "GaussianMixture",
    "PlanResult",
    "PoseMixture",
    "TaskParameterizedGMM",
    "pose_product",
    "plan",
    "sweep",
    "Robot",
    "TaskseqError",
    "NotFittedError",
    "ConvergenceWarning",
    "gaussian_product",
    "kl_gaussian",
    "kl_variational",
    "read_joint_states",
    "demos_from_joints",
    "align_dtw",
    "__version__",
]


def _check_numbers(value, name: str) -> None:
    """Refuses what is not numbers: strings, bytes, dates and other objects (numpy alone would
    parse ``"0.1"``), and complex numbers (numpy would drop the imaginary part)."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot convert to a float64 array ({exc})") from None
    kind = raw.dtype.kind
    if kind == "O":
        bad = [v for v in raw.flat if not isinstance(v, numbers.Real)][:1]
        if bad:
            raise ValueError(f"{name}: cannot convert to a float64 array (expected numbers, got {type(bad[0]).__name__} {bad[0]!r})")
    elif kind not in "biuf":
        example = raw.flat[0] if raw.size else raw.dtype
        raise ValueError(f"{name}: cannot convert to a float64 array (expected numbers, got an array of {raw.dtype}, e.g. {example!r})")


def _floats(value, name: str) -> np.ndarray:
    """``np.asarray(value, dtype=float64)`` of numbers only (:func:`_check_numbers`)."""
    _check_numbers(value, name)
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot convert to a float64 array ({exc})") from None


def _array(value, name: str, ndim: int, shape: Optional[Sequence[Optional[int]]] = None, shape_text: str = "") -> np.ndarray:
    """Converts `value` (numbers only, :func:`_check_numbers`) to a C-contiguous float64 array and
    checks its rank, shape and finiteness."""
    _check_numbers(value, name)
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot convert to a float64 array ({exc})") from None
    expected = shape_text or (f"({', '.join('n' if s is None else str(s) for s in shape)})" if shape else f"{ndim}-D")
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected an array of shape {expected}, got shape {arr.shape}")
    if shape is not None:
        for got, want in zip(arr.shape, shape):
            if want is not None and got != want:
                raise ValueError(f"{name}: expected an array of shape {expected}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ValueError(f"{name}: value {arr[bad]} at index {bad} is not finite")
    return arr


def _seed(random_state) -> int:
    """scikit-learn's random_state: None (fresh entropy), an int, or a numpy RandomState/Generator."""
    if random_state is None:
        return secrets.randbits(63)
    if isinstance(random_state, numbers.Integral):
        if random_state < 0:
            raise ValueError(f"random_state: must be >= 0, got {random_state}")
        return int(random_state)
    if isinstance(random_state, np.random.RandomState):
        return int(random_state.randint(0, 2**31 - 1))
    if isinstance(random_state, np.random.Generator):
        return int(random_state.integers(0, 2**63 - 1))
    raise ValueError(f"random_state: expected None, an int, a RandomState or a Generator, got {type(random_state).__name__}")


class _Settings:
    """get_params / set_params over the constructor arguments named in ``_settings``."""

    _settings: list = []

    def get_params(self, deep: bool = True) -> dict:
        """Constructor arguments, as scikit-learn estimators return them.

        Parameters
        ----------
        deep : bool
            Accepted for scikit-learn's API (there are no nested estimators).

        Returns
        -------
        dict
        """
        return {n: getattr(self, n) for n in self._settings}

    def set_params(self, **params):
        """Sets constructor arguments; unknown names raise ValueError.

        Parameters
        ----------
        **params
            Constructor arguments by name.

        Returns
        -------
        self
        """
        for k, v in params.items():
            if k not in self._settings:
                raise ValueError(f"set_params: unknown parameter {k!r}; valid: {', '.join(self._settings)}")
            setattr(self, k, v)
        return self


try:  # scikit-learn is optional: with it, GaussianMixture is a scikit-learn estimator.
    from sklearn.base import BaseEstimator as _SkBaseEstimator
    from sklearn.base import DensityMixin as _SkDensityMixin
    from sklearn.exceptions import ConvergenceWarning, NotFittedError
    from sklearn.utils.validation import check_is_fitted as _sk_check_is_fitted
    from sklearn.utils.validation import validate_data as _sk_validate_data

    _HAVE_SKLEARN = True
    _GaussianMixtureBases: tuple = (_SkDensityMixin, _SkBaseEstimator)
except ImportError:  # pragma: no cover - exercised where scikit-learn is not installed
    _HAVE_SKLEARN = False

    class NotFittedError(ValueError, AttributeError):
        """Raised when a model is used before it is fitted (scikit-learn's class when installed)."""

    class ConvergenceWarning(UserWarning):
        """Warned when EM stops at max_iter (scikit-learn's class when installed)."""

    _GaussianMixtureBases = (_Settings,)


class GaussianMixture(*_GaussianMixtureBases):
    """Full-covariance Gaussian mixture fitted by EM, with scikit-learn's interface.

    Given the same ``weights_init``, ``means_init`` and ``precisions_init``, :meth:`fit` reproduces
    scikit-learn's ``GaussianMixture(covariance_type="full")`` (weights, means, covariances,
    ``n_iter_`` and score) to rounding. ``init_params`` accepts scikit-learn's ``"kmeans"``,
    ``"k-means++"``, ``"random"``, ``"random_from_data"`` and taskseq's ``"time"`` (equal bins over
    the first column, the natural start for trajectory data). Random initializations draw from
    taskseq's own generator, so they differ from scikit-learn's for the same ``random_state``.

    When scikit-learn is installed the class is a scikit-learn estimator (``clone``, ``Pipeline``,
    ``GridSearchCV``, ``cross_val_score``, ``check_is_fitted`` work): inputs are validated by
    scikit-learn's own ``validate_data`` (so complex, sparse, NaN, 1-D and too-small inputs are
    refused with its messages, and ``n_features_in_`` / ``feature_names_in_`` are set), a model
    used before :meth:`fit` raises ``NotFittedError``, and a fit that stops at ``max_iter`` warns
    ``ConvergenceWarning``. Importing taskseq never requires scikit-learn.

    Parameters
    ----------
    n_components : int, default 1
        Number of components H.
    covariance_type : {"full"}
        Only full covariances.
    tol, reg_covar, max_iter, n_init, init_params, weights_init, means_init, precisions_init, random_state
        As scikit-learn's ``GaussianMixture``.
    warm_start : bool, default False
        Start each :meth:`fit` from the previous fit's weights, means and precisions (one
        initialization).
    verbose : int, default 0
        1 prints the fit's outcome, 2 also the lower bound every ``verbose_interval`` iterations.
    verbose_interval : int, default 10
        Iterations between the lines of ``verbose=2``.
    """

    def __init__(
        self,
        n_components: int = 1,
        *,
        covariance_type: str = "full",
        tol: float = 1e-3,
        reg_covar: float = 1e-6,
        max_iter: int = 100,
        n_init: int = 1,
        init_params: str = "kmeans",
        weights_init=None,
        means_init=None,
        precisions_init=None,
        random_state=None,
        warm_start: bool = False,
        verbose: int = 0,
        verbose_interval: int = 10,
    ):
        self.n_components = n_components
        self.covariance_type = covariance_type
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.init_params = init_params
        self.weights_init = weights_init
        self.means_init = means_init
        self.precisions_init = precisions_init
        self.random_state = random_state
        self.warm_start = warm_start
        self.verbose = verbose
        self.verbose_interval = verbose_interval

    _settings = ["n_components", "covariance_type", "tol", "reg_covar", "max_iter", "n_init", "init_params",
                 "weights_init", "means_init", "precisions_init", "random_state", "warm_start", "verbose",
                 "verbose_interval"]

    if not _HAVE_SKLEARN:  # scikit-learn's BaseEstimator gives the repr otherwise
        def __repr__(self) -> str:
            return f"GaussianMixture(n_components={self.n_components}, init_params={self.init_params!r})"

    def _check_settings(self) -> None:
        if self.covariance_type != "full":
            raise ValueError(f"covariance_type: only 'full' is supported, got {self.covariance_type!r}")
        for name in ("n_components", "max_iter", "n_init"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        for name in ("tol", "reg_covar"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")

    @classmethod
    def from_params(cls, weights, means, covariances) -> "GaussianMixture":
        """A fitted mixture from its parameters (validated by the core: positive definite covariances).

        Parameters
        ----------
        weights : array_like, shape (H,)
            Component weights, summing to 1.
        means : array_like, shape (H, D)
        covariances : array_like, shape (H, D, D)

        Returns
        -------
        GaussianMixture
            With ``weights_``, ``means_``, ``covariances_``, ``precisions_``, ``precisions_cholesky_``
            and ``n_features_in_`` set; ``converged_`` False, ``n_iter_`` 0.
        """
        means = _array(means, "means", 2)
        h, d = means.shape
        weights = _array(weights, "weights", 1, (h,))
        covariances = _array(covariances, "covariances", 3, (h, d, d))
        gm = cls(n_components=h)
        # Validate (positive definiteness) and compute precisions through the core.
        _taskseq.gmm_score_samples(weights, means, covariances, means[:1])
        gm._set_fitted(weights, means, covariances)
        gm.converged_ = False
        gm.n_iter_ = 0
        gm.lower_bound_ = -np.inf
        gm.lower_bounds_ = []
        return gm

    def _set_fitted(self, weights, means, covariances) -> None:
        self.weights_ = np.asarray(weights, dtype=np.float64)
        self.means_ = np.asarray(means, dtype=np.float64)
        self.covariances_ = np.asarray(covariances, dtype=np.float64)
        chol = np.linalg.cholesky(self.covariances_)
        eye = np.eye(self.means_.shape[1])
        self.precisions_cholesky_ = np.stack([np.linalg.solve(c, eye).T for c in chol])
        self.precisions_ = np.einsum("hij,hkj->hik", self.precisions_cholesky_, self.precisions_cholesky_)
        self.n_features_in_ = self.means_.shape[1]

    def _validate_X(self, X, reset: bool) -> np.ndarray:
        """X as a C-contiguous float64 (n_samples, n_features) array; with scikit-learn its own
        validation (and, when `reset`, ``n_features_in_`` / ``feature_names_in_``)."""
        if _HAVE_SKLEARN:
            X = _sk_validate_data(self, X, dtype=[np.float64, np.float32], ensure_min_samples=2 if reset else 1,
                                  reset=reset)
            return np.ascontiguousarray(X, dtype=np.float64)
        if reset:
            X = _array(X, "X", 2, shape_text="(n_samples, n_features)")
            self.n_features_in_ = X.shape[1]
            return X
        d = self.n_features_in_
        return _array(X, "X", 2, (None, d), f"(n_samples, {d})")

    def fit(self, X, y=None) -> "GaussianMixture":
        """Fits the mixture to X (n_samples, n_features) by EM; returns self.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)
            Samples (a DataFrame's column names become ``feature_names_in_``).
        y : ignored
            Accepted for scikit-learn's API.

        Returns
        -------
        GaussianMixture
            self, fitted: ``weights_`` (H,), ``means_`` (H, D), ``covariances_`` (H, D, D),
            ``precisions_``, ``precisions_cholesky_``, ``converged_``, ``n_iter_``,
            ``lower_bound_``, ``lower_bounds_``, ``n_features_in_``.
        """
        self._check_settings()
        X = self._validate_X(X, reset=True)
        n, d = X.shape
        h = int(self.n_components)
        if n < h:
            raise ValueError(f"Expected n_samples >= n_components but got n_components = {h}, n_samples = {n}")
        warm = bool(self.warm_start) and hasattr(self, "means_") and self.means_.shape == (h, d)
        if warm:
            w0, m0, p0, n_init = self.weights_, self.means_, self.precisions_, 1
        else:
            w0 = None if self.weights_init is None else _array(self.weights_init, "weights_init", 1, (h,))
            m0 = None if self.means_init is None else _array(self.means_init, "means_init", 2, (h, d))
            p0 = None if self.precisions_init is None else _array(self.precisions_init, "precisions_init", 3, (h, d, d))
            n_init = int(self.n_init)
        out = _taskseq.gmm_fit(X, h, float(self.tol), float(self.reg_covar), int(self.max_iter), n_init,
                               str(self.init_params), _seed(self.random_state), w0, m0, p0)
        self.weights_ = out["weights"]
        self.means_ = out["means"]
        self.covariances_ = out["covariances"]
        self.precisions_cholesky_ = out["precisions_cholesky"]
        self.precisions_ = out["precisions"]
        self.converged_ = bool(out["converged"])
        self.n_iter_ = int(out["n_iter"])
        self.lower_bound_ = float(out["lower_bound"])
        self.lower_bounds_ = list(out["lower_bounds"])
        if self.verbose:
            if self.verbose >= 2:
                for it in range(0, len(self.lower_bounds_), max(1, int(self.verbose_interval))):
                    print(f"  Iteration {it + 1}\t lower bound {self.lower_bounds_[it]:.5f}")
            state = "converged" if self.converged_ else "did not converge"
            print(f"Initialization {state}. iterations: {self.n_iter_}, lower bound: {self.lower_bound_:.5f}")
        if not self.converged_:
            warnings.warn(
                "Best performing initialization did not converge. Try different init parameters, or increase "
                "max_iter, tol, or check for degenerate data.", ConvergenceWarning, stacklevel=2)
        return self

    def fit_predict(self, X, y=None) -> np.ndarray:
        """Fits the mixture, then returns the most probable component of each sample.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)
        y : ignored

        Returns
        -------
        ndarray of int, shape (n_samples,)
        """
        return self.fit(X).predict(X)

    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise NotFittedError(
                f"This {type(self).__name__} instance is not fitted yet. Call 'fit' with appropriate arguments "
                "before using this estimator (or build one with GaussianMixture.from_params).")

    def _x(self, X) -> np.ndarray:
        self._check_fitted()
        return self._validate_X(X, reset=False)

    def score_samples(self, X) -> np.ndarray:
        """Log-density of the mixture at each sample.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray, shape (n_samples,)
            ``ln p(x)`` in nats.
        """
        X = self._x(X)
        return _taskseq.gmm_score_samples(self.weights_, self.means_, self.covariances_, X)

    def score(self, X, y=None) -> float:
        """Mean log-likelihood of the samples.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)
        y : ignored

        Returns
        -------
        float
            Nats per sample.
        """
        return float(np.mean(self.score_samples(X)))

    def predict_proba(self, X) -> np.ndarray:
        """Posterior probability of each component for each sample.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray, shape (n_samples, n_components)
            Rows sum to 1.
        """
        X = self._x(X)
        return _taskseq.gmm_predict_proba(self.weights_, self.means_, self.covariances_, X)

    def predict(self, X) -> np.ndarray:
        """Most probable component of each sample.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray of int, shape (n_samples,)
        """
        return np.argmax(self.predict_proba(X), axis=1)

    def _n_parameters(self) -> int:
        h, d = self.means_.shape
        return h * d * (d + 1) // 2 + h * d + h - 1

    def bic(self, X) -> float:
        """Bayesian information criterion on X (lower is better).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        float
            ``-2 n score(X) + p ln n`` with p the number of free parameters.
        """
        X = self._x(X)
        return -2 * self.score(X) * X.shape[0] + self._n_parameters() * np.log(X.shape[0])

    def aic(self, X) -> float:
        """Akaike information criterion on X (lower is better).

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        float
            ``-2 n score(X) + 2 p`` with p the number of free parameters.
        """
        X = self._x(X)
        return -2 * self.score(X) * X.shape[0] + 2 * self._n_parameters()

    def sample(self, n_samples: int = 1):
        """Draws samples from the fitted mixture (taskseq's generator, seeded by ``random_state``).

        Parameters
        ----------
        n_samples : int, default 1
            Refused with an error naming the estimate when the samples would not fit in memory.

        Returns
        -------
        X : ndarray, shape (n_samples, n_features)
            Samples grouped by component.
        labels : ndarray of int, shape (n_samples,)
            The component of each sample.
        """
        self._check_fitted()
        if not isinstance(n_samples, numbers.Integral) or n_samples < 1:
            raise ValueError(f"n_samples: must be an integer >= 1, got {n_samples!r}")
        return _taskseq.gmm_sample(self.weights_, self.means_, self.covariances_, int(n_samples), _seed(self.random_state))

    def regress(self, X_in, in_dims=(0,), *, cov_jitter: float = 1e-8):
        """Gaussian mixture regression: condition on the dimensions `in_dims` at each row of `X_in`.

        Parameters
        ----------
        X_in : array_like, shape (T, len(in_dims)), or (T,) or a number for one input dimension
        in_dims : int or sequence of int, default (0,)
            The conditioning dimensions (time is column 0 in taskseq's models).
        cov_jitter : float, default 1e-8
            Added to each output covariance diagonal (docs/METHOD.md 2.2).

        Returns
        -------
        mean : ndarray, shape (T, D_out) ((D_out,) for a number)
        cov : ndarray, shape (T, D_out, D_out) ((D_out, D_out) for a number)
            The moment-matched conditional Gaussians over the remaining dimensions, in order.

        Notes
        -----
        The conditioned model is compiled on the first call and reused while the parameters and
        the arguments stay the same; the fitted arrays are then read-only (assign new arrays, or
        refit, to change the model).
        """
        # The conditioned model is built once per (parameters, in_dims, cov_jitter) and kept until
        # weights_, means_ or covariances_ are replaced (fit, warm start, assignment); fitted
        # arrays are read-only, so they cannot change under it in place.
        key = (in_dims if isinstance(in_dims, int) else tuple(in_dims), cov_jitter)
        cache = self.__dict__.get("_gmr")
        if (cache is None or cache[0] != key or cache[1] is not self.__dict__.get("weights_")
                or cache[2] is not self.__dict__.get("means_") or cache[3] is not self.__dict__.get("covariances_")):
            cache = self._gmr_model(key, in_dims, cov_jitter)
        out = cache[4].predict(X_in)
        if out is not None:
            return out
        # Lists, other dtypes, non-contiguous or wrongly shaped input: convert and check here.
        n_in = cache[5]
        X = _floats(X_in, "X_in")
        if X.ndim == 0 and n_in == 1:
            return cache[4].predict(float(X))
        if X.ndim == 1 and n_in == 1:
            X = X[:, None]
        X = _array(X, "X_in", 2, (None, n_in), f"(T, {n_in})")
        return cache[4].predict(X)

    def __getstate__(self):
        # The compiled regressor of regress() is a cache: rebuilt on demand, never pickled.
        parent = getattr(super(), "__getstate__", None)
        state = dict(parent() if parent is not None else self.__dict__)
        state.pop("_gmr", None)
        return state

    def _gmr_model(self, key, in_dims, cov_jitter):
        """Builds and caches the compiled regressor of :meth:`regress`."""
        self._check_fitted()
        in_dims = [int(i) for i in (in_dims if isinstance(in_dims, (list, tuple, np.ndarray)) else (in_dims,))]
        if not np.isfinite(cov_jitter) or cov_jitter < 0:
            raise ValueError(f"cov_jitter: must be finite and >= 0, got {cov_jitter}")
        for name in ("weights_", "means_", "covariances_"):
            getattr(self, name).flags.writeable = False
        model = _taskseq.GmrModel(self.weights_, self.means_, self.covariances_, in_dims, float(cov_jitter))
        cache = (key, self.weights_, self.means_, self.covariances_, model, len(in_dims))
        self.__dict__["_gmr"] = cache
        return cache


def _frame_arrays(frames, n: Optional[int], name: str):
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


class _EmSettings(_Settings):
    """The EM settings of the mixtures without Euclidean ``*_init`` arguments (:class:`PoseMixture`,
    :class:`TaskParameterizedGMM`): :class:`GaussianMixture`'s others, checked the same way."""

    _settings = ["n_components", "tol", "reg_covar", "max_iter", "n_init", "init_params", "random_state"]
    # GaussianMixture._check_settings reads covariance_type.
    covariance_type = "full"

    def __init__(self, n_components: int = 1, *, tol: float = 1e-3, reg_covar: float = 1e-6, max_iter: int = 100,
                 n_init: int = 1, init_params: str = "kmeans", random_state=None):
        self.n_components = n_components
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.init_params = init_params
        self.random_state = random_state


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
    ``lower_bound_``; for positions ``means_`` (J, H, 4) and ``covariances_`` (J, H, 4, 4) in each
    frame's coordinates, for poses ``frames_`` (J fitted :class:`PoseMixture`, frame coordinates).

    Examples
    --------
    >>> tp = TaskParameterizedGMM(5, init_params="time").fit(t, X, {"base": ([0, 0, 0], None),
    ...                                                          "object": (object_positions, None)})
    >>> gm = tp.reproduce({"base": [0, 0, 0], "object": [0.3, 0.1, 0.05]})
    >>> mean, cov = gm.regress(t_plan)
    """


    def __repr__(self) -> str:
        return f"TaskParameterizedGMM(n_components={self.n_components}, init_params={self.init_params!r})"

    def fit(self, t, X, frames, quaternions=None) -> "TaskParameterizedGMM":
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
            out = _taskseq.tp_pose_fit(t, X, Q, positions, quats, int(self.n_components), float(self.tol),
                                       float(self.reg_covar), int(self.max_iter), int(self.n_init),
                                       str(self.init_params), _seed(self.random_state))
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
            out = _taskseq.tpgmm_fit(t, X, positions, quats, int(self.n_components), float(self.tol), float(self.reg_covar),
                                     int(self.max_iter), int(self.n_init), str(self.init_params), _seed(self.random_state))
            self.weights_ = out["weights"]
            self.means_ = out["means"]
            self.covariances_ = out["covariances"]
            self.space_ = "position"
            self.__dict__.pop("frames_", None)
        self.converged_ = bool(out["converged"])
        self.n_iter_ = int(out["n_iter"])
        self.lower_bound_ = float(out["lower_bound"])
        return self

    def reproduce(self, frames):
        """The mixture in the base frame for new frame poses.

        Parameters
        ----------
        frames : dict or list
            One pose per frame, as in :meth:`fit` but with a single position (3,) and orientation
            (4,) or None each; a dict must name the fitted frames (``frame_names_``).

        Returns
        -------
        GaussianMixture or PoseMixture
            H components over ``[t, x, y, z]`` (a :class:`PoseMixture` for a pose model);
            ``.regress(t)`` gives the adapted path.
        """
        if not hasattr(self, "space_"):
            raise NotFittedError("this TaskParameterizedGMM is not fitted yet; call fit(t, X, frames) first")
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
            out = _taskseq.tp_pose_reproduce([f._params() for f in self.frames_], positions, quats)
            pm = PoseMixture(int(self.n_components))
            pm._set(out)
            return pm
        w, m, c = _taskseq.tpgmm_reproduce(self.weights_, self.means_, self.covariances_, positions, quats)
        return GaussianMixture.from_params(w, m, c)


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


    def __repr__(self) -> str:
        return f"PoseMixture(n_components={self.n_components}, init_params={self.init_params!r})"

    @staticmethod
    def _data(t, positions, quaternions):
        t = _array(t, "t", 1, shape_text="(n,)")
        n = t.shape[0]
        return (t, _array(positions, "positions", 2, (n, 3), f"({n}, 3)"),
                _array(quaternions, "quaternions", 2, (n, 4), f"({n}, 4) as (qx, qy, qz, qw)"))

    def fit(self, t, positions, quaternions) -> "PoseMixture":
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
            ``covariances_`` (H, 7, 7), ``converged_``, ``n_iter_``, ``lower_bound_``.
        """
        GaussianMixture._check_settings(self)
        t, p, q = self._data(t, positions, quaternions)
        out = _taskseq.pose_gmm_fit(t, p, q, int(self.n_components), float(self.tol), float(self.reg_covar),
                                    int(self.max_iter), int(self.n_init), str(self.init_params), _seed(self.random_state))
        self._set(out)
        return self

    def _set(self, out) -> None:
        for name in ("weights", "means_t", "means_p", "means_q", "covariances"):
            setattr(self, name + "_", out[name])
        self.converged_ = bool(out.get("converged", False))
        self.n_iter_ = int(out.get("n_iter", 0))
        self.lower_bound_ = float(out.get("lower_bound", -np.inf))
        self.karcher_iter_max_ = int(out.get("karcher_iter_max", 0))

    @classmethod
    def from_params(cls, weights, means_t, means_p, means_q, covariances) -> "PoseMixture":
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

    def _params(self):
        if not hasattr(self, "means_q_"):
            raise NotFittedError("this PoseMixture is not fitted yet; call fit(t, positions, quaternions) or use from_params")
        return self.weights_, self.means_t_, self.means_p_, self.means_q_, self.covariances_

    def score_samples(self, t, positions, quaternions) -> np.ndarray:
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

    def score(self, t, positions, quaternions) -> float:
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

    def predict_proba(self, t, positions, quaternions) -> np.ndarray:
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

    def regress(self, t):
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


def pose_product(positions, quaternions, covariances, weights):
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


def gaussian_product(means, covariances, weights):
    """Activation-weighted Gaussian product of K tasks at T steps (docs/METHOD.md 3.1, precision form).

    A step where exactly one task has a non-zero weight returns that task's Gaussian unchanged.

    Parameters
    ----------
    means : array_like, shape (K, T, D)
    covariances : array_like, shape (K, T, D, D)
    weights : array_like, shape (K, T)
        Non-negative; at least one positive per step.

    Returns
    -------
    mean : ndarray, shape (T, D)
    cov : ndarray, shape (T, D, D)
    """
    means = _array(means, "means", 3, shape_text="(K, T, D)")
    k, t, d = means.shape
    covariances = _array(covariances, "covariances", 4, (k, t, d, d))
    weights = _array(weights, "weights", 2, (k, t))
    return _taskseq.gaussian_product(means, covariances, weights)


def kl_gaussian(m0, S0, m1, S1) -> float:
    """KL divergence ``KL(N(m0, S0) || N(m1, S1))``.

    Parameters
    ----------
    m0, m1 : array_like, shape (D,)
    S0, S1 : array_like, shape (D, D)

    Returns
    -------
    float
        Nats.
    """
    m0 = _array(m0, "m0", 1)
    d = m0.shape[0]
    return _taskseq.kl_gaussian(m0, _array(S0, "S0", 2, (d, d)), _array(m1, "m1", 1, (d,)), _array(S1, "S1", 2, (d, d)))


def kl_variational(weights, means, covariances, m, S) -> float:
    """The variational KL of a mixture against a Gaussian (docs/METHOD.md 3.6).

    Parameters
    ----------
    weights : array_like, shape (K,)
    means : array_like, shape (K, D)
    covariances : array_like, shape (K, D, D)
    m : array_like, shape (D,)
    S : array_like, shape (D, D)

    Returns
    -------
    float
        Nats.
    """
    means = _array(means, "means", 2, shape_text="(K, D)")
    k, d = means.shape
    return _taskseq.kl_variational(_array(weights, "weights", 1, (k,)), means, _array(covariances, "covariances", 3, (k, d, d)),
                                   _array(m, "m", 1, (d,)), _array(S, "S", 2, (d, d)))


def _robot_from_state(text, base, tip, joints, locked):
    """Rebuilds a pickled :class:`Robot`."""
    return Robot.from_urdf_string(text, base, tip, joints=joints, locked=locked)


class Robot:
    """A serial chain from a URDF: forward kinematics and Jacobians in the base-link frame.

    Build one with :meth:`from_urdf` (a file) or :meth:`from_urdf_string`. ``joints`` selects the
    active joints (default: every movable joint between base and tip); chain joints that are not
    active are locked at ``locked[name]``, else at 0 (or mid-limit where 0 is outside the limits).
    """

    def __init__(self, inner):
        self._inner = inner

    def __reduce__(self):
        # Pickled as the URDF text and chain options it was built from (pickle, copy.deepcopy,
        # multiprocessing, joblib and Ray all go through this).
        return (_robot_from_state, self._inner._state())

    @classmethod
    def from_urdf(cls, path, base: str, tip: str, joints=None, locked=None) -> "Robot":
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
    def from_urdf_string(cls, text: str, base: str, tip: str, joints=None, locked=None) -> "Robot":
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
    def joint_names(self) -> list:
        """Active joint names, base to tip."""
        return self._inner.joint_names

    @property
    def dof(self) -> int:
        """Number of active joints d."""
        return self._inner.dof

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (d,), -inf for continuous joints."""
        return self._inner.lower

    @property
    def upper(self) -> np.ndarray:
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

    def _q(self, q) -> np.ndarray:
        return _array(q, "q", 1, (self.dof,))

    def _Q(self, Q) -> np.ndarray:
        columns = getattr(Q, "columns", None)
        if columns is not None:
            # A DataFrame: its columns are matched to joint_names by name, in any order.
            names = [str(c) for c in columns]
            missing = [j for j in self.joint_names if j not in names]
            if missing:
                raise ValueError(f"Q: the DataFrame lacks the joint column(s) {missing}; its columns are {names}")
            Q = Q[self.joint_names].to_numpy(dtype=np.float64)
        return _array(Q, "Q", 2, (None, self.dof), f"(n, {self.dof})")

    def fk(self, q):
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

    def jacobian(self, q, full: bool = False) -> np.ndarray:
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

    def fk_batch(self, Q) -> np.ndarray:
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

    def jacobian_batch(self, Q, full: bool = False) -> np.ndarray:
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

    def fk_jacobian_batch(self, Q):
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

    def __init__(self, inner):
        self._inner = inner
        self._arrays = {}

    def __reduce__(self):
        # Pickle and deepcopy carry the compiled result (bit-exact, CBOR); the read-only array
        # cache is rebuilt on first access.
        return (PlanResult, (self._inner,))

    def _array(self, name):
        # Built once from the core result and returned read-only: an access in a loop costs a
        # dict lookup, and a write raises instead of being silently lost on the next access.
        if name in self._arrays:
            return self._arrays[name]
        a = getattr(self._inner, name)
        if a is not None:
            a.flags.writeable = False
        self._arrays[name] = a
        return a

    t = property(lambda self: self._array("t"), doc="Grid times (N,), read-only.")
    q = property(lambda self: self._array("q"), doc="Optimized joint trajectory q* (N, d), read-only.")
    x = property(lambda self: self._array("x"), doc="Achieved positions FK(q*) (N, 3), read-only.")
    x_ref = property(lambda self: self._array("x_ref"), doc="Blended Cartesian mean (N, 3), read-only.")
    x_ref_cov = property(lambda self: self._array("x_ref_cov"), doc="Blended Cartesian covariance (N, 3, 3), read-only.")
    q_ik = property(lambda self: self._array("q_ik"), doc="Plain IK trajectory, Theta = 0 (N, d), read-only.")
    activations = property(lambda self: self._array("activations"), doc="Task activations (N, K); rows sum to 1; read-only.")
    cost_history = property(lambda self: self._array("cost_history"), doc="Noise-free cost per repetition and update (R, U + 1); NaN after an early stop; read-only.")
    theta = property(lambda self: self._array("theta"), doc="The best null-space parameters Theta (O, d), read-only.")
    space = property(lambda self: self._inner.space, doc='"position" or "pose": what the hand tracks.')
    x_quat = property(lambda self: self._array("x_quat"), doc="Pose plans: FK orientation of q* (N, 4), (qx, qy, qz, qw) with qw >= 0, read-only; None for position plans.")
    x_ref_quat = property(lambda self: self._array("x_ref_quat"), doc="Pose plans: blended orientation (N, 4), (qx, qy, qz, qw) with qw >= 0, read-only; None for position plans.")
    x_ref_pose_cov = property(lambda self: self._array("x_ref_pose_cov"), doc="Pose plans: blended covariance on [position; rotation vector] (N, 6, 6), read-only; None for position plans.")
    orientation_error_max = property(lambda self: self._inner.orientation_error_max, doc="Pose plans: max angle (rad) between FK(q*) and the orientation reference; None for position plans.")
    cost_initial = property(lambda self: self._inner.cost_initial, doc="J_KL of Theta = 0 (plain IK).")
    cost_final = property(lambda self: self._inner.cost_final, doc="J_KL of the returned plan.")
    tracking_error_max = property(lambda self: self._inner.tracking_error_max, doc="max |FK(q*) - x_ref| in metres.")
    joint_names = property(lambda self: self._inner.joint_names, doc="Active joint names, chain order.")
    task_names = property(lambda self: self._inner.task_names, doc="Task names, schedule order.")

    def task_references(self) -> dict:
        """Per-task GMR references on the plan's grid.

        Returns
        -------
        dict
            ``{task: {"x_mean" (N, 3), "x_cov" (N, 3, 3), "q_mean" (N, d), "q_cov" (N, d, d)}}`` as
            numpy arrays (metres, radians); pose tasks add ``"quat_mean"`` (N, 4) and ``"pose_cov"``
            (N, 6, 6).
        """
        return self._inner.task_references()

    def summary(self) -> dict:
        """The same dict as the CLI's summary.json.

        Returns
        -------
        dict
            Costs, tracking errors (metres; radians for orientations), limit violations, the optimizer
            that ran and why, per-start reports, timings (seconds) and warnings.
        """
        return json.loads(self._inner.summary_json())

    def write_mcap(self, path, format: str = "ros2", start_time: float = 0.0) -> None:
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

    def write_csv(self, path) -> None:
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


def _pose_part(key: str, value, where: str):
    """A ``position`` (3,) or ``orientation`` (4,) of a frame or via-point, as a list."""
    if key == "position":
        return _array(value, f"{where}['position']", 1, (3,)).tolist()
    return _array(value, f"{where}['orientation']", 1, (4,), "(4,) as (qx, qy, qz, qw)").tolist()


def _pose(value, name: str) -> dict:
    """A frame's pose of ``frames_at_plan``: a dict with ``position`` (3,) and optional
    ``orientation`` (4,), or a position alone."""
    if not isinstance(value, dict):
        return {"position": _array(value, name, 1, (3,)).tolist()}
    unknown = sorted(set(value) - {"position", "orientation"})
    if unknown:
        raise ValueError(f"{name}: unknown key {unknown[0]!r} (a pose has 'position' and 'orientation')")
    return {k: _pose_part(k, v, name) for k, v in value.items() if v is not None}


def _via_points(value, name: str) -> list:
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


def _task_overrides(cfg: dict, frames_at_plan, via) -> dict:
    """The schedule dict with `frames_at_plan` and `via` ({task name: value}) put into its tasks;
    a value of the wrong shape is a ``ValueError`` naming the argument and the shape expected."""
    tasks = cfg.get("tasks")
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


class _ProgressBar:
    """``plan(progress=True)``: a tqdm bar when tqdm is installed, else a one-line bar on stderr;
    nothing when stderr is not a terminal."""

    def __init__(self, desc: str = "optimizing", unit: str = "update"):
        import sys

        self._desc, self._unit = desc, unit
        self._bar, self._tty = None, sys.stderr.isatty()
        if not self._tty:
            return
        try:
            from tqdm.auto import tqdm
        except ImportError:
            tqdm = None
        self._tqdm = tqdm

    def __call__(self, p: dict) -> None:
        if not self._tty:
            return
        import sys

        if self._tqdm is not None:
            if self._bar is None:
                self._bar = self._tqdm(total=p["total"], desc=self._desc, unit=self._unit)
            self._bar.total = p["total"]
            self._bar.n = p["done"]
            self._bar.set_postfix(cost=f"{p['cost']:.1f}", refresh=True)
        else:
            width = 30
            filled = int(width * p["done"] / max(p["total"], 1))
            sys.stderr.write(f"\r{self._desc} [{'=' * filled}{' ' * (width - filled)}] {p['done']}/{p['total']} "
                             f"cost {p['cost']:.1f}")
            sys.stderr.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self._tty and self._tqdm is None:
            import sys

            sys.stderr.write("\n")


def plan(schedule, *, threads: Optional[int] = None, seed: Optional[int] = None, frames_at_plan=None,
         via=None, progress=None) -> PlanResult:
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


def _plan(schedule, threads, seed, frames_at_plan, via, callback) -> PlanResult:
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


def read_joint_states(path, topic: str = "/joint_states"):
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


def demos_from_joints(robot, t, Q, *, rate: float = 100.0, segments=None, at_rest: bool = False,
                      rest_speed: float = 0.05, rest_duration: float = 0.5):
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
    inner = robot._inner if hasattr(robot, "_inner") else robot
    return _taskseq.demos_from_joints(inner, t, Q, float(rate),
                                  None if segments is None else [(float(a), float(b)) for a, b in segments],
                                  bool(at_rest), float(rest_speed), float(rest_duration))


def align_dtw(reference, Q) -> np.ndarray:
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


from ._sweep import sweep  # noqa: E402  (the sweep module uses the helpers above)
