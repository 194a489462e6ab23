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
  :class:`PlanResult` with numpy arrays, the CLI's summary, MCAP log and trajectory CSV, and
  :meth:`PlanResult.resample` turns it into a :class:`Resampled` trajectory at a controller's rate;
- :class:`Executor` runs a plan on a robot, one control period at a time, from the measured
  posture, following objects that move;
- :class:`AskTell` runs the plan's optimizer one batch at a time on costs measured on the robot;
- :class:`SequenceModel` learns the sequence of tasks itself from demonstrations of the whole job,
  and :func:`learn_sequence` turns it into a schedule :func:`plan` plans.

Every array argument accepts anything numpy converts to float64; shapes and finiteness are checked
with a ``ValueError`` naming the argument. Errors from the core raise :class:`TaskseqError`, a
``ValueError`` subclass. Computations release the GIL.
"""

from __future__ import annotations

from . import _taskseq
from ._asktell import AskTell
from ._base import _HAVE_SKLEARN, ConvergenceWarning, NotFittedError  # noqa: F401  (_HAVE_SKLEARN: tests)
from ._execute import Executor
from ._frames import TaskParameterizedGMM
from ._mixture import GaussianMixture, gaussian_product, kl_gaussian, kl_variational
from ._motion import Resampled
from ._planning import PlanResult, plan
from ._pose import PoseMixture, pose_product
from ._recordings import align_dtw, demos_from_joints, read_joint_states
from ._robot import Robot
from ._sequence import SequenceModel, learn_sequence
from ._sweep import sweep
from ._taskseq import TaskseqError
from ._validation import _array  # noqa: F401  (the compiled module checks arguments with it)

__version__ = _taskseq.__version__

__all__ = [
    "GaussianMixture",
    "PlanResult",
    "Resampled",
    "Executor",
    "AskTell",
    "SequenceModel",
    "learn_sequence",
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
