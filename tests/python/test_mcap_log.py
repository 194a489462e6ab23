"""The CLI's MCAP log read back with the official `mcap` reader, validated with `jsonschema`."""

import json
import subprocess

import jsonschema
import pytest
from mcap.reader import make_reader

from conftest import taskseq_bin, write_two_task_problem

CHANNELS = {
    "/robot_description": "taskseq.RobotDescription",
    "/tf": "foxglove.FrameTransforms",
    "/joint_states": "foxglove.JointStates",
    "/joint_states/ik": "foxglove.JointStates",
    "/cartesian/blended": "taskseq.GaussianStamped",
    "/cartesian/achieved": "foxglove.PoseInFrame",
    "/reference/cartesian/reach": "taskseq.GaussianStamped",
    "/reference/cartesian/wipe": "taskseq.GaussianStamped",
    "/reference/joints/reach": "taskseq.JointGaussianStamped",
    "/reference/joints/wipe": "taskseq.JointGaussianStamped",
    "/activation": "taskseq.Activation",
    "/optimizer/cost": "taskseq.OptimizerCost",
}


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mcap")
    schedule = write_two_task_problem(folder)
    out = folder / "out"
    run = subprocess.run([str(taskseq_bin()), "plan", "--schedule", str(schedule), "--out", str(out), "--json", "-q", "--log-format", "foxglove-json"],
                         capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    return out, json.loads(run.stdout)


def test_every_channel_is_present_with_its_schema_and_valid_messages(planned):
    out, summary = planned
    n_steps = summary["n_steps"]
    with open(out / "plan.mcap", "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        assert len(s.chunk_indexes) > 0, "chunked with indexes"
        topics = {c.topic: s.schemas[c.schema_id] for c in s.channels.values()}
        assert set(CHANNELS) <= set(topics)
        validators = {}
        for topic, name in CHANNELS.items():
            schema = topics[topic]
            assert schema.name == name and schema.encoding == "jsonschema"
            validators[topic] = jsonschema.Draft202012Validator(json.loads(schema.data))
        counts = {t: 0 for t in CHANNELS}
        last_time = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            doc = json.loads(message.data)
            validators[channel.topic].validate(doc)
            counts[channel.topic] += 1
            assert message.log_time >= last_time.get(channel.topic, 0), f"log time goes back on {channel.topic}"
            last_time[channel.topic] = message.log_time
            if "timestamp" in doc and channel.topic != "/optimizer/cost":
                assert doc["timestamp"]["sec"] * 10**9 + doc["timestamp"]["nsec"] == message.log_time
        assert counts["/robot_description"] == 1
        for topic in CHANNELS:
            if topic not in ("/robot_description", "/optimizer/cost"):
                assert counts[topic] == n_steps, topic
        assert counts["/optimizer/cost"] == sum(len(h) for h in summary["cost_history"])
        meta = list(reader.iter_metadata())
        assert [m.name for m in meta] == ["taskseq"]
        assert {"version", "seed", "threads", "schedule"} <= set(meta[0].metadata)
        assert meta[0].metadata["threads"] == str(summary["threads"])


def test_messages_carry_the_plan(planned):
    out, summary = planned
    with open(out / "plan.mcap", "rb") as f:
        reader = make_reader(f)
        js = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/joint_states"])]
    f.close()
    names = [j["name"] for j in js[0]["joints"]]
    assert names == summary["joint_names"]
    import numpy as np

    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    q = np.array([[j["position"] for j in m["joints"]] for m in js])
    np.testing.assert_array_equal(q, rows[:, 1:1 + len(names)])
    with open(out / "plan.mcap", "rb") as f:
        costs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/optimizer/cost"])]
    hist = summary["cost_history"]
    assert [c["cost"] for c in costs] == [c for h in hist for c in h]
