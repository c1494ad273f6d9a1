"""The `s2l` command: its parser loads no heavy library (`s2l --help` answers at once); its JSON is strict."""

import shutil
import subprocess
import sys

import pytest


def test_building_the_parser_imports_neither_torch_nor_rclpy():
    probe = ("import sys; from s2l_slam.cli import build_parser; build_parser(); "
             "print(sorted(m for m in ('torch', 'rclpy', 'gtsam', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_json_outputs_are_strict_and_read_back_nan_where_a_number_is_undefined():
    import json
    import math

    from s2l_slam.jsonio import numbers_from_json, to_json

    text = to_json({"ate": 0.5, "recover": math.nan, "per_seed": [1.0, math.inf], "n": 3})
    data = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in strict JSON"))
    assert data == {"ate": 0.5, "recover": None, "per_seed": [1.0, None], "n": 3}
    back = numbers_from_json({k: data[k] for k in ("ate", "recover", "n")})
    assert back["ate"] == 0.5 and math.isnan(back["recover"]) and back["n"] == 3


def test_on_a_terminal_log_lines_do_not_land_on_a_progress_bar_s_line():
    """A ROS node's warning and a Python one, written while a bar is drawn, each start a line."""
    import os
    import pty
    import re
    import termios

    probe = """
import logging
import rclpy
from tqdm import tqdm
from s2l_slam.cli import log_lines_clear_of_progress_bars
with log_lines_clear_of_progress_bars():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("probe", context=context)
    with tqdm(total=3, desc="bar", leave=False, mininterval=0) as bar:
        bar.update(1)
        logging.getLogger("s2l_slam").warning("python says")
        bar.update(1)
        node.get_logger().warning("ros says")
    node.destroy_node()
    rclpy.shutdown(context=context)
"""
    leader, follower = pty.openpty()
    termios.tcsetwinsize(follower, (24, 80))  # a bar needs a width to be drawn
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop("RCUTILS_CONSOLE_OUTPUT_FORMAT", None)
    child = subprocess.Popen([sys.executable, "-c", probe], stdin=subprocess.DEVNULL, stdout=follower,
                             stderr=follower, env=env)
    os.close(follower)
    out = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    assert child.wait(timeout=30) == 0, out
    text = out.decode(errors="replace")
    for said in ("python says", "ros says"):  # each written over the bar's line, cleared first
        assert re.search(r"\r( +\r|\x1b\[K)(\x1b\[\d+m)?(\[WARN\] \[.*\]: )?$", text[: text.index(said)]), text


def test_demo_replaces_only_a_bag_s2l_recorded_and_checks_its_folder_first(tmp_path, capsys):
    from s2l_slam.bag.io import BagWriter, written_here
    from s2l_slam.cli import main

    bag = tmp_path / "out" / "bag"
    bag.mkdir(parents=True)
    (bag / "important.mcap").write_text("data")
    assert main(["demo", "--out", str(tmp_path / "out")]) == 2  # refused before the run
    assert "is not a bag s2l recorded" in capsys.readouterr().err
    assert (bag / "important.mcap").read_text() == "data" and not written_here(bag)
    ours = tmp_path / "ours"
    writer = BagWriter(ours)
    writer.add_topic("/chatter", "std_msgs/msg/String")
    writer.close()
    assert written_here(ours)
    (ours / "notes.txt").write_text("mine")
    assert not written_here(ours)  # something of the user's in it
    (tmp_path / "file").write_text("")
    assert main(["demo", "--out", str(tmp_path / "file"), "--no-bag"]) == 2
    assert "cannot write in" in capsys.readouterr().err
    shutil.copytree(ours, tmp_path / "out2" / "bag")
    (tmp_path / "out2" / "bag" / "notes.txt").unlink()
    assert main(["demo", "--out", str(tmp_path / "out2"), "--model", str(tmp_path / "mine.safetensors")]) == 2
    assert "mine.safetensors: no S2L-Net weights file there" in capsys.readouterr().err
    assert written_here(tmp_path / "out2" / "bag")  # the weights are checked before the last run's bag goes


def test_world_options_take_a_shipped_world_s_name():
    import argparse

    from s2l_slam.cli import build_parser
    from s2l_slam.commands import world_file
    from s2l_slam.sim.world import default_world_path

    assert world_file("eval_ring") == str(default_world_path().parent / "eval_ring.yaml")
    for argv in (["demo"], ["experiment"], ["replay", "bag"], ["eval-net", "--samples", "1", "--seed", "0", "--json", "x"],
                 ["figure", "world", "--out", "x"], ["figure", "smoke", "--out", "x"]):
        args = build_parser().parse_args([*argv, "--world", "eval_lab"])
        assert args.world.endswith("eval_lab.yaml"), argv
    with pytest.raises(argparse.ArgumentTypeError, match="nor a shipped world: eval_hall, eval_lab"):
        world_file("eval_rin")


def test_a_stopped_command_says_what_it_kept(tmp_path, monkeypatch, capsys):
    import s2l_slam.net.train
    from s2l_slam.cli import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(s2l_slam.net.train, "train", interrupted)
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.safetensors")]) == 130
    assert "s2l train: stopped; the checkpoint of the last finished epoch is kept" in capsys.readouterr().err
