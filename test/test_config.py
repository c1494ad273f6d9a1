"""Typed configs: YAML in config/ mirrors the dataclasses; bad input names the field."""

from pathlib import Path

import pytest

from s2l_slam.config import as_dict, from_dict, load_ros_yaml
from s2l_slam.nodes.player_node import PlayerConfig
from s2l_slam.nodes.predictor_node import PredictorConfig
from s2l_slam.nodes.recorder_node import RecorderConfig

CONFIG = Path(__file__).parents[1] / "config"


@pytest.mark.parametrize(
    "file, node, cls",
    [
        ("recorder.yaml", "recorder", RecorderConfig),
        ("player.yaml", "player", PlayerConfig),
        ("predictor.yaml", "s2l_predictor", PredictorConfig),
    ],
)
def test_yaml_mirrors_the_dataclass_defaults(file, node, cls):
    assert as_dict(load_ros_yaml(cls, CONFIG / file, node)) == as_dict(cls())


def test_unknown_field_and_wrong_type_name_the_field():
    with pytest.raises(ValueError, match=r"cfg: unknown field\(s\) rat"):
        from_dict(PlayerConfig, {"rat": 2.0}, "cfg")
    with pytest.raises(ValueError, match=r"cfg.rate: expected float"):
        from_dict(PlayerConfig, {"rate": "fast"}, "cfg")
    assert from_dict(PlayerConfig, {"rate": 2, "topics": ["/a"]}).topics == ("/a",)


def test_a_list_parameter_left_empty_answers_a_query_with_its_empty_list(tmp_path):
    from rclpy.parameter import Parameter

    from s2l_slam.harness import Harness
    from s2l_slam.nodes.recorder_node import RecorderNode

    with Harness() as h:
        recorder = h.add(RecorderNode, output=str(tmp_path / "bag"))
        topics = recorder.get_parameter("topics")
        assert topics.type_ == Parameter.Type.STRING_ARRAY and list(topics.value) == []
        assert recorder.config.topics == ()
