"""Argument checks shared by the package: numbers-only float64 arrays of a checked shape, and
scikit-learn's ``random_state``."""

from __future__ import annotations

import numbers
import secrets
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import NDArray


def _check_numbers(value: object, name: str) -> None:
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


def _floats(value: object, name: str) -> NDArray[np.float64]:
    """``np.asarray(value, dtype=float64)`` of numbers only (:func:`_check_numbers`)."""
    _check_numbers(value, name)
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot convert to a float64 array ({exc})") from None


def _array(value: object, name: str, ndim: int, shape: Optional[Sequence[Optional[int]]] = None,
           shape_text: str = "") -> NDArray[np.float64]:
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


def _seed(random_state: Any) -> int:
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
