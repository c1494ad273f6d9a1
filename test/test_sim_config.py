"""config/sim.yaml, sim_node's parameter file, mirrors the simulator's typed configs."""

from pathlib import Path

import pytest

from s2l_slam.config import as_dict, load_ros_yaml
from s2l_slam.nodes.sim_node import SimNodeConfig
from s2l_slam.sim.lidar import Lidar, LidarConfig, SmokeConfig
from s2l_slam.sim.robot import RobotConfig
from s2l_slam.sim.scenario import Scenario, SimConfig, load_sim_config
from s2l_slam.sim.world import default_world_path, load_world

SIM_YAML = Path(__file__).resolve().parents[1] / "config" / "sim.yaml"


def test_yaml_mirrors_the_dataclasses():
    assert as_dict(load_sim_config(SIM_YAML, SimNodeConfig)) == as_dict(SimConfig())
    assert as_dict(load_ros_yaml(SimNodeConfig, SIM_YAML, "sim_node", beside=SimConfig)) == as_dict(SimNodeConfig())
    import yaml

    keys = set(yaml.safe_load(SIM_YAML.read_text())["sim_node"]["ros__parameters"])
    assert keys == set(as_dict(SimConfig())) | set(as_dict(SimNodeConfig()))  # nothing else in it


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "sim.yaml"
    body = "\n".join("    " + line for line in text.splitlines())
    path.write_text(f"sim_node:\n  ros__parameters:\n{body}\n")
    return path


def test_partial_config_keeps_defaults(tmp_path):
    config = load_sim_config(write(tmp_path, "robot: {speed: 1}\nlidar: {mount: [0, 0, 0.5]}\nseed: 4"), SimNodeConfig)
    assert config.robot == RobotConfig(speed=1.0)
    assert config.lidar.mount == (0.0, 0.0, 0.5)
    assert config.smoke == SmokeConfig()


@pytest.mark.parametrize(
    "text, message",
    [
        ("robot: {sped: 1}", "robot: unknown field(s) sped"),
        ("lidar: {rate_hz: fast}", "lidar.rate_hz: expected float"),
        ("lidar: {mount: [1, 2]}", "lidar.mount: expected a list of 3 values"),
        ("world: {laps: 1.5}", "world.laps: expected int"),
        ("smoke: 3", "smoke: must be a mapping"),
        ("sonr: {noise_rms: 1}", "unknown field(s) sonr"),  # a misspelt section is not ignored
        ("robot: {speed: 0.0}", "robot.speed must be > 0, got 0.0"),  # the route would never end
        ("robot: {speed: -0.7}", "robot.speed must be > 0"),
        ("lidar: {min_range: 12.0}", "lidar.min_range (12.0) must be below lidar.max_range (10.0)"),
        ("lidar: {range_noise: -0.01}", "lidar.range_noise must be >= 0"),
        ("smoke: {step: 0.0}", "smoke.step must be > 0"),
        ("sonar: {speed_of_sound: 0.0}", "sonar.speed_of_sound must be > 0"),
        ("sonar: {microphone_count: 0}", "sonar.microphone_count must be > 0"),
    ],
)
def test_bad_config_names_the_field(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as err:
        load_sim_config(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_inconsistent_rates_and_steps_are_rejected():
    with pytest.raises(ValueError, match="whole multiple"):
        Scenario(SimConfig(robot=RobotConfig(control_rate_hz=45.0)))
    with pytest.raises(ValueError, match="whole number of smoke.step"):
        Lidar(load_world(default_world_path()), LidarConfig(), SmokeConfig(pulse_length=0.33), None)
