"""The two scenarios the experiment scripts plan, as schedule dicts with absolute paths.

- `icub(name)`: a shipped iCub schedule (`assets/icub/<name>`), e.g. the default
  `pick_and_clean.json` or the paper's `pick_and_clean_paper.json`;
- `arm5(folder)`: the 5-joint test arm's reach + wipe problem (`tests/fixtures/arm5.urdf`, the
  test suite's generator), written into `folder`.
"""

import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "python"))
from conftest import write_two_task_problem  # noqa: E402


def icub(name="pick_and_clean.json"):
    cfg = json.loads((ROOT / "assets" / "icub" / name).read_text())
    cfg["robot"]["urdf"] = str(ROOT / "assets" / "icub" / "model.urdf")
    for t in cfg["tasks"]:
        t["demos"] = [str(ROOT / "assets" / "icub" / d) for d in t["demos"]]
    cfg.setdefault("ik", {})
    cfg.setdefault("optimizer", {})
    return cfg


def arm5(folder):
    schedule = write_two_task_problem(folder)
    cfg = json.loads(schedule.read_text())
    cfg["robot"]["urdf"] = str(folder / "arm5.urdf")
    for t in cfg["tasks"]:
        t["demos"] = [str(folder / d) for d in t["demos"]]
    return cfg
