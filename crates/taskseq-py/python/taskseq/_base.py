"""The estimator base: ``get_params`` / ``set_params`` over constructor arguments, and
scikit-learn's base classes and exceptions when scikit-learn is installed (never required)."""

from __future__ import annotations

from typing import Any, TypeVar

__all__ = ["_HAVE_SKLEARN", "_GaussianMixtureBases", "_Settings", "_sk_validate_data", "ConvergenceWarning", "NotFittedError"]


_S = TypeVar("_S", bound="_Settings")


class _Settings:
    """get_params / set_params over the constructor arguments named in ``_settings``."""

    _settings: list[str] = []

    def get_params(self, deep: bool = True) -> dict[str, Any]:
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

    def set_params(self: _S, **params: Any) -> _S:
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
    from sklearn.utils.validation import validate_data as _sk_validate_data

    _HAVE_SKLEARN = True
    _GaussianMixtureBases: tuple[type, ...] = (_SkDensityMixin, _SkBaseEstimator)
except ImportError:  # pragma: no cover - exercised where scikit-learn is not installed
    _HAVE_SKLEARN = False

    # The type checker reads scikit-learn's classes (the imports above); these stand in without it.
    class NotFittedError(ValueError, AttributeError):  # type: ignore[no-redef]
        """Raised when a model is used before it is fitted (scikit-learn's class when installed)."""

    class ConvergenceWarning(UserWarning):  # type: ignore[no-redef]
        """Warned when EM stops at max_iter (scikit-learn's class when installed)."""

    _GaussianMixtureBases = (_Settings,)
