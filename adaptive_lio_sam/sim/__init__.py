"""Synthetic LiDAR + IMU + GPS bags with exact ground truth (raycast worlds)."""
