"""Synthetic LiDAR + IMU + GPS bags with exact ground truth (raycast worlds).

A VLP-16 (points_raw), a 9-axis IMU and a GPS receiver move through a triangle-mesh world
(``park`` or ``urban``) along a smooth trajectory; the result is a rosbag2 (mcap) with the
ground truth beside it. ``make_bag(tmp_path, "tiny")`` gives a test bag in a few seconds;
:class:`BagInfo` gives its trajectory (``pose(t)``, velocities) and world meshes (point-to-mesh
distance). Nothing here imports rclpy.
"""
from __future__ import annotations

from .generate import GENERATOR_VERSION, BagInfo, generate, load_bag, make_bag
from .lidar import VLP16, LidarSimulator
from .presets import EXTRINSICS, PRESETS, ROUTES, WORLDS, SimConfig, SimError, config_from_dict, sim_config
from .trajectory import Trajectory
from .world import Surface, Terrain, World

__all__ = [
    "BagInfo", "generate", "make_bag", "load_bag", "GENERATOR_VERSION",
    "SimConfig", "SimError", "sim_config", "config_from_dict", "PRESETS", "WORLDS", "ROUTES",
    "EXTRINSICS", "Trajectory", "World", "Surface", "Terrain", "VLP16", "LidarSimulator",
]
