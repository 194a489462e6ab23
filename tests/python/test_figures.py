"""Every figure of every shipped schedule's plan renders (rsvg-convert, Debian's librsvg2-bin,
installed by scripts/test.sh) and reads at a glance: cost.svg turns logarithmic when the costs
span more than 20x and marks the run the plan comes from, joints.svg shades what lies beyond the
position limits, velocity.svg draws the velocities against their limits."""

import json
import shutil
import struct
import subprocess

import pytest

from conftest import ROOT, taskseq_bin

SCHEDULES = sorted((ROOT / "assets").glob("*/*.json"))


def png_size(path):
    """(width, height) from a PNG's IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    done = {}
    for schedule in SCHEDULES:
        run = subprocess.run([str(taskseq_bin()), "plan", "--schedule", str(schedule), "--out",
                              str(out / schedule.parent.name / schedule.stem), "--threads", "2", "-q"],
                             capture_output=True, text=True)
        assert run.returncode == 0, f"{schedule}: {run.stderr}"
        done[f"{schedule.parent.name}/{schedule.stem}"] = out / schedule.parent.name / schedule.stem
    return done


def test_every_figure_of_every_shipped_schedule_renders(plans, tmp_path):
    rsvg = shutil.which("rsvg-convert")
    assert rsvg, "rsvg-convert is missing: scripts/test.sh installs librsvg2-bin"
    count = 0
    for name, folder in plans.items():
        figures = sorted((folder / "figures").glob("*.svg"))
        expected = {"cartesian", "activation", "joints", "cost", "path3d", "velocity"}
        assert expected <= {f.stem for f in figures}, name
        for svg in figures:
            png = tmp_path / f"{name.replace('/', '-')}-{svg.stem}.png"
            run = subprocess.run([rsvg, svg, "-o", png], capture_output=True, text=True)
            assert run.returncode == 0 and not run.stderr, f"{name}/{svg.name}: {run.stderr}"
            w, h = png_size(png)
            assert w >= 600 and h >= 300, (name, svg.name, w, h)
            assert png.stat().st_size > 5000, f"{name}/{svg.name} renders nearly empty"
            count += 1
    print(f"\n{count} figures of {len(plans)} plans rendered")


def test_the_cost_figure_shows_the_descent_and_the_chosen_run(plans):
    for name, folder in plans.items():
        summary = json.loads((folder / "summary.json").read_text())
        costs = [c for run in summary["cost_history"] for c in run if c is not None] + [summary["cost_initial"]]
        svg = (folder / "figures" / "cost.svg").read_text()
        spans = max(costs) / min(costs) >= 20
        assert ("log scale" in svg) == spans, name
        assert "chosen: " in svg and "best: J = " in svg, name
    # The default plan's random starts begin near 1e11: its axis is logarithmic.
    assert "log scale" in (plans["icub/pick_and_clean"] / "figures" / "cost.svg").read_text()


def test_limits_are_drawn_where_the_joints_come_near_them(plans):
    shaded = [name for name, folder in plans.items()
              if 'opacity="0.12" fill="#6E5032"' in (folder / "figures" / "joints.svg").read_text()]
    print(f"\nposition limits in view: {shaded}")
    assert shaded, "no shipped plan comes within half a panel of a joint limit"
    for folder in plans.values():
        svg = (folder / "figures" / "velocity.svg").read_text()
        assert "optimized q*" in svg and "plain IK" in svg


def test_frames_and_via_points_are_drawn_where_the_plan_and_the_demonstrations_have_them(plans, tmp_path):
    cartesian = (plans["icub/reach_and_place"] / "figures" / "cartesian.svg").read_text()
    path3d = (plans["icub/reach_and_place"] / "figures" / "path3d.svg").read_text()
    for frame in ("object", "target"):
        assert f"frame {frame} at plan time" in cartesian and f"frame {frame} in the demonstrations" in cartesian
        assert f"{frame} (plan)" in path3d
    assert "via-points (±2σ)" not in cartesian
    # The same plan pulled through a via-point: a triangle with its ±2σ bar in each panel.
    cfg = json.loads((ROOT / "assets" / "icub" / "reach_and_place.json").read_text())
    cfg["robot"]["urdf"] = str(ROOT / "assets" / "icub" / cfg["robot"]["urdf"])
    cfg["tasks"][0]["demos"] = [str(ROOT / "assets" / "icub" / d) for d in cfg["tasks"][0]["demos"]]
    cfg["tasks"][0]["via"] = [{"t": 4.0, "position": [-0.26, 0.1, 0.1], "std": 0.005}]
    (tmp_path / "via.json").write_text(json.dumps(cfg))
    run = subprocess.run([str(taskseq_bin()), "plan", "--schedule", str(tmp_path / "via.json"), "--out",
                          str(tmp_path / "via"), "-q"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "via-points (±2σ)" in (tmp_path / "via" / "figures" / "cartesian.svg").read_text()
    # The title names them; the legend has them once drawn.
    assert path3d.count("via-points") == 1
    assert (tmp_path / "via" / "figures" / "path3d.svg").read_text().count("via-points") == 2
    summary = json.loads((tmp_path / "via" / "summary.json").read_text())
    assert summary["via_points"][0]["position"] == [-0.26, 0.1, 0.1]


def test_the_panda_showcase_draws_both_objects_and_its_via_point(plans):
    folder = plans["panda/pour_and_wipe"]
    cartesian = (folder / "figures" / "cartesian.svg").read_text()
    path3d = (folder / "figures" / "path3d.svg").read_text()
    for task, frame in (("grasp", "cup"), ("pour", "cup"), ("pour", "glass"), ("wipe", "glass")):
        assert f"{task}: frame {frame} at plan time" in cartesian, (task, frame)
    for frame in ("cup", "glass"):
        assert f"{frame} (plan)" in path3d
    assert "via-points (±2σ)" in cartesian and path3d.count("via-points") == 2
    # Limits: velocity.svg names each joint's velocity limit, the schedule's.
    velocity = (folder / "figures" / "velocity.svg").read_text()
    for j, v in enumerate([2.174] * 4 + [2.609] * 3):
        assert f"panda_joint{j + 1} (limit ±{v})" in velocity
