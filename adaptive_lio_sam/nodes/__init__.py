"""Thin rclpy nodes: declare parameters, convert messages, call the core, publish."""
