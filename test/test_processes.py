"""Nodes as separate processes (console scripts) exchange messages over loopback DDS."""

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from rosbags.rosbag2 import Reader

from s2l_slam.bag.recover import recover_bag

TEST_DIR = Path(__file__).parent
BIN = Path(sys.executable).parent


def start_recorder(bag: Path) -> subprocess.Popen:
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    return subprocess.Popen(
        [BIN / "recorder", "--ros-args", "-p", f"output:={bag}", "-p", "discovery_period_s:=0.1"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def stop(process: subprocess.Popen, timeout: float = 60.0) -> str:
    """SIGINT, as Ctrl-C would; the output, with a note if it had to be killed."""
    process.send_signal(signal.SIGINT)
    try:
        return process.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        process.kill()
        return process.communicate()[0] + f"\n[killed: still running {timeout:.0f} s after SIGINT]"


def wait_for_subscribers(topics: list[str], processes: list[subprocess.Popen], timeout_s: float = 60.0) -> None:
    """Until each topic has a subscriber in the graph (on this run's domain)."""
    import rclpy

    from s2l_slam.harness import default_domain_id

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=default_domain_id())
    probe = rclpy.create_node("subscriber_probe", context=context)
    try:
        deadline = time.monotonic() + timeout_s
        while missing := [t for t in topics if probe.count_subscribers(t) == 0]:
            assert time.monotonic() < deadline, f"no subscriber on {missing} after {timeout_s:.0f} s"
            assert all(p.poll() is None for p in processes), "\n".join(stop(p) for p in processes)
            time.sleep(0.1)
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=context)


def header_stamps(bag: Path, topics: list[str]) -> dict[str, list[int]]:
    """The header stamps (ns) of the messages recorded on `topics`."""
    from rclpy.serialization import deserialize_message

    from s2l_slam.bag.io import read_bag
    from s2l_slam.bag.types import import_message_class
    from s2l_slam.nodes.messages import stamp_to_ns

    stamps: dict[str, list[int]] = {t: [] for t in topics}
    for msg in read_bag(bag):
        if msg.topic in stamps:
            header = deserialize_message(msg.data, import_message_class(msg.msgtype)).header
            stamps[msg.topic].append(stamp_to_ns(header.stamp))
    return stamps


def run_ticker(ticks: int, period_s: float = 0.05) -> None:
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PYTHONPATH": str(TEST_DIR)}
    subprocess.run(
        [sys.executable, TEST_DIR / "graph_nodes.py", "--ros-args", "-p", f"ticks:={ticks}", "-p", f"period_s:={period_s}"],
        env=env,
        check=True,
        timeout=60,
    )


def test_recorder_process_records_a_publisher_process_and_closes_on_sigint(tmp_path):
    bag = tmp_path / "live"
    recorder = start_recorder(bag)
    try:
        run_ticker(ticks=15)
        time.sleep(0.3)
    finally:
        recorder.send_signal(signal.SIGINT)
        time.sleep(0.05)
        recorder.send_signal(signal.SIGTERM)  # impatient: a second signal while the bag closes
        output, _ = recorder.communicate(timeout=20)
    # closed whole (exit 0), or closed and then ended by the SIGTERM, as any process would be
    assert recorder.returncode in (0, -signal.SIGTERM) and "Traceback" not in output and "rosout" not in output, output
    assert "bag closed" in output
    with Reader(bag) as reader:  # whole: its metadata written
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/lidar/scan"] == 15 and counts["/sonar/energyscape"] == 15, output


def test_fast_play_from_its_own_process_loses_nothing_to_a_subscriber_that_keeps_up(tmp_path):
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import LaserScan

    from s2l_slam.bag.io import BagWriter
    from s2l_slam.harness import default_domain_id
    from s2l_slam.nodes.base import RELIABLE_QOS
    from s2l_slam.nodes.qos import to_bag_qos

    writer = BagWriter(tmp_path / "scans")
    writer.add_topic("/scan", "sensor_msgs/msg/LaserScan", [to_bag_qos(RELIABLE_QOS)])
    for k in range(2000):  # a 360 deg LiDAR's 1440 beams
        scan = LaserScan(angle_min=-3.14159, angle_increment=0.004363, angle_max=-3.14159 + 1439 * 0.004363,
                         range_max=10.0, ranges=[float(k)] * 1440)
        writer.write("/scan", (k + 1) * 10**8, serialize_message(scan))
    writer.close()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=default_domain_id())
    node = rclpy.create_node("fast_play_listener", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received = []
    node.create_subscription(LaserScan, "/scan", lambda m: received.append(m.ranges[0]),
                             QoSProfile(depth=3000, reliability=ReliabilityPolicy.RELIABLE))
    try:
        env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        player = subprocess.Popen([BIN / "player", "--ros-args", "-p", f"bag:={tmp_path / 'scans'}", "-p", "fast:=true",
                                   "-p", "publish_clock:=false"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 120
        while player.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        output = player.communicate()[0] if player.poll() is not None else stop(player)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    # before each batch was waited for, 1,574-1,852 of the 2,000 arrived
    assert received == [float(k) for k in range(2000)], output


def test_sigkilled_recorder_leaves_a_bag_that_recover_rebuilds(tmp_path):
    bag = tmp_path / "killed"
    recorder = start_recorder(bag)
    try:
        run_ticker(ticks=30, period_s=0.02)
    finally:
        recorder.kill()
        recorder.wait(timeout=10)
    assert not (bag / "metadata.yaml").exists()
    report = recover_bag(bag)
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert {t: n for t, n in counts.items() if n} == report.per_topic
    # chunks close every MiB: at most the unfinished one (a few energyscapes) is lost
    assert counts["/sonar/energyscape"] >= 30 - 4


def test_the_graph_runs_as_separate_processes_at_real_time(tmp_path):
    """sim_node, s2l_predictor, selector, slam_node and recorder as their own processes, at real
    time, parameters from config/: the map and path come out, the bag is written, and (almost)
    no energyscape is dropped on the way to a prediction."""
    import torch

    from s2l_slam.net.model import build_model, improved_config
    from s2l_slam.net.weights import save_weights
    from s2l_slam.sim.sonar import Sonar

    torch.manual_seed(0)
    model = tmp_path / "model.safetensors"
    axes = dataclasses.asdict(Sonar().metadata.axes)
    save_weights(model, build_model(improved_config(channels=(4, 6), input_offset_db=-60, input_scale_db=10)),
                 {"energyscape": axes})
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    config = TEST_DIR.parent / "config"
    bag = tmp_path / "graph"

    def node(name, config_file, *params):
        args = [BIN / name, "--ros-args", "--params-file", config / config_file]
        for p in params:
            args += ["-p", p]
        return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    processes = [
        node("recorder", "recorder.yaml", f"output:={bag}", "discovery_period_s:=0.1"),
        node("slam_node", "slam.yaml", "use_sim_time:=true", "map_update_interval:=1.0"),
        node("selector", "selector.yaml", "use_sim_time:=true"),
        node("s2l_predictor", "predictor.yaml", "use_sim_time:=true", f"model:={model}"),
    ]
    # every node subscribed before the simulator starts the clock (a loaded machine takes
    # seconds to import torch and load the model)
    wait_for_subscribers(["/sonar/energyscape", "/lidar/scan", "/s2l/scan", "/scan"], processes)
    processes.append(node("sim_node", "sim.yaml"))
    time.sleep(15.0)
    outputs = [stop(p) for p in reversed(processes)]
    assert all(p.returncode == 0 for p in processes), "\n".join(outputs)
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    report = (counts, "\n".join(outputs)[-3000:])
    assert counts.get("/lidar/scan", 0) > 50 and counts.get("/scan", 0) > 50, report
    assert counts.get("/map", 0) >= 2 and counts.get("/path", 0) >= 5, report
    # Drops are counted while the predictor is connected: DDS matches the simulator's new
    # publishers a second or so after it starts, and best-effort messages sent before that are
    # lost to every subscriber (the recorder too); a prediction carries its energyscape's stamp.
    stamps = header_stamps(bag, ["/sonar/energyscape", "/s2l/scan"])
    predicted = set(stamps["/s2l/scan"])
    offered = [t for t in stamps["/sonar/energyscape"] if min(predicted) <= t <= max(predicted)]
    missed = [t for t in offered if t not in predicted]
    assert len(offered) > 50 and len(missed) <= 0.01 * len(offered), (missed, report)


def test_a_node_started_with_a_bad_parameter_says_so_in_one_line_and_exits_2(tmp_path):
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    missing = tmp_path / "no_such_world.yaml"
    done = subprocess.run([BIN / "sim_node", "--ros-args", "-p", f"world.path:={missing}"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert f"SimNode: error: [Errno 2] No such file or directory: '{missing}'" in done.stderr
    assert "Traceback" not in done.stderr
    for parameter, said in (("scan_topic:=bad topic", "SlamNode: error: Invalid topic name"),
                            ("odom_frame:=map", "map_frame must differ from odom_frame")):
        done = subprocess.run([BIN / "slam_node", "--ros-args", "-p", parameter], env=env,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and "Traceback" not in done.stderr and said in done.stderr, done.stderr


def test_a_parameter_the_node_does_not_have_is_warned_about(tmp_path):
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    process = subprocess.Popen([BIN / "selector", "--ros-args", "-p", "source_timout_s:=0.3"], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(3.0)  # started and spinning
    output = stop(process)
    assert "ignored parameter(s) this node does not have: source_timout_s" in output, output


def test_nodes_stay_on_loopback_unless_s2l_discovery_range_says_otherwise():
    # a harness (and so every test and `s2l` run) stays on loopback whatever the environment says;
    # a node run as its own process leaves it where S2L_DISCOVERY_RANGE asks
    probe = ("import os, s2l_slam.harness; from s2l_slam.nodes.base import own_process_discovery_range; "
             "print(os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'], own_process_discovery_range())")
    for extra, expected in (({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, "LOCALHOST LOCALHOST"),
                            ({"S2L_DISCOVERY_RANGE": "SUBNET"}, "LOCALHOST SUBNET"),
                            ({"S2L_DISCOVERY_RANGE": ""}, "LOCALHOST LOCALHOST")):
        env = {k: v for k, v in os.environ.items() if k != "S2L_DISCOVERY_RANGE"}
        done = subprocess.run([sys.executable, "-c", probe], env={**env, **extra}, capture_output=True,
                              text=True, timeout=60)
        assert done.stdout.strip() == expected, done.stderr
