"""config/slam.yaml mirrors the SlamConfig defaults; bad parameters are named."""

import dataclasses
from pathlib import Path

import pytest
import yaml

from s2l_slam.slam.config import NODE_NAME, SlamConfig

YAML = Path(__file__).resolve().parents[1] / "config" / "slam.yaml"


def test_yaml_mirrors_the_dataclass_defaults():
    params = yaml.safe_load(YAML.read_text())[NODE_NAME]["ros__parameters"]
    assert list(params) == [f.name for f in dataclasses.fields(SlamConfig)]  # same names, same order
    assert SlamConfig.from_yaml(YAML) == SlamConfig()


def test_slam_toolbox_names_are_used():
    names = {f.name for f in dataclasses.fields(SlamConfig)}
    assert {"resolution", "max_laser_range", "minimum_travel_distance", "minimum_travel_heading",
            "map_update_interval", "do_loop_closing", "loop_search_maximum_distance"} <= names


def test_flat_yaml_and_bad_parameters(tmp_path):
    flat = tmp_path / "flat.yaml"
    flat.write_text("resolution: 0.1\ndo_loop_closing: false\n")
    cfg = SlamConfig.from_yaml(flat)
    assert cfg.resolution == 0.1 and cfg.do_loop_closing is False
    flat.write_text("resolutoin: 0.1\n")
    with pytest.raises(ValueError, match="resolutoin"):
        SlamConfig.from_yaml(flat)
    flat.write_text("do_loop_closing: 3\n")
    with pytest.raises(ValueError, match="do_loop_closing"):
        SlamConfig.from_yaml(flat)
