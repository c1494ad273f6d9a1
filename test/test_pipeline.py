"""The whole graph in lock-step: a recorded run replays to the same poses and metrics, and the
nodes' outputs do not depend on ground truth being published."""

import json
import shutil

import numpy as np
import pytest

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from s2l_slam.bag.io import BagWriter, read_bag
from s2l_slam.jsonio import to_json
from s2l_slam.pipeline import replay, run, run_inputs
from s2l_slam.sim.world import default_world_path

STEPS = 60


def _bag(path, topics: dict):
    """A bag of one message on each topic: {topic: message}."""
    writer = BagWriter(path)
    for topic, msg in topics.items():
        writer.add_topic(topic, f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}")
        writer.write(topic, 1, serialize_message(msg))
    writer.close()
    return path


def test_replay_refuses_a_bag_without_the_topics_or_types_it_needs(tmp_path):
    sensors = {"/lidar/scan": LaserScan(), "/ground_truth/odom": Odometry(), "/tf_static": TFMessage()}
    odd = _bag(tmp_path / "odd", {**sensors, "/odom": PoseStamped()})
    with pytest.raises(ValueError, match=r"/odom \(the odometry\) is geometry_msgs/msg/PoseStamped, not nav_msgs/msg/Odometry"):
        replay(odd, configuration="lidar_clean")
    deaf = _bag(tmp_path / "deaf", {**sensors, "/odom": Odometry()})
    with pytest.raises(ValueError, match=r"has no /sonar/energyscape \(the sonar s2l_smoke predicts from\)"):
        replay(deaf, configuration="s2l_smoke")
    renamed = _bag(tmp_path / "renamed", {"/front/scan": LaserScan(), "/odom": Odometry(), "/tf_static": TFMessage()})
    with pytest.raises(ValueError, match=r"has no /lidar/scan \(the LiDAR\); its LaserScan topics with messages: /front/scan"):
        replay(renamed, configuration="lidar_clean")


def test_replay_reproduces_the_live_run_exactly(tmp_path):
    live = run("lidar_smoke", seed=3, out_dir=tmp_path / "live", record=True, max_steps=STEPS, progress=False)
    again = replay(tmp_path / "live" / "bag", out_dir=tmp_path / "replay", progress=False)
    assert live.scans == again.scans == STEPS
    assert np.array_equal(live.final_poses, again.final_poses)
    assert np.array_equal(live.online_poses, again.online_poses)
    assert to_json(live.metrics) == to_json(again.metrics)  # NaN (undefined) equal to NaN
    topics = {m.topic for m in read_bag(tmp_path / "live" / "bag")}
    assert {"/lidar/scan", "/scan", "/odom", "/tf", "/tf_static", "/map", "/path", "/pose", "/clock"} <= topics
    assert again.bag_problems == []
    # a replay that could not be the recorded run's is refused before it starts
    with pytest.raises(ValueError, match="recorded with smoke .lidar_smoke.: lidar_clean is scored without it"):
        replay(tmp_path / "live" / "bag", configuration="lidar_clean", progress=False)
    other_world = tmp_path / "other.yaml"
    other_world.write_text(default_world_path().read_text().replace("name:", "# a comment\nname:", 1))
    assert to_json(replay(tmp_path / "live" / "bag", world_path=other_world, progress=False).metrics) == to_json(live.metrics)
    other_world.write_text(default_world_path().read_text().replace("sigma: 2.0", "sigma: 1.0", 1))
    with pytest.raises(ValueError, match="is not the world .* was recorded in .*: its walls or smoke differ"):
        replay(tmp_path / "live" / "bag", world_path=other_world, progress=False)
    # a damaged bag's replay says so
    shutil.copytree(tmp_path / "live", tmp_path / "cut")
    (mcap,) = (tmp_path / "cut" / "bag").glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    cut = replay(tmp_path / "cut" / "bag", progress=False)
    assert cut.scans < STEPS and len(cut.bag_problems) == 1 and "unreadable after" in cut.bag_problems[0]


def test_a_replay_takes_the_weights_its_bag_was_recorded_with(tmp_path, caplog):
    from s2l_slam.net.model import build_model, improved_config
    from s2l_slam.net.weights import SHIPPED_WEIGHTS, save_weights

    mine = tmp_path / "mine.safetensors"
    shutil.copy(SHIPPED_WEIGHTS, mine)
    live = run("s2l_smoke", seed=1, out_dir=tmp_path / "live", record=True, max_steps=20, model=mine, progress=False)
    assert json.loads((tmp_path / "live" / "run.json").read_text())["model"] == str(mine.resolve())
    again = replay(tmp_path / "live" / "bag", progress=False)
    assert np.array_equal(live.online_poses, again.online_poses) and "not the S2L-Net" not in caplog.text
    other = tmp_path / "other.safetensors"
    save_weights(other, build_model(improved_config(channels=(4, 6), input_offset_db=-60, input_scale_db=10)))
    replay(tmp_path / "live" / "bag", model=other, progress=False)  # the recorded sensors through another network
    assert f"{other} is not the S2L-Net the run in" in caplog.text
    mine.unlink()
    with pytest.raises(ValueError, match="mine.safetensors: the S2L-Net weights .* was recorded with are not there"):
        replay(tmp_path / "live" / "bag", progress=False)


def test_node_outputs_are_byte_identical_with_and_without_ground_truth():
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import OccupancyGrid, Path
    from sensor_msgs.msg import LaserScan
    from tf2_msgs.msg import TFMessage

    from s2l_interfaces.msg import SelectorState
    from s2l_slam import conventions
    from s2l_slam.harness import Harness
    from s2l_slam.nodes.predictor_node import PredictorNode
    from s2l_slam.nodes.selector_node import SelectorNode
    from s2l_slam.nodes.sim_node import SimNode
    from s2l_slam.nodes.slam_node import SlamNode

    # the whole S2L graph into the smoke room: the selector switches to the predicted scans
    def outputs(publish_truth: bool):
        with Harness() as h:
            h.add(SimNode, seed=2, publish_ground_truth=publish_truth)
            h.add(PredictorNode)
            h.add(SelectorNode, mode="switch")
            h.add(SlamNode)
            got = {t: h.collect(t, m, raw=True) for t, m in [
                (conventions.TOPIC_MAP, OccupancyGrid), (conventions.TOPIC_PATH, Path), (conventions.TOPIC_TF, TFMessage),
                (conventions.TOPIC_SCAN, LaserScan), (conventions.TOPIC_PREDICTED_SCAN, LaserScan),
                (conventions.TOPIC_POSE, PoseWithCovarianceStamped), (conventions.TOPIC_SELECTOR_STATE, SelectorState)]}
            states = h.collect(conventions.TOPIC_SELECTOR_STATE, SelectorState)
            h.run(steps=120)
        return got, states

    (with_truth, states), (without, _) = outputs(True), outputs(False)
    assert all(len(v) > 0 for v in with_truth.values())
    assert sum(s.source == SelectorState.SOURCE_PREDICTED for s in states) > 20
    assert with_truth == without


def test_a_saved_run_loads_back_for_summaries_and_figures(tmp_path):
    from s2l_slam.pipeline import RunResult

    live = run("odom_smoke", seed=1, out_dir=tmp_path / "run", max_steps=20, progress=False)
    loaded = RunResult.load(tmp_path / "run")
    assert to_json(loaded.metrics) == to_json(live.metrics) and loaded.configuration == "odom_smoke" and loaded.smoke
    assert np.array_equal(loaded.final_poses, live.final_poses)
    assert np.array_equal(loaded.grid.log_odds, live.grid.log_odds)
    assert {"scans_total", "scans_predicted", "switches"} <= set(loaded.metrics)
    assert json.loads((tmp_path / "run" / "run.json").read_text())["inputs"] == run_inputs(
        "odom_smoke", default_world_path(), 1, max_steps=20)


def test_run_inputs_name_the_weights_only_where_the_configuration_uses_them(tmp_path):
    world = default_world_path()
    other_weights = tmp_path / "other.safetensors"
    other_weights.write_bytes(b"not the shipped weights")
    lidar, s2l = run_inputs("lidar_clean", world, 0), run_inputs("s2l_smoke", world, 0)
    assert lidar["model_sha256"] is None and len(s2l["model_sha256"]) == 64
    assert "precision" not in lidar and s2l["precision"] in ("float32", "bfloat16")
    assert run_inputs("lidar_clean", world, 0, other_weights) == lidar  # new weights: LiDAR runs stay valid
    assert run_inputs("s2l_smoke", world, 0, other_weights) != s2l
    assert run_inputs("s2l_smoke", world, 1) != s2l
    # and by whose code and arithmetic: another package source or library version is another run
    assert len(lidar["code_sha256"]) == 64 and {"numpy", "gtsam", "torch"} <= set(lidar["libraries"])
