"""EM of the learned task sequence against hmmlearn's HMM on the same data.

Ten generated whole-sequence demonstrations (tests/python/sequence_data.py: three tasks warped by
up to 20 % each, ~1500 samples of 13 features), K = 3 tasks of 3 states: `taskseq.SequenceModel`
(explicit durations) against hmmlearn's `GaussianHMM` (left-to-right, full covariances, started
from an equal split), both fitted to convergence (tol 1e-4), with the switch-time error of each.
"""

import pathlib
import sys
import time

import numpy as np

import taskseq

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "tests" / "python"))
from sequence_data import DT, demonstrations, hmm_switch_times, switch_error  # noqa: E402


def main():
    data = demonstrations(10, 3, seed=3)
    demos = [(t, X) for t, X, _ in data]
    truth, durations = [s for _, _, s in data], [len(t) * DT for t, _, _ in data]
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        model = taskseq.SequenceModel(3, states_per_task=3).fit(demos)
        runs.append(time.perf_counter() - t0)
    ours = float(np.median(runs))
    t0 = time.perf_counter()
    found, hmm = hmm_switch_times(demos, 3)
    peer = time.perf_counter() - t0
    print(f"EM, 10 x ~1500 samples x 13 features, K = 3 x 3 states (samples {sum(len(t) for t, _ in demos)})")
    print(f"  taskseq SequenceModel  {ours:8.3f} s  ({model.n_iter_} iterations after the 1-state start)  "
          f"switch error {100 * switch_error(model.switch_times_, truth, durations):.3f} %")
    print(f"  hmmlearn GaussianHMM   {peer:8.3f} s  ({hmm.monitor_.iter} iterations)  "
          f"switch error {100 * switch_error(found, truth, durations):.3f} %")
    print(f"  ratio (hmmlearn / taskseq) {peer / ours:.2f}x")


if __name__ == "__main__":
    main()
