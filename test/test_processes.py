"""Nodes as separate processes (console scripts) exchange messages over loopback DDS."""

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
        output, _ = recorder.communicate(timeout=20)
    assert recorder.returncode == 0, output
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/lidar/scan"] == 15 and counts["/sonar/energyscape"] == 15, output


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
    assert counts == report.per_topic
    # chunks close every MiB: at most the unfinished one (a few energyscapes) is lost
    assert counts["/sonar/energyscape"] >= 30 - 4
