"""config/slam.yaml mirrors SlamConfig and SlamNodeConfig; bad parameters are named."""

import dataclasses
from pathlib import Path

import pytest
import yaml

from s2l_slam.config import as_dict, load_ros_yaml
from s2l_slam.nodes.slam_node import SlamNodeConfig
from s2l_slam.slam.config import NODE_NAME, SlamConfig, load_slam_config

YAML = Path(__file__).resolve().parents[1] / "config" / "slam.yaml"


def test_yaml_mirrors_the_dataclass_defaults():
    params = yaml.safe_load(YAML.read_text())[NODE_NAME]["ros__parameters"]
    names = [f.name for f in dataclasses.fields(SlamConfig)] + [f.name for f in dataclasses.fields(SlamNodeConfig)]
    assert list(params) == names  # same names, same order
    assert load_slam_config(YAML, SlamNodeConfig) == SlamConfig()
    assert as_dict(load_ros_yaml(SlamNodeConfig, YAML, NODE_NAME, beside=SlamConfig)) == as_dict(SlamNodeConfig())


def test_slam_toolbox_names_are_used():
    names = {f.name for f in dataclasses.fields(SlamConfig)}
    assert {"resolution", "max_laser_range", "minimum_travel_distance", "minimum_travel_heading",
            "map_update_interval", "do_loop_closing", "loop_search_maximum_distance"} <= names


def test_partial_file_and_bad_parameters(tmp_path):
    path = tmp_path / "slam.yaml"

    def write(body: str) -> Path:
        path.write_text(f"{NODE_NAME}:\n  ros__parameters:\n    {body}\n")
        return path

    cfg = load_slam_config(write("{resolution: 0.1, do_loop_closing: false}"))
    assert cfg.resolution == 0.1 and cfg.do_loop_closing is False
    with pytest.raises(ValueError, match="do_loop_closing: expected bool"):
        load_slam_config(write("do_loop_closing: 3"))
    with pytest.raises(ValueError, match=str(path)):
        load_slam_config(write("resolution: fine"))
    with pytest.raises(ValueError, match="unknown field.*resolutoin"):  # a misspelt name is not ignored
        load_slam_config(write("resolutoin: 0.1"), SlamNodeConfig)
    assert load_slam_config(write("scan_topic: /laser"), SlamNodeConfig) == SlamConfig()  # the node's own
    for text in ("- resolution: 0.1\n", "sim_node:\n  ros__parameters: {seed: 1}\n"):  # not slam_node's file
        path.write_text(text)
        with pytest.raises(ValueError, match=f"no '{NODE_NAME}: ros__parameters:'"):
            load_slam_config(path)
    with pytest.raises(ValueError, match="below odometry_calibration_memory"):  # it would never start
        load_slam_config(write("{odometry_calibration_memory: 5.0, odometry_calibration_min_travel: 5.0}"))


@pytest.mark.parametrize("field, value, says", [
    ("resolution", -0.05, "resolution must be > 0"),
    ("max_laser_range", -1.0, "max_laser_range must be > 0"),
    ("search_levels", 0, "search_levels must be > 0"),
    ("hit_probability", 1.5, "hit_probability must lie between 0.5 and 1"),
    ("miss_probability", 0.8, "miss_probability must lie between 0 and 0.5"),  # passing through would fill a cell
    ("minimum_valid_points", -5, "minimum_valid_points must be > 0"),
])
def test_values_that_would_crash_the_first_scan_or_map_nothing_are_refused(field, value, says):
    import dataclasses

    with pytest.raises(ValueError, match=says):
        dataclasses.replace(SlamConfig(), **{field: value})
