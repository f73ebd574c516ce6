"""read_demos on ROS 2 bags: the tests write the bags themselves with rosbags (no ROS install)."""

from __future__ import annotations

import numpy as np
import pytest

rosbags = pytest.importorskip("rosbags")

from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from gmrgp import DemoFileError, read_demos  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def _header(t, frame="base"):
    sec = int(np.floor(t))
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _pose(p, q):
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                       orientation=T["geometry_msgs/msg/Quaternion"](w=q[0], x=q[1], y=q[2], z=q[3]))


def _path(t):
    """A demonstrated pose: position (3,) and unit quaternion (w, x, y, z) at time t."""
    angle = 0.3 * t
    return np.array([0.4 + 0.1 * t, -0.05 * t, 0.3 - 0.02 * t**2]), np.array([np.cos(angle / 2), 0.0, 0.0,
                                                                               np.sin(angle / 2)])


def _write(path, messages, storage=StoragePlugin.MCAP):
    """messages: list of (topic, msgtype, t, msg)."""
    with Writer(path, version=9, storage_plugin=storage) as writer:
        conns = {}
        for topic, msgtype, t, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
            writer.write(conns[topic], int(round(t * 1e9)), TS.serialize_cdr(msg, msgtype))


TIMES = 100.0 + 0.01 * np.arange(50)


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_pose_stamped_bags_are_one_demonstration_each(tmp_path, storage):
    for k in range(2):
        msgs = [("/demo/pose", "geometry_msgs/msg/PoseStamped", t,
                 T["geometry_msgs/msg/PoseStamped"](header=_header(t), pose=_pose(*_path(t - TIMES[0] + k))))
                for t in TIMES]
        _write(tmp_path / f"bag{k}", msgs, storage)
    demos = read_demos(tmp_path, topic="/demo/pose")
    assert len(demos) == 2 and demos.output_names == ("x", "y", "z", "qw", "qx", "qy", "qz")
    for k in range(2):
        expected = np.array([np.r_[_path(t - TIMES[0] + k)] for t in TIMES])
        assert np.allclose(demos[k], expected, atol=1e-12)
        assert np.allclose(demos.times[k], TIMES - TIMES[0], atol=1e-9)


def test_tf_reads_the_named_child_frame_only(tmp_path):
    msgs = []
    for t in TIMES:
        p, q = _path(t - TIMES[0])
        tool = T["geometry_msgs/msg/TransformStamped"](
            header=_header(t), child_frame_id="tool",
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](w=q[0], x=q[1], y=q[2], z=q[3])))
        other = T["geometry_msgs/msg/TransformStamped"](
            header=_header(t), child_frame_id="camera",
            transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=9.0, y=9.0, z=9.0),
                                                       rotation=T["geometry_msgs/msg/Quaternion"](w=1.0, x=0.0, y=0.0,
                                                                                                  z=0.0)))
        msgs.append(("/tf", "tf2_msgs/msg/TFMessage", t, T["tf2_msgs/msg/TFMessage"](transforms=[other, tool])))
    _write(tmp_path / "tf_bag", msgs)
    demos = read_demos(tmp_path / "tf_bag", topic="/tf", child_frame="tool")
    assert len(demos) == 1 and demos[0].shape == (len(TIMES), 7)
    assert np.allclose(demos[0][:, :3], [_path(t - TIMES[0])[0] for t in TIMES])
    with pytest.raises(DemoFileError, match="no message on '/tf' with child frame 'gripper'"):
        read_demos(tmp_path / "tf_bag", topic="/tf", child_frame="gripper")


def _planar_fk(q):
    """A two-link planar arm's tip (link lengths 0.4 and 0.3), an independent 'robot' for the reader."""
    return np.array([0.4 * np.cos(q[0]) + 0.3 * np.cos(q[0] + q[1]), 0.4 * np.sin(q[0]) + 0.3 * np.sin(q[0] + q[1])])


def test_joint_states_go_through_the_given_forward_kinematics_and_a_topic_splits_them(tmp_path):
    msgs = []
    for t in TIMES:
        q = [0.2 + t - TIMES[0], -0.5 * (t - TIMES[0])]
        # the message lists a distractor joint first, and the arm's joints in reverse order
        msgs.append(("/joint_states", "sensor_msgs/msg/JointState", t, T["sensor_msgs/msg/JointState"](
            header=_header(t), name=["finger", "j2", "j1"], position=np.array([0.04, q[1], q[0]]),
            velocity=np.zeros(3), effort=np.zeros(3))))
    split_at = TIMES[25] - 0.005
    msgs.append(("/demo/start", "std_msgs/msg/Empty", split_at, T["std_msgs/msg/Empty"]()))
    msgs.sort(key=lambda m: m[2])
    _write(tmp_path / "joints", msgs)
    demos = read_demos(tmp_path / "joints", topic="/joint_states", forward_kinematics=_planar_fk,
                       joint_names=["j1", "j2"], split_topic="/demo/start")
    assert len(demos) == 2 and [len(d) for d in demos] == [25, 25]
    expected = np.array([_planar_fk([0.2 + t - TIMES[0], -0.5 * (t - TIMES[0])]) for t in TIMES])
    assert np.allclose(np.vstack(list(demos)), expected, atol=1e-12)
    assert demos.times[1][0] == 0.0
    with pytest.raises(ValueError, match="forward_kinematics"):
        read_demos(tmp_path / "joints", topic="/joint_states")


def test_a_missing_topic_lists_the_bag_topics(tmp_path):
    t = TIMES[0]
    _write(tmp_path / "b", [("/demo/pose", "geometry_msgs/msg/PoseStamped", t,
                             T["geometry_msgs/msg/PoseStamped"](header=_header(t), pose=_pose(*_path(0.0))))])
    with pytest.raises(DemoFileError, match="/demo/pose"):
        read_demos(tmp_path / "b", topic="/pose")
