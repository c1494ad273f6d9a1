"""Every test run gets its own DDS domain and stays on loopback."""

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("S2L_DISCOVERY_RANGE", None)  # nor may the nodes the tests start as processes leave it
# One domain per pytest process, so that parallel runs on one machine never hear each other.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
