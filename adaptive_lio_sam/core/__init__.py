"""ROS-free core: numpy, scipy, gtsam, open3d. Nothing here imports rclpy."""
