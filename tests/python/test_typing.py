"""The package's type annotations: they live in the .py modules (py.typed, no hand-kept
__init__.pyi), so a type checker must accept the installed package under ``mypy --strict``, and
every public function and method must annotate every parameter and its return value."""

import inspect
import os
import subprocess
import sys
import typing

import pytest

import taskseq
from conftest import ROOT

PYPROJECT = ROOT / "crates" / "taskseq-py" / "pyproject.toml"
PACKAGE_DIR = os.path.dirname(os.path.abspath(taskseq.__file__))


def _require_mypy():
    try:
        import mypy  # noqa: F401
    except ImportError:
        pytest.fail("mypy is not installed: pip install -r tests/requirements.txt")


def test_mypy_strict_accepts_the_installed_package(tmp_path):
    _require_mypy()
    # `-p taskseq` from an empty folder: mypy finds the package where this interpreter imports it
    # from (site-packages), not the source tree; -v logs the files it checks, to make sure of that.
    env = {k: v for k, v in os.environ.items() if k != "MYPYPATH"}
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--config-file", str(PYPROJECT), "--python-executable",
         sys.executable, "--cache-dir", str(tmp_path / "mypy-cache"), "-v", "-p", "taskseq"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    log = [line for line in proc.stderr.splitlines() if not line.startswith(("LOG:", "TRACE:"))]
    report = f"mypy exited {proc.returncode}:\n{proc.stdout}\n" + "\n".join(log)
    status = proc.returncode  # (not proc itself in the assert: pytest would print all of its -v log)
    assert status == 0, report
    modules = sorted(n for n in os.listdir(PACKAGE_DIR) if n.endswith((".py", ".pyi")))
    assert "__init__.pyi" not in modules, "a hand-written __init__.pyi would hide the inline annotations"
    for name in modules:
        assert os.path.join(PACKAGE_DIR, name) in proc.stderr, f"mypy did not check {name} of {PACKAGE_DIR}\n{report}"


def test_stub_of_the_compiled_module_matches_it(tmp_path):
    """_taskseq.pyi declares what the extension exports (every function and class, their members,
    parameter names and defaults), as mypy's stubtest finds it at run time."""
    _require_mypy()
    env = {k: v for k, v in os.environ.items() if k != "MYPYPATH"}
    proc = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "taskseq._taskseq", "--mypy-config-file", str(PYPROJECT)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    status = proc.returncode
    assert status == 0, f"stubtest exited {status}:\n{proc.stdout}\n{proc.stderr}"


def _public_callables():
    """(qualified name, function) of every public function of ``taskseq.__all__`` and every public
    method, property getter and ``__init__`` of its classes that taskseq defines (methods inherited
    from scikit-learn or builtins are theirs)."""
    out = []
    for name in taskseq.__all__:
        obj = getattr(taskseq, name)
        if inspect.isfunction(obj):
            out.append((name, obj))
        elif inspect.isclass(obj):
            for attr in sorted(dir(obj)):
                if attr.startswith("_") and attr != "__init__":
                    continue
                raw = inspect.getattr_static(obj, attr)
                if isinstance(raw, property):
                    func = raw.fget
                elif isinstance(raw, (staticmethod, classmethod)):
                    func = raw.__func__
                else:
                    func = raw
                if inspect.isfunction(func) and func.__module__.startswith("taskseq"):
                    out.append((f"{name}.{attr}", func))
    return out


PUBLIC = _public_callables()


def test_the_public_api_is_found():
    names = {n for n, _ in PUBLIC}
    for expected in ("plan", "sweep", "GaussianMixture.__init__", "GaussianMixture.regress", "GaussianMixture.from_params",
                     "PoseMixture.fit", "TaskParameterizedGMM.reproduce", "Robot.from_urdf", "Robot.dof",
                     "PlanResult.x_quat", "PlanResult.summary", "read_joint_states", "align_dtw"):
        assert expected in names


@pytest.mark.parametrize("name,func", PUBLIC, ids=[n for n, _ in PUBLIC])
def test_public_callable_is_annotated(name, func):
    sig = inspect.signature(func)
    params = list(sig.parameters.values())
    if params and params[0].name in ("self", "cls"):
        params = params[1:]
    missing = [p.name for p in params if p.annotation is inspect.Parameter.empty]
    assert not missing, f"{name}: parameters without an annotation: {missing}"
    assert sig.return_annotation is not inspect.Signature.empty, f"{name}: no return annotation"
    # The annotations are strings (from __future__ import annotations): they must resolve too.
    hints = typing.get_type_hints(func)
    assert "return" in hints
