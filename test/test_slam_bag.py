"""`s2l slam-bag`: slam_node on a recorded robot's bag, scored against its ground truth; a
static tree recorded late, or in several messages, or without QoS, is played first."""

import json
import shutil

import numpy as np
import pytest
from graph_nodes import CorridorDriver, UpsideDownCorridor
from rclpy.serialization import deserialize_message, serialize_message
from nav_msgs.msg import Odometry
from tf2_msgs.msg import TFMessage

from s2l_slam.bag.io import BagWriter, read_bag
from s2l_slam.cli import main as s2l
from s2l_slam.harness import Harness
from s2l_slam.nodes.player_node import PlayerNode
from s2l_slam.nodes.recorder_node import RecorderNode
from s2l_slam.nodes.slam_node import SlamNode
from s2l_slam.slam.io import read_tum, write_tum
from s2l_slam.slam.slam import Slam


def test_slam_bag_maps_a_recorded_robot_and_scores_it_against_its_truth(tmp_path, capsys):
    bag = tmp_path / "robot"
    with Harness() as h:  # a robot's recording: /scan, /odom, /clock and a /tf_static chain
        h.add(UpsideDownCorridor)
        h.add(RecorderNode, output=str(bag))
        h.run()
    k = np.arange(UpsideDownCorridor.ticks)
    truth = write_tum(tmp_path / "truth.tum", 0.1 * (k + 1), np.column_stack([0.05 * k, 0.0 * k, 0.0 * k]))
    out, metrics = tmp_path / "out", tmp_path / "metrics.json"
    assert s2l(["slam-bag", str(bag), "--truth", str(truth), "--out", str(out), "--json", str(metrics)]) == 0
    m = json.loads(metrics.read_text())
    assert m["scans"] == len(k) and m["scans_dropped"] == 0 and m["poses_paired"] == len(k)
    assert m["ate_rmse_aligned_m"] < 0.02 and m["ate_rmse_anchored_m"] < 0.05
    assert m["ms_per_scan_p50"] > 0 and all((out / f).is_file() for f in ("map.pgm", "map.png", "map_path.png"))
    stamps, _ = read_tum(out / "trajectory.tum")
    assert len(stamps) == len(k)
    assert m["odometry_messages"] == len(k)
    capsys.readouterr()
    # mistakes are one clear error before the run, and nothing is written
    elsewhere = tmp_path / "elsewhere"
    for argv, says in [
        (["--scan-topic", "/nothing"], "has no /nothing (--scan-topic); its LaserScan topics with messages: /scan"),
        (["--scan-topic", "/odom"], "/odom (--scan-topic) is nav_msgs/msg/Odometry, not sensor_msgs/msg/LaserScan"),
        (["--truth", str(out / "trajectory.tum")], "is one of the inputs: writing it would overwrite it"),
        (["--json", str(out)], "is a folder, not a file to write"),
        (["--json", str(bag / "metadata.yaml")], f"is inside the input {bag}: writing it would change that input"),
        (["--json", str(elsewhere / "trajectory.tum")], "would be written twice"),
    ]:
        assert s2l(["slam-bag", str(bag), "--out", str(out if "--truth" in argv else elsewhere),
                    "--json", str(elsewhere / "m.json"), *argv]) == 2
        assert says in capsys.readouterr().err
    # a bag cut off mid-file (a recorder killed) is played up to its damage, which the report names
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    (mcap,) = cut.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    assert s2l(["slam-bag", str(cut), "--out", str(elsewhere), "--json", str(elsewhere / "cut.json")]) == 0
    problems = json.loads((elsewhere / "cut.json").read_text())["bag_problems"]
    assert len(problems) == 1 and "unreadable after" in problems[0] and m["bag_problems"] == []
    shutil.rmtree(elsewhere)
    # a truth on another clock is found before the run, and nothing is written
    late = write_tum(tmp_path / "late.tum", 1000.0 + 0.1 * (k + 1), np.zeros((len(k), 3)))
    assert s2l(["slam-bag", str(bag), "--truth", str(late), "--out", str(elsewhere), "--json", str(elsewhere / "m.json")]) == 2
    assert "are the clocks the same?" in capsys.readouterr().err and not elsewhere.exists()
    # a bag without a message, and a scan topic without one, are said to be empty
    empty = BagWriter(tmp_path / "empty")
    empty.add_topic("/scan", "sensor_msgs/msg/LaserScan")
    empty.close()
    assert s2l(["slam-bag", str(tmp_path / "empty"), "--out", str(elsewhere), "--json", str(elsewhere / "m.json")]) == 2
    assert "empty: holds no messages" in capsys.readouterr().err
    silent = BagWriter(tmp_path / "silent")
    silent.add_topic("/scan", "sensor_msgs/msg/LaserScan")
    silent.add_topic("/odom", "nav_msgs/msg/Odometry")
    silent.write("/odom", 1, serialize_message(Odometry()))
    silent.close()
    assert s2l(["slam-bag", str(tmp_path / "silent"), "--out", str(elsewhere), "--json", str(elsewhere / "m.json")]) == 2
    assert "has no message on /scan (--scan-topic)" in capsys.readouterr().err


class LateTreeCorridor(UpsideDownCorridor):
    """The upside-down corridor drive whose /tf_static comes a tick late, after its first scan
    (as a recorder started before robot_state_publisher, or a converted ROS 1 bag, has it)."""

    def static_transforms(self, stamp):
        return []

    def before_odometry(self, k, stamp):
        if k == 1:
            self.tf_static.publish(TFMessage(transforms=super().static_transforms(stamp)))


@pytest.mark.parametrize("static_first", [True, False])
def test_a_late_static_tree_is_played_first_for_every_scan(tmp_path, static_first):
    bag = tmp_path / "late"
    with Harness() as h:
        h.add(LateTreeCorridor)
        h.add(RecorderNode, output=str(bag))
        h.run()
    with Harness() as h:
        h.add(PlayerNode, bag=str(bag), topics=["/scan", "/odom", "/tf_static"], static_first=static_first)
        slam = h.add(SlamNode)
        h.run()
    fallback = [note for note in slam._notes if note.startswith("no /tf_static chain")]
    assert not fallback  # played first, or a tick late, which the first scans wait for


def test_a_static_tree_in_several_messages_recorded_without_qos_is_played_whole(tmp_path):
    # as rosbags' writer leaves it: no offered QoS; and one message per static broadcaster
    recorded, bag = tmp_path / "recorded", tmp_path / "split"
    with Harness() as h:
        h.add(UpsideDownCorridor)
        h.add(RecorderNode, output=str(recorded))
        h.run()
    writer = BagWriter(bag)
    for msg in read_bag(recorded):
        writer.add_topic(msg.topic, msg.msgtype)
        if msg.topic != "/tf_static":
            writer.write(msg.topic, msg.timestamp_ns, msg.data)
            continue
        transforms = deserialize_message(msg.data, TFMessage).transforms
        assert len(transforms) > 1
        for t in transforms:
            writer.write(msg.topic, msg.timestamp_ns, serialize_message(TFMessage(transforms=[t])))
    writer.close()
    with Harness() as h:
        h.add(PlayerNode, bag=str(bag), topics=["/scan", "/odom", "/tf_static"], static_first=True)
        slam = h.add(SlamNode)
        h.run()
    assert not [note for note in slam._notes if note.startswith("no /tf_static chain")]
    assert any("upside down" in note for note in slam._notes)


class LaterSession(CorridorDriver):
    """The corridor robot another day: restarted (odometry from zero) 2 m along, 20 s later."""

    ticks, start_x, start_time = 40, 3.0, 20.0


def test_slam_bag_maps_a_second_session_onto_the_first_ones_state(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    for driver, bag in ((CorridorDriver, first), (LaterSession, second)):
        with Harness() as h:
            h.add(driver)
            h.add(RecorderNode, output=str(bag))
            h.run()
    assert s2l(["slam-bag", str(first), "--out", str(tmp_path / "o1"), "--json", str(tmp_path / "m1.json")]) == 0
    state = tmp_path / "o1" / "state.npz"
    # the map frame is where the first session began: 2 m back along the corridor
    assert s2l(["slam-bag", str(second), "--resume", str(state), "--start-pose", "2.2", "0.1", "0.05",
                "--out", str(tmp_path / "o2"), "--json", str(tmp_path / "m2.json")]) == 0
    # into the first run's folder: its state goes on as the state it has become
    assert s2l(["slam-bag", str(second), "--resume", str(state), "--start-pose", "2.2", "0.1", "0.05",
                "--out", str(tmp_path / "o1"), "--json", str(tmp_path / "m3.json")]) == 0
    assert len(Slam.load_state(state).path()[0]) == CorridorDriver.ticks + LaterSession.ticks
    m = json.loads((tmp_path / "m2.json").read_text())
    assert m["scans"] == LaterSession.ticks and m["scans_resumed"] == CorridorDriver.ticks
    stamps, poses = read_tum(tmp_path / "o2" / "trajectory.tum")
    assert len(stamps) == CorridorDriver.ticks + LaterSession.ticks
    k = np.arange(LaterSession.ticks)
    np.testing.assert_allclose(poses[CorridorDriver.ticks:, :2], np.column_stack([2.0 + 0.05 * k, 0.0 * k]), atol=0.05)
