from glob import glob

from setuptools import find_packages, setup

PACKAGE = "s2l_slam"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    package_data={PACKAGE: ["data/*", "data/**/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="S2L-SLAM team",
    maintainer_email="team@s2l-slam.org",
    description="Sonar-to-LiDAR SLAM through smoke, on ROS 2 Jazzy.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "s2l = s2l_slam.cli:main",
            "sim_node = s2l_slam.nodes.sim_node:main",
            "slam_node = s2l_slam.nodes.slam_node:main",
            "s2l_predictor = s2l_slam.nodes.predictor_node:main",
            "recorder = s2l_slam.nodes.recorder_node:main",
            "player = s2l_slam.nodes.player_node:main",
            "selector = s2l_slam.nodes.selector_node:main",
        ],
    },
)
