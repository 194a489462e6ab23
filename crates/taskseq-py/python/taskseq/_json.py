"""Python values to the JSON the core reads: schedules given as dicts, sweep variants and the
``frames_at_plan`` / ``via`` overrides of :func:`taskseq.plan`.

numpy arrays and numpy scalars become lists and numbers; a NaN or an infinity, a key that is not
a string or a value JSON cannot hold is a ``ValueError`` that names where it is, in the
schedule's own notation (``schedule: tasks[0].via[1].position[2] is nan``).
"""

from __future__ import annotations

import json
import math
import numbers
import os
from typing import Any, Optional, Union

import numpy as np

from ._taskseq import TaskseqError

__all__ = ["to_json", "dumps", "schedule_source"]


def _where(path: str, step: Union[int, str]) -> str:
    if isinstance(step, int):
        return f"{path}[{step}]"
    return f"{path}.{step}" if path else str(step)


def to_json(value: object, name: str, path: str = "") -> Any:
    """``value`` as plain JSON data (dicts, lists, str, int, float, bool, None).

    ``name`` is the argument (``schedule``, ``variants``); ``path`` the place inside it.
    """
    here = f"{name}: {path}" if path else name
    if value is None or isinstance(value, (str, bool)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biufU":
            raise ValueError(f"{here}: an array of {value.dtype} is not numbers or strings")
        return to_json(value.tolist(), name, path)
    if isinstance(value, np.generic):
        return to_json(value.item(), name, path)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{here} is {v}, not a finite number (JSON has no NaN or infinity)")
        return v
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{here}: the key {k!r} is not a string")
            out[k] = to_json(v, name, _where(path, k))
        return out
    if isinstance(value, (list, tuple)):
        return [to_json(v, name, _where(path, i)) for i, v in enumerate(value)]
    raise ValueError(f"{here}: a {type(value).__name__} is not a JSON value (expected a number, string, bool, "
                     "None, list, dict or numpy array)")


def dumps(value: object, name: str) -> str:
    """``json.dumps`` of :func:`to_json`."""
    return json.dumps(to_json(value, name), allow_nan=False)


def schedule_source(schedule: Union[str, os.PathLike[str], dict[str, Any]]) -> tuple[str, Optional[str], str]:
    """(schedule JSON text, source path or None, base folder) of a schedule given as a path (its
    relative paths resolve against its folder; bad JSON raises TaskseqError naming the line) or
    a dict (against the current directory)."""
    if isinstance(schedule, dict):
        return dumps(schedule, "schedule"), None, os.getcwd()
    if isinstance(schedule, (str, os.PathLike)):
        path = os.fspath(schedule)
        with open(path, encoding="utf-8") as f:
            text = f.read()
        try:
            json.loads(text)
        except json.JSONDecodeError as exc:
            raise TaskseqError(f"{path}:{exc.lineno}:{exc.colno}: {exc.msg}") from None
        return text, path, os.path.dirname(os.path.abspath(path))
    raise ValueError(f"schedule: expected a path or a dict, got {type(schedule).__name__}")
