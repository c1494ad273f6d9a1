"""config/sim.yaml mirrors the simulator's typed configs."""

from pathlib import Path

import pytest
import yaml

from s2l_slam.sim.lidar import Lidar, LidarConfig, SmokeConfig
from s2l_slam.sim.scenario import Scenario, SimConfig, config_to_dict, load_sim_config
from s2l_slam.sim.robot import RobotConfig
from s2l_slam.sim.world import default_world_path, load_world

SIM_YAML = Path(__file__).resolve().parents[1] / "config" / "sim.yaml"


def test_yaml_mirrors_the_dataclasses():
    assert yaml.safe_load(SIM_YAML.read_text()) == config_to_dict(SimConfig())
    assert load_sim_config(SIM_YAML) == SimConfig()


def test_partial_config_keeps_defaults(tmp_path):
    path = tmp_path / "sim.yaml"
    path.write_text("robot: {speed: 1}\nlidar: {mount: [0, 0, 0.5]}\n")
    config = load_sim_config(path)
    assert config.robot == RobotConfig(speed=1.0)
    assert config.lidar.mount == (0.0, 0.0, 0.5)
    assert config.smoke == SmokeConfig()


@pytest.mark.parametrize(
    "text, message",
    [
        ("robot: {sped: 1}", "robot.sped: unknown field"),
        ("sonar: {}", "sonar: unknown field"),
        ("lidar: {rate_hz: fast}", "lidar.rate_hz: must be float"),
        ("lidar: {mount: [1, 2]}", "lidar.mount: must be a list of 3 values"),
        ("world: {laps: 1.5}", "world.laps: must be int"),
        ("smoke: 3", "smoke: must be a mapping"),
    ],
)
def test_bad_config_names_the_field(tmp_path, text, message):
    path = tmp_path / "sim.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        load_sim_config(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_inconsistent_rates_and_steps_are_rejected():
    with pytest.raises(ValueError, match="whole multiple"):
        Scenario(SimConfig(robot=RobotConfig(control_rate_hz=45.0)))
    with pytest.raises(ValueError, match="whole number of smoke.step"):
        Lidar(load_world(default_world_path()), LidarConfig(), SmokeConfig(pulse_length=0.33), None)
