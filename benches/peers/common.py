"""Shared helpers of the side-by-side peer benchmarks: data loading and timing."""

import pathlib
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
ICUB = ROOT / "assets" / "icub"


def median_time(fn, repeat: int = 7, min_time: float = 0.2) -> float:
    """Median over `repeat` runs of the mean time of `fn()`, each run long enough to be measurable."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt >= min_time or n >= 1 << 16:
            break
        n *= 2
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        runs.append((time.perf_counter() - t0) / n)
    return float(np.median(runs))


def demos(task: str, samples: int = 1000, m: int = 5):
    """Rows [t, x, y, z] and [t, q...] of the first `samples` samples of `m` shipped demonstrations."""
    cart, joint = [], []
    for i in range(m):
        a = np.loadtxt(ICUB / "demos" / task / f"demo_{i}.csv", delimiter=",", skiprows=1)[:samples]
        cart.append(a[:, :4])
        joint.append(np.column_stack([a[:, 0], a[:, 4:]]))
    return np.vstack(cart), np.vstack(joint)


def report(name: str, ours: float, peer: float, peer_name: str) -> None:
    """One result line: both times and the ratio peer / ours (> 1: taskseq is faster)."""
    print(f"{name:<44} taskseq {ours * 1e3:10.4f} ms   {peer_name} {peer * 1e3:10.4f} ms   ratio {peer / ours:8.2f}x")
