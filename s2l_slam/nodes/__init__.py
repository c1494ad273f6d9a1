"""Thin rclpy nodes: parameters <-> configs, messages <-> arrays, calls into the core."""
