"""S2L-SLAM: sonar-to-LiDAR SLAM through smoke."""

__version__ = "0.1.0"
