"""Gaussian mixtures in Euclidean space (:class:`GaussianMixture`, scikit-learn's estimator with
GMR) and the blending and cost primitives of the method (docs/METHOD.md 2, 3.1, 3.6)."""

from __future__ import annotations

import numbers
import warnings
from typing import TYPE_CHECKING, Any, Optional, Protocol, Sequence, Union, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _taskseq
from ._base import _HAVE_SKLEARN, ConvergenceWarning, NotFittedError, _GaussianMixtureBases, _Settings
from ._validation import _array, _floats, _seed

if _HAVE_SKLEARN:
    from ._base import _sk_validate_data

#: A Gaussian (or a batch of them) as GMR returns it: (mean, covariance).
_MeanCov = tuple[NDArray[np.float64], NDArray[np.float64]]
#: What GaussianMixture.regress keeps in ``__dict__["_gmr"]``: (key, weights_, means_, covariances_,
#: compiled regressor, number of input dimensions).
_GmrCache = tuple[tuple[Any, float], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                  _taskseq.GmrModel, int]


class _EmModel(Protocol):
    """What :meth:`GaussianMixture._check_settings` and :func:`_em` read: the EM settings of any of
    the mixtures (GaussianMixture, PoseMixture, TaskParameterizedGMM)."""

    covariance_type: str
    n_components: int
    tol: float
    reg_covar: float
    max_iter: int
    n_init: int
    init_params: str
    random_state: Any


# The bases are scikit-learn's when it is installed, else _Settings (chosen at import, _base.py);
# a type checker cannot follow a starred base, so get_params / set_params are declared below.
class GaussianMixture(*_GaussianMixtureBases):  # type: ignore[misc]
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

    n_components: int
    covariance_type: str
    tol: float
    reg_covar: float
    max_iter: int
    n_init: int
    init_params: str
    weights_init: Optional[ArrayLike]
    means_init: Optional[ArrayLike]
    precisions_init: Optional[ArrayLike]
    random_state: Any
    warm_start: bool
    verbose: int
    verbose_interval: int
    weights_: NDArray[np.float64]
    means_: NDArray[np.float64]
    covariances_: NDArray[np.float64]
    precisions_: NDArray[np.float64]
    precisions_cholesky_: NDArray[np.float64]
    converged_: bool
    n_iter_: int
    lower_bound_: float
    lower_bounds_: list[float]
    n_features_in_: int
    feature_names_in_: NDArray[Any]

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
        weights_init: Optional[ArrayLike] = None,
        means_init: Optional[ArrayLike] = None,
        precisions_init: Optional[ArrayLike] = None,
        random_state: Any = None,
        warm_start: bool = False,
        verbose: int = 0,
        verbose_interval: int = 10,
    ) -> None:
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

    _settings: list[str] = ["n_components", "covariance_type", "tol", "reg_covar", "max_iter", "n_init", "init_params",
                 "weights_init", "means_init", "precisions_init", "random_state", "warm_start", "verbose",
                 "verbose_interval"]

    if TYPE_CHECKING:  # inherited (scikit-learn's BaseEstimator, else _Settings); see the class statement
        def get_params(self, deep: bool = True) -> dict[str, Any]: ...

        def set_params(self, **params: Any) -> GaussianMixture: ...

    if not _HAVE_SKLEARN:  # scikit-learn's BaseEstimator gives the repr otherwise
        def __repr__(self) -> str:
            return f"GaussianMixture(n_components={self.n_components}, init_params={self.init_params!r})"

    def _check_settings(self: _EmModel) -> None:
        if self.covariance_type != "full":
            raise ValueError(f"covariance_type: only 'full' is supported, got {self.covariance_type!r}")
        for name in ("n_components", "max_iter", "n_init"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        for name in ("tol", "reg_covar"):
            v = getattr(self, name)
            # numpy's stubs take float, not the numbers.Real ABC that v is narrowed to here.
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not np.isfinite(v) or v < 0:  # type: ignore[call-overload]
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")

    @classmethod
    def from_params(cls, weights: ArrayLike, means: ArrayLike, covariances: ArrayLike) -> GaussianMixture:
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

    def _set_fitted(self, weights: ArrayLike, means: ArrayLike, covariances: ArrayLike) -> None:
        self.weights_ = np.asarray(weights, dtype=np.float64)
        self.means_ = np.asarray(means, dtype=np.float64)
        self.covariances_ = np.asarray(covariances, dtype=np.float64)
        chol = np.linalg.cholesky(self.covariances_)
        eye = np.eye(self.means_.shape[1])
        self.precisions_cholesky_ = np.stack([np.linalg.solve(c, eye).T for c in chol])
        self.precisions_ = np.einsum("hij,hkj->hik", self.precisions_cholesky_, self.precisions_cholesky_)
        self.n_features_in_ = self.means_.shape[1]

    def _validate_X(self, X: ArrayLike, reset: bool) -> NDArray[np.float64]:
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

    def fit(self, X: ArrayLike, y: Any = None) -> GaussianMixture:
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
        w0: Optional[NDArray[np.float64]]
        m0: Optional[NDArray[np.float64]]
        p0: Optional[NDArray[np.float64]]
        if warm:
            w0, m0, p0, n_init = self.weights_, self.means_, self.precisions_, 1
        else:
            w0 = None if self.weights_init is None else _array(self.weights_init, "weights_init", 1, (h,))
            m0 = None if self.means_init is None else _array(self.means_init, "means_init", 2, (h, d))
            p0 = None if self.precisions_init is None else _array(self.precisions_init, "precisions_init", 3, (h, d, d))
            n_init = int(self.n_init)
        out = _taskseq.gmm_fit(X, _em(self, n_init), w0, m0, p0)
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

    def fit_predict(self, X: ArrayLike, y: Any = None) -> NDArray[np.int64]:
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

    def _x(self, X: ArrayLike) -> NDArray[np.float64]:
        self._check_fitted()
        return self._validate_X(X, reset=False)

    def score_samples(self, X: ArrayLike) -> NDArray[np.float64]:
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

    def score(self, X: ArrayLike, y: Any = None) -> float:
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

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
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

    def predict(self, X: ArrayLike) -> NDArray[np.int64]:
        """Most probable component of each sample.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray of int, shape (n_samples,)
        """
        labels: NDArray[np.int64] = np.argmax(self.predict_proba(X), axis=1)
        return labels

    def _n_parameters(self) -> int:
        h, d = self.means_.shape
        n: int = h * d * (d + 1) // 2 + h * d + h - 1
        return n

    def bic(self, X: ArrayLike) -> float:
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
        bic: float = -2 * self.score(X) * X.shape[0] + self._n_parameters() * np.log(X.shape[0])
        return bic

    def aic(self, X: ArrayLike) -> float:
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
        aic: float = -2 * self.score(X) * X.shape[0] + 2 * self._n_parameters()
        return aic

    def sample(self, n_samples: int = 1) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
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

    def regress(self, X_in: ArrayLike, in_dims: Union[int, Sequence[int]] = (0,), *,
                cov_jitter: float = 1e-8) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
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
        cache: Optional[_GmrCache] = self.__dict__.get("_gmr")
        if (cache is None or cache[0] != key or cache[1] is not self.__dict__.get("weights_")
                or cache[2] is not self.__dict__.get("means_") or cache[3] is not self.__dict__.get("covariances_")):
            cache = self._gmr_model(key, in_dims, cov_jitter)
        out = cache[4].predict(X_in)
        if out is not None:
            return out
        # Lists, other dtypes, non-contiguous or wrongly shaped input: convert and check here.
        n_in = cache[5]
        X = _floats(X_in, "X_in")
        # The compiled regressor returns None only for input it does not read itself; a float and
        # a C-contiguous float64 (T, n_in) array it always reads.
        if X.ndim == 0 and n_in == 1:
            return cast(_MeanCov, cache[4].predict(float(X)))
        if X.ndim == 1 and n_in == 1:
            X = X[:, None]
        X = _array(X, "X_in", 2, (None, n_in), f"(T, {n_in})")
        return cast(_MeanCov, cache[4].predict(X))

    def __getstate__(self) -> dict[str, Any]:
        # The compiled regressor of regress() is a cache: rebuilt on demand, never pickled.
        parent = getattr(super(), "__getstate__", None)
        state = dict(parent() if parent is not None else self.__dict__)
        state.pop("_gmr", None)
        return state

    def _gmr_model(self, key: tuple[Any, float], in_dims: Any, cov_jitter: float) -> _GmrCache:
        """Builds and caches the compiled regressor of :meth:`regress`."""
        self._check_fitted()
        in_dims = [int(i) for i in (in_dims if isinstance(in_dims, (list, tuple, np.ndarray)) else (in_dims,))]
        if not np.isfinite(cov_jitter) or cov_jitter < 0:
            raise ValueError(f"cov_jitter: must be finite and >= 0, got {cov_jitter}")
        for name in ("weights_", "means_", "covariances_"):
            getattr(self, name).flags.writeable = False
        model = _taskseq.GmrModel(self.weights_, self.means_, self.covariances_, in_dims, float(cov_jitter))
        cache: _GmrCache = (key, self.weights_, self.means_, self.covariances_, model, len(in_dims))
        self.__dict__["_gmr"] = cache
        return cache


def _em(model: _EmModel, n_init: Optional[int] = None) -> _taskseq._EmSettings:
    """The seven EM settings the core's fits take, from a model's attributes (checked first by
    :meth:`GaussianMixture._check_settings`); ``n_init`` overrides the model's (a warm start runs once)."""
    GaussianMixture._check_settings(model)
    return {"n_components": int(model.n_components), "tol": float(model.tol), "reg_covar": float(model.reg_covar),
            "max_iter": int(model.max_iter), "n_init": int(model.n_init if n_init is None else n_init),
            "init_params": str(model.init_params), "seed": _seed(model.random_state)}


class _EmSettings(_Settings):
    """The EM settings of the mixtures without Euclidean ``*_init`` arguments (:class:`PoseMixture`,
    :class:`TaskParameterizedGMM`): :class:`GaussianMixture`'s others, checked the same way."""

    _settings = ["n_components", "tol", "reg_covar", "max_iter", "n_init", "init_params", "random_state"]
    # GaussianMixture._check_settings reads covariance_type.
    covariance_type: str = "full"
    n_components: int
    tol: float
    reg_covar: float
    max_iter: int
    n_init: int
    init_params: str
    random_state: Any

    def __init__(self, n_components: int = 1, *, tol: float = 1e-3, reg_covar: float = 1e-6, max_iter: int = 100,
                 n_init: int = 1, init_params: str = "kmeans", random_state: Any = None) -> None:
        self.n_components = n_components
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.init_params = init_params
        self.random_state = random_state


def gaussian_product(means: ArrayLike, covariances: ArrayLike,
                     weights: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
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


def kl_gaussian(m0: ArrayLike, S0: ArrayLike, m1: ArrayLike, S1: ArrayLike) -> float:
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


def kl_variational(weights: ArrayLike, means: ArrayLike, covariances: ArrayLike, m: ArrayLike, S: ArrayLike) -> float:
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
