"""The progress bar of :func:`taskseq.plan` and :func:`taskseq.sweep`."""

from __future__ import annotations

from typing import Any


class _ProgressBar:
    """``plan(progress=True)``: a tqdm bar when tqdm is installed, else a one-line bar on stderr;
    nothing when stderr is not a terminal."""

    _desc: str
    _unit: str
    _bar: Any  # the tqdm bar, once the first update came
    _tty: bool
    _tqdm: Any  # tqdm's class, or None (only set on a terminal)

    def __init__(self, desc: str = "optimizing", unit: str = "update") -> None:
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

    def __call__(self, p: dict[str, Any]) -> None:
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
