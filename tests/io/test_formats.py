"""C3D and MCAP in, beliefs out as MCAP: files written with those libraries, read by ours."""

from __future__ import annotations

import json

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.io import formats

c3d = pytest.importorskip("c3d")
mcap_writer = pytest.importorskip("mcap.writer")


def _write_c3d(path, wrist_mm, other_mm, rate=100.0, hidden=()):
    writer = c3d.Writer(point_rate=rate)
    writer.set_point_labels(["HEAD", "RWRIST"])
    frames = []
    for j in range(wrist_mm.shape[0]):
        points = np.zeros((2, 5), dtype=np.float32)
        points[0, :3], points[1, :3] = other_mm[j], wrist_mm[j]
        points[1, 3] = -1.0 if j in hidden else 0.0
        frames.append((points, np.zeros((0, 0), dtype=np.float32)))
    writer.add_frames(frames)
    with open(path, "wb") as handle:
        writer.write(handle)


@pytest.mark.filterwarnings("ignore:No analog data")
def test_c3d_marker_in_metres_with_gaps(tmp_path):
    rng = np.random.default_rng(0)
    wrist = 1000 * np.cumsum(rng.normal(0, 0.002, (50, 3)), axis=0) + 500.0
    _write_c3d(tmp_path / "trial.c3d", wrist, np.zeros((50, 3)), hidden=(10, 11))
    t, xyz = formats.read_c3d_marker(tmp_path / "trial.c3d", "RWRIST")
    np.testing.assert_allclose(t, np.arange(50) / 100.0)
    seen = np.ones(50, bool)
    seen[[10, 11]] = False
    np.testing.assert_allclose(xyz[seen], wrist[seen] / 1000.0, atol=1e-6)
    assert np.isnan(xyz[~seen]).all()
    with pytest.raises(ValueError, match="No marker 'LWRIST'.*RWRIST"):
        formats.read_c3d_marker(tmp_path / "trial.c3d", "LWRIST")
    (tmp_path / "junk.c3d").write_bytes(b"not a c3d file at all" * 10)
    with pytest.raises(ValueError, match="not a C3D file"):
        formats.read_c3d_marker(tmp_path / "junk.c3d", "RWRIST")


def _write_positions_mcap(path, t, xyz, topic="/wrist"):
    with open(path, "wb") as handle:
        writer = mcap_writer.Writer(handle)
        writer.start()
        schema = writer.register_schema("Point", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel(topic, "json", schema)
        other = writer.register_channel("/other", "json", schema)
        for j, (tj, p) in enumerate(zip(t, xyz, strict=True)):
            stamp = int(round((100.0 + tj) * 1e9))
            body = {"position": {"x": p[0], "y": p[1], "z": None if np.isnan(p[2]) else p[2]}}
            writer.add_message(channel, stamp, json.dumps(body).encode(), stamp, j)
            writer.add_message(other, stamp, b'{"x": 0, "y": 0, "z": 0}', stamp, j)
        writer.finish()


def test_mcap_positions_become_a_session(tmp_path):
    t = np.linspace(0.0, 2.0, 41)
    xyz = np.stack([t, t**2, np.sin(t)], axis=1)
    xyz[5, 2] = np.nan
    _write_positions_mcap(tmp_path / "bag.mcap", t, xyz)
    session = formats.read_mcap_positions(tmp_path / "bag.mcap", "/wrist")
    np.testing.assert_allclose(session.t, t, atol=1e-9)
    np.testing.assert_allclose(session.y, xyz, atol=1e-12)
    with pytest.raises(ValueError, match="No messages on '/hand'.*'/wrist'"):
        formats.read_mcap_positions(tmp_path / "bag.mcap", "/hand")


def test_beliefs_round_trip_through_mcap(tmp_path, library, toy_data):
    demo = toy_data["screw_handover"][0]
    online = pf.OnlineFilter(library, "kalman", record=True)
    robot = []
    for j in range(0, 60, 3):
        online.update(demo.t[j], demo.human[j])
        robot.append(online.predict_robot_mean(np.array([demo.t[j]]))[0])
    history = online.history()
    path = formats.write_beliefs_mcap(tmp_path / "run.mcap", history, np.array(robot))
    back = formats.read_beliefs_mcap(path)
    beliefs, joints = back[formats.BELIEF_TOPIC], back[formats.ROBOT_TOPIC]
    assert len(beliefs) == len(joints) == history.t.size
    k = history.names.index("screw_handover")
    got = [b["tasks"]["screw_handover"]["phase"] for b in beliefs]
    np.testing.assert_allclose(got, history.phase[:, k])
    np.testing.assert_allclose([b["t"] for b in beliefs], history.t)
    assert beliefs[-1]["task"] == "screw_handover"
    np.testing.assert_allclose(joints[-1]["joints"], robot[-1])
    with pytest.raises(ValueError, match="Expected robot with shape"):
        formats.write_beliefs_mcap(tmp_path / "bad.mcap", history, np.zeros((3, 7)))
    assert not (tmp_path / "bad.mcap").exists()


POINT_STAMPED = """std_msgs/Header header
geometry_msgs/Point point
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""


def test_ros2_point_stamped_bag_becomes_a_session(tmp_path):
    ros2_writer = pytest.importorskip("mcap_ros2.writer")
    t = np.linspace(0.0, 1.0, 11)
    xyz = np.stack([np.cos(t), np.sin(t), t], axis=1)
    with open(tmp_path / "ros2.mcap", "wb") as handle:
        writer = ros2_writer.Writer(handle)
        schema = writer.register_msgdef("geometry_msgs/msg/PointStamped", POINT_STAMPED)
        for tj, p in zip(t, xyz, strict=True):
            stamp = int(round((5.0 + tj) * 1e9))
            message = {
                "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "world"},
                "point": {"x": p[0], "y": p[1], "z": p[2]},
            }
            writer.write_message("/wrist", schema, message, log_time=stamp, publish_time=stamp)
        writer.finish()
    session = formats.read_mcap_positions(tmp_path / "ros2.mcap", "/wrist")
    np.testing.assert_allclose(session.t, t, atol=1e-9)
    np.testing.assert_allclose(session.y, xyz, atol=1e-12)
