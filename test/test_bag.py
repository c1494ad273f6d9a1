"""Recording to rosbag2 MCAP, independent readers, replay, recovery and damaged bags."""

import json
import time
from collections import Counter

import pytest
import yaml
from graph_nodes import EchoNode, TickerNode
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String

from s2l_slam import conventions
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from s2l_slam.bag.io import BagContents, BagWriter, bag_topics, read_bag
from s2l_slam.bag.recover import recover_bag
from s2l_slam.bag.types import ensure_known
from s2l_slam.cli import main as s2l
from s2l_slam.harness import Harness
from s2l_slam.nodes.base import RELIABLE_QOS
from s2l_slam.nodes.player_node import PlayerNode
from s2l_slam.nodes.qos import to_bag_qos
from s2l_slam.nodes.recorder_node import RecorderNode

TICKS = 12
EXPECTED = {"/clock": TICKS, "/lidar/scan": TICKS, "/sonar/energyscape": TICKS, "/echo": TICKS, "/latched": 1,
            "/diagnostics": 0}  # every node offers /diagnostics; these publish none
WITH_MESSAGES = {topic: n for topic, n in EXPECTED.items() if n}


def record(path, seed=1):
    with Harness() as h:
        h.add(TickerNode, seed=seed, ticks=TICKS)
        h.add(EchoNode)
        h.add(RecorderNode, output=str(path))
        h.run()
    return path


def test_bag_counts_agree_in_metadata_rosbags_and_mcap_readers(tmp_path):
    bag = record(tmp_path / "run")
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]} == EXPECTED

    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == EXPECTED
        qos = {c.topic: c.ext.offered_qos_profiles[0].durability for c in reader.connections}
        assert qos["/latched"] == QosDurability.TRANSIENT_LOCAL and qos["/echo"] == QosDurability.VOLATILE

    mcap_file = bag / "run.mcap"
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
        summary = reader.get_summary()
    assert Counter(channel.topic for _, channel, _, _ in decoded) == WITH_MESSAGES
    assert {type(msg).__name__ for _, _, _, msg in decoded} >= {"LaserScan", "Energyscape"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert {topic: info.count for topic, info in bag_topics(bag).items()} == EXPECTED  # what progress bars count to


def test_two_lockstep_recordings_hold_identical_messages(tmp_path):
    a = [(m.topic, m.timestamp_ns, m.data) for m in read_bag(record(tmp_path / "a"))]
    b = [(m.topic, m.timestamp_ns, m.data) for m in read_bag(record(tmp_path / "b"))]
    assert a == b and len(a) == sum(EXPECTED.values())


def test_replay_reproduces_the_same_serialized_messages_in_order(tmp_path):
    bag = record(tmp_path / "run")
    original = [(m.topic, m.data) for m in read_bag(bag) if m.topic != conventions.TOPIC_CLOCK]
    with Harness() as h:
        h.add(PlayerNode, bag=str(bag))
        h.add(RecorderNode, output=str(tmp_path / "replayed"))
        h.run()
    replayed = [(m.topic, m.data) for m in read_bag(tmp_path / "replayed") if m.topic != conventions.TOPIC_CLOCK]
    assert replayed == original


def test_player_publishes_only_the_chosen_topics_with_the_bag_clock(tmp_path):
    bag = record(tmp_path / "run")
    with Harness() as h:
        h.add(PlayerNode, bag=str(bag), topics=[conventions.TOPIC_LIDAR_SCAN])
        scans = h.collect(conventions.TOPIC_LIDAR_SCAN, LaserScan)
        echoes = h.collect("echo", String)
        h.add(EchoNode)  # a fresh downstream node processes the replayed sensor data
        h.run()
    assert len(scans) == TICKS
    # the fresh echo node's output (not the recorded one) with the bag's time
    assert [int(e.data.split()[0]) for e in echoes] == [int(i * 1e8) for i in range(1, TICKS + 1)]


def test_recover_after_the_recorder_died(tmp_path):
    bag = record(tmp_path / "run")
    with pytest.raises(ValueError, match="nothing to recover"):  # a healthy bag stays where it is
        recover_bag(bag)
    assert not (tmp_path / "run.damaged").exists()
    # what a SIGKILLed recorder leaves: no metadata.yaml, no summary, a cut last chunk
    (bag / "metadata.yaml").unlink()
    data = (bag / "run.mcap").read_bytes()
    (bag / "run.mcap").write_bytes(data[: int(len(data) * 0.7)])
    report = recover_bag(bag)
    assert report.problems and "run.mcap" in report.problems[0]
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles[0].durability for c in reader.connections}
    assert set(counts) == set(EXPECTED)  # every topic kept, even those cut before a message
    assert 0 < counts["/sonar/energyscape"] < TICKS
    assert qos["/latched"] == QosDurability.TRANSIENT_LOCAL  # QoS from the channel metadata
    assert (tmp_path / "run.damaged" / "run.mcap").exists()  # the original is kept


def test_recover_keeps_a_topic_of_a_type_known_only_from_the_bag_s_schema(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)  # the robot's machine, where my_robot_msgs is installed
    store.register(get_types_from_msg("std_msgs/Header header\nfloat32 level", "my_robot_msgs/msg/Status"))
    Status, Header, Time = (store.types[name] for name in ("my_robot_msgs/msg/Status", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    bag = tmp_path / "robot"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        status = writer.add_connection("/status", "my_robot_msgs/msg/Status", typestore=store)
        for k in range(3):
            message = Status(header=Header(stamp=Time(sec=k, nanosec=0), frame_id="base_link"), level=0.5 * k)
            writer.write(status, k * 10**9, store.serialize_cdr(message, "my_robot_msgs/msg/Status"))
    (bag / "metadata.yaml").unlink()  # as a killed recorder leaves it
    report = recover_bag(bag)
    assert report.skipped_topics == [] and report.per_topic == {"/status": 3}
    with Reader(bag) as reader:
        (connection,) = reader.connections
        levels = [store.deserialize_cdr(raw, connection.msgtype).level for _, _, raw in reader.messages()]
    assert connection.msgtype == "my_robot_msgs/msg/Status" and levels == [0.0, 0.5, 1.0]
    # a schema naming a type it does not define cannot be written: the topic is left out, said so
    assert not ensure_known("my_robot_msgs/msg/Broken", "my_robot_msgs/Missing part")


def test_play_starts_once_its_subscribers_match(tmp_path):
    writer = BagWriter(tmp_path / "scans")
    writer.add_topic("/scan", "sensor_msgs/msg/LaserScan", [to_bag_qos(RELIABLE_QOS)])
    for k in range(1000):  # a 360 deg LiDAR's 1440 beams
        scan = LaserScan(angle_min=-3.14159, angle_increment=0.004363, angle_max=-3.14159 + 1439 * 0.004363, range_max=10.0,
                         ranges=[float(k)] * 1440)
        writer.write("/scan", (k + 1) * 10**8, serialize_message(scan))
    writer.close()
    with Harness(use_sim_time=False, lockstep=False) as h:
        received = h.collect("/scan", LaserScan, qos=QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE))
        player = h.add(PlayerNode, bag=str(tmp_path / "scans"), fast=True, publish_clock=False, start_delay_s=600.0)
        deadline = time.monotonic() + 60.0
        while not player.finished and time.monotonic() < deadline:
            h.spin_for(0.05)
        h.spin_for(0.5)
    # started once the subscriber matched, long before the 600 s delay; every scan, in order (fast
    # play into another process: test_processes.py)
    assert player.finished and [m.ranges[0] for m in received] == [float(k) for k in range(1000)]


def test_player_reports_a_truncated_bag_and_replays_what_is_readable(tmp_path):
    bag = record(tmp_path / "run")
    data = (bag / "run.mcap").read_bytes()
    (bag / "run.mcap").write_bytes(data[: len(data) // 2])
    with Harness() as h:
        player = h.add(PlayerNode, bag=str(bag))
        scans = h.collect(conventions.TOPIC_LIDAR_SCAN, LaserScan)
        h.run()
    assert 0 < len(scans) < TICKS
    assert len(player.contents.problems) == 1 and str(bag / "run.mcap") in player.contents.problems[0]
    assert {info.count for info in bag_topics(bag).values()} == {None}  # no summary left to count from


def test_a_corrupt_chunk_is_reported_naming_the_file_and_the_rest_is_read(tmp_path, capsys):
    bag = record(tmp_path / "run")
    mcap_file = bag / "run.mcap"
    with mcap_file.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 3
    # the compressed data of the second chunk, past its record's fields (opcode, length, start and
    # end times, size, CRC, "zstd", data length): damaged as a power loss leaves it
    data_at = chunks[1].chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len("zstd") + 8
    data = bytearray(mcap_file.read_bytes())
    data[data_at : data_at + 16] = bytes(16)
    mcap_file.write_bytes(bytes(data))
    assert s2l(["bag", "info", str(bag)]) == 1
    report = json.loads(capsys.readouterr().out)
    assert len(report["problems"]) == 1 and str(mcap_file) in report["problems"][0]
    assert "chunk at byte" in report["problems"][0] and "are left out" in report["problems"][0]
    with mcap_file.open("rb") as f:  # every other chunk is read: only the damaged one's messages are missing
        stats = make_reader(f).get_summary().statistics
    assert 0 < report["messages"] < stats.message_count
    assert any(m.timestamp_ns > chunks[1].message_end_time for m in read_bag(bag, BagContents(files=[])))


def _foreign_mcap(path, stamps, qos_metadata="- history: keep_last"):
    """An MCAP file another tool wrote: std_msgs/String on /chatter at these log times, in this
    order, its channel's offered QoS metadata as given."""
    from mcap.writer import Writer as McapWriter

    with path.open("wb") as stream:
        writer = McapWriter(stream)
        writer.start(profile="ros2")
        schema = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        channel = writer.register_channel("/chatter", "cdr", schema, {"offered_qos_profiles": qos_metadata})
        for t in stamps:
            writer.add_message(channel, log_time=t, data=serialize_message(String(data=str(t))), publish_time=t)
        writer.finish()
    return path


def test_messages_are_read_in_log_time_order_whatever_the_file_order(tmp_path):
    bag = _foreign_mcap(tmp_path / "merged.mcap", [3, 1, 2, 5, 4])
    assert [m.timestamp_ns for m in read_bag(bag)] == [1, 2, 3, 4, 5]


def test_malformed_qos_metadata_of_another_tool_is_reported_and_taken_as_unknown(tmp_path):
    bag = _foreign_mcap(tmp_path / "odd_qos.mcap", [1, 2], qos_metadata="not: [valid")
    contents = BagContents(files=[])
    assert len(list(read_bag(bag, contents))) == 2 and contents.topics["/chatter"].qos == []
    assert any("/chatter: its offered_qos_profiles cannot be read" in p for p in contents.problems)


def test_unknown_message_type_is_skipped_with_a_warning(tmp_path):
    bag = tmp_path / "odd"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        odd = writer.add_connection("/odd", "nobody_msgs/msg/Thing", msgdef="int32 x", rihs01="RIHS01_" + "0" * 64)
        known = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=_store())
        for i in range(3):
            writer.write(odd, i, b"\x00\x01\x00\x00" + i.to_bytes(4, "little"))
            writer.write(known, i, _store().serialize_cdr(_store().types["std_msgs/msg/String"](data=f"m{i}"), "std_msgs/msg/String"))
    with Harness() as h:
        player = h.add(PlayerNode, bag=str(bag))
        got = h.collect("/chatter", String)
        h.run()
    assert [m.data for m in got] == ["m0", "m1", "m2"]
    assert "/odd" in player._skipped


def _store():
    from s2l_slam.bag.types import typestore

    return typestore()


def test_a_file_that_is_no_mcap_is_refused_and_left_where_it_is(tmp_path, capsys):
    notes = tmp_path / "notes.mcap"
    notes.write_text("not a bag\n")
    for command in (["bag", "recover"], ["bag", "info"], ["replay", "--config", "lidar_clean"]):
        assert s2l([*command, str(notes)]) == 2
        assert "not an MCAP file" in capsys.readouterr().err
    assert notes.read_text() == "not a bag\n" and sorted(tmp_path.iterdir()) == [notes]
    empty = tmp_path / "killed" / "killed_0.mcap"  # a recorder killed before its first chunk
    empty.parent.mkdir()
    empty.touch()
    assert s2l(["bag", "recover", str(empty.parent)]) == 2
    assert "empty: its writer stopped before it wrote anything" in capsys.readouterr().err
    assert empty.exists() and empty.stat().st_size == 0


def test_a_split_bag_without_metadata_reads_in_split_order_past_an_empty_last_file(tmp_path, capsys):
    # as a killed `ros2 bag record` leaves one: b_0 ... b_11, and an empty b_12 begun just before
    split = tmp_path / "b"
    split.mkdir()
    for i in range(12):
        writer = BagWriter(tmp_path / f"part{i}")
        writer.add_topic("/n", "std_msgs/msg/String")
        writer.write("/n", (i + 1) * 10**9, serialize_message(String(data=str(i))))
        writer.close()
        (tmp_path / f"part{i}" / f"part{i}.mcap").rename(split / f"b_{i}.mcap")
    (split / "b_12.mcap").touch()
    (split / "b_13.mcap.zstd").write_bytes(b"\x28\xb5\x2f\xfd" + bytes(50))  # a split compressed file by file
    contents = BagContents(files=[])
    assert [deserialize_message(m.data, String).data for m in read_bag(split, contents)] == [str(i) for i in range(12)]
    assert len(contents.problems) == 2 and "b_12.mcap: empty" in contents.problems[0]
    assert "b_13.mcap.zstd: compressed file by file" in contents.problems[1]
    assert s2l(["bag", "info", str(split)]) == 1  # damaged, and said so
    assert "b_12.mcap: empty" in capsys.readouterr().out
    # a bag of another storage is named as such
    (tmp_path / "old.db3").write_bytes(b"SQLite format 3\x00" + bytes(100))
    assert s2l(["bag", "info", str(tmp_path / "old.db3")]) == 2
    assert "a sqlite3 bag file, not MCAP: convert the bag with `rosbags-convert" in capsys.readouterr().err
    (tmp_path / "robot.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(100))
    assert s2l(["bag", "info", str(tmp_path / "robot.bag")]) == 2
    assert "a ROS 1 bag, not a rosbag2 MCAP one: convert the bag with `rosbags-convert" in capsys.readouterr().err


def test_a_free_running_recorder_waits_for_a_topic_s_publisher_and_takes_its_qos(tmp_path):
    """Nodes that subscribe before the simulator starts make its topics appear with no
    publisher: subscribed then (volatile), the recorder lost the latched /tf_static."""
    from tf2_msgs.msg import TFMessage

    from s2l_slam.nodes.base import STATIC_TF_QOS

    with Harness(lockstep=False) as h:
        recorder = h.add(RecorderNode, output=str(tmp_path / "bag"))
        h.collect(conventions.TOPIC_TF_STATIC, TFMessage)  # a listener, before any broadcaster
        h.spin_for(0.3)
        recorder.discover()
        assert conventions.TOPIC_TF_STATIC not in recorder.counts
        h.add(EchoNode).create_publisher(TFMessage, conventions.TOPIC_TF_STATIC, STATIC_TF_QOS).publish(TFMessage())
        h.spin_for(0.3)
        recorder.discover()
        h.spin_for(0.5)
        assert recorder.counts[conventions.TOPIC_TF_STATIC] == 1  # the latched message, sent before it subscribed


def test_a_recorder_on_sim_time_logs_what_came_before_the_first_clock_at_its_first_time(tmp_path):
    from rosgraph_msgs.msg import Clock
    from tf2_msgs.msg import TFMessage

    from s2l_slam.nodes.base import RELIABLE_QOS, STATIC_TF_QOS
    from s2l_slam.nodes.messages import seconds_to_stamp

    with Harness(lockstep=False, use_sim_time=True) as h:
        h.add(RecorderNode, output=str(tmp_path / "bag"), discovery_period_s=0.1)
        source = h.add(EchoNode)
        source.create_publisher(TFMessage, conventions.TOPIC_TF_STATIC, STATIC_TF_QOS).publish(TFMessage())
        clock = source.create_publisher(Clock, conventions.TOPIC_CLOCK, RELIABLE_QOS)
        h.spin_for(1.0)  # the recorder finds /tf_static and takes the latched message, at sim time 0
        for k in range(3):
            clock.publish(Clock(clock=seconds_to_stamp(1000.0 + 0.1 * k)))
            h.spin_for(0.1)
    logged = {m.topic: m.timestamp_ns for m in read_bag(tmp_path / "bag")}
    assert logged[conventions.TOPIC_TF_STATIC] == 1000 * 10**9 == min(logged.values())
