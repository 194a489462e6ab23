"""The README's Python install, as a newcomer runs it: `pip install ./crates/taskseq-py` into a
fresh virtual environment (pip fetches maturin and builds the extension with the machine's Rust
toolchain), then `import taskseq` and a first plan, which equals the suite's wheel's."""

import json
import os
import subprocess
import sys

from conftest import ROOT

import taskseq


def test_pip_install_from_the_source_tree_into_a_fresh_venv_plans(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    # The build shares the workspace's target folder (cargo's default for a workspace member), so
    # it reuses what the suite's own release build compiled.
    env = {**os.environ, "MATURIN_NO_INSTALL_RUST": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    env.pop("VIRTUAL_ENV", None)
    run = subprocess.run([str(python), "-m", "pip", "install", "--quiet", str(ROOT / "crates" / "taskseq-py")],
                         capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    first_plan = (
        "import json, taskseq\n"
        "r = taskseq.plan('assets/icub/pick_and_clean.json', threads=2)\n"
        "print(json.dumps({'version': taskseq.__version__, 'cost': r.summary()['cost_final'],\n"
        "                  'file': taskseq.__file__}))\n"
    )
    run = subprocess.run([str(python), "-c", first_plan], capture_output=True, text=True, cwd=ROOT, env=env)
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout)
    assert got["file"].startswith(str(venv)), "the fresh venv's own install was imported"
    assert got["version"] == taskseq.__version__
    ours = taskseq.plan(ROOT / "assets" / "icub" / "pick_and_clean.json", threads=2).summary()["cost_final"]
    assert got["cost"] == ours
