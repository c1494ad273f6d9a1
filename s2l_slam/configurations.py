"""The experiment's configurations: what feeds the SLAM in each. A module of its own, without
heavy imports, so that the CLI can list them instantly."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Configuration:
    """What feeds the SLAM in one experiment configuration. Every configuration runs the same
    simulator (trajectory, odometry noise), selector code and SLAM parameters."""

    name: str
    smoke: bool
    predictor: bool
    selector_mode: str
    use_smoke_detector: bool
    fog_filter: bool
    """The selector drops the LiDAR's weak echoes (smoke seen from outside); off for the
    LiDAR-only baselines, which feed the SLAM the LiDAR as it is."""
    description: str


CONFIGURATIONS = {
    c.name: c
    for c in (
        Configuration("lidar_clean", False, False, "lidar", True, False, "no smoke, LiDAR only"),
        Configuration("lidar_smoke", True, False, "lidar", True, False, "smoke, LiDAR only"),
        Configuration("lidar_fogfilter_smoke", True, False, "lidar", True, True,
                      "smoke, LiDAR only, its weak (smoke) echoes dropped: the sceptic's baseline"),
        Configuration("odom_smoke", True, False, "odom", True, True,
                      "smoke; no scans while the LiDAR is degraded: the SLAM rides on odometry"),
        Configuration("s2l_smoke", True, True, "switch", True, True, "smoke; the selector switches to S2L-Net"),
        Configuration("s2l_smoke_nodetector", True, True, "switch", False, True,
                      "as s2l_smoke, without the smoke detector"),
        Configuration("fusion_smoke", True, True, "fusion", True, True,
                      "smoke; per beam, the LiDAR where trusted, S2L-Net where not"),
    )
}
