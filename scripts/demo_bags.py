"""Write the shipped iCub demonstrations as ROS 2 bags (rosbag2, MCAP storage, CDR), one bag per
demonstration, as a robot recording them would: sensor_msgs/msg/JointState on /joint_states,
stamped in Unix time. The input for `taskseq demos import` and for schedules that name bags.

    .venv/bin/python scripts/demo_bags.py [OUT]       (default taskseq-out/bags)

writes OUT/<task>/demo_<i>/ (metadata.yaml + .mcap) and OUT/pick_and_clean_bags.json, the
example schedule planning straight from the bags.
"""

import json
import pathlib
import sys

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

ROOT = pathlib.Path(__file__).resolve().parents[1]
TS = get_typestore(Stores.ROS2_HUMBLE)
JOINT_STATE = TS.types["sensor_msgs/msg/JointState"]
HEADER = TS.types["std_msgs/msg/Header"]
TIME = TS.types["builtin_interfaces/msg/Time"]
UNIX_START = 1_765_000_000_000_000_000  # 2025-12-06, in ns


def write_bag(path, t_ns, names, Q, *, topic="/joint_states", stamp=True, extra=None):
    """A rosbag2 MCAP bag of JointState messages with header stamps (0 when `stamp` is false) and
    log times `t_ns`; `extra(writer, k, ns)` may add messages of other topics."""
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, JOINT_STATE.__msgtype__, typestore=TS)
        for k, (ns, q) in enumerate(zip(t_ns, Q)):
            st = TIME(sec=int(ns // 10**9), nanosec=int(ns % 10**9)) if stamp else TIME(sec=0, nanosec=0)
            msg = JOINT_STATE(header=HEADER(stamp=st, frame_id=""), name=list(names),
                              position=np.ascontiguousarray(q, dtype=np.float64),
                              velocity=np.zeros(0), effort=np.zeros(0))
            w.write(conn, int(ns), TS.serialize_cdr(msg, JOINT_STATE.__msgtype__))
            if extra is not None:
                extra(w, k, int(ns))


def main(out: pathlib.Path) -> None:
    cfg = json.loads((ROOT / "assets" / "icub" / "pick_and_clean.json").read_text())
    cfg["robot"]["urdf"] = str(ROOT / "assets" / "icub" / "model.urdf")
    start = UNIX_START
    for task in cfg["tasks"]:
        for i, f in enumerate(sorted((ROOT / "assets" / "icub" / "demos" / task["name"]).glob("*.csv"))):
            header = f.read_text().splitlines()[0].split(",")
            data = np.loadtxt(f, delimiter=",", skiprows=1)
            joints = [h for h in header if h not in ("t", "x", "y", "z")]
            bag = out / task["name"] / f"demo_{i}"
            bag.parent.mkdir(parents=True, exist_ok=True)
            if bag.exists():
                raise SystemExit(f"{bag} exists; remove {out} first")
            t_ns = start + np.round(data[:, header.index("t")] * 1e9).astype(np.int64)
            write_bag(bag, t_ns, joints, data[:, [header.index(j) for j in joints]])
            start = int(t_ns[-1]) + 60 * 10**9  # the next recording a minute later
        task["demos"] = [str(out / task["name"] / "demo_*")]
    (out / "pick_and_clean_bags.json").write_text(json.dumps(cfg, indent=2) + "\n")
    print(f"wrote the bags and {out / 'pick_and_clean_bags.json'}")


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "taskseq-out/bags").resolve())
