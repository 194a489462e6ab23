"""The README's Python install, as a newcomer runs it: its shell block (`pip install
./crates/taskseq-py`, then a first plan) run as written in a fresh virtual environment, first on
PATH (pip fetches maturin and builds the extension with the machine's Rust toolchain). The plan it
prints equals the suite's wheel's."""

import os
import subprocess
import sys

from conftest import ROOT
from test_readme import README

import taskseq


def test_the_readme_s_pip_install_into_a_fresh_venv_plans(tmp_path):
    (line, body, _), = [b for b in README if "pip install ./crates/taskseq-py" in b[1]]
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    # The build shares the workspace's target folder (cargo's default for a workspace member), so
    # it reuses what the suite's own release build compiled.
    env = {**os.environ, "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}", "VIRTUAL_ENV": str(venv),
           "MATURIN_NO_INSTALL_RUST": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    run = subprocess.run(["bash", "-euo", "pipefail", "-c", body], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=1800)
    assert run.returncode == 0, f"README.md:{line}\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    printed = float(run.stdout.split()[-1])
    where = subprocess.run([str(venv / "bin" / "python"), "-c", "import taskseq; print(taskseq.__file__)"],
                           capture_output=True, text=True, cwd=tmp_path, check=True).stdout
    assert where.startswith(str(venv)), "the fresh venv's own install was planned with"
    ours = taskseq.plan(ROOT / "assets" / "icub" / "pick_and_clean.json").summary()["cost_final"]
    assert printed == ours
