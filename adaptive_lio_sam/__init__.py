"""adaptive_lio_sam: LIO-SAM-style LiDAR-inertial SLAM in Python with adaptive mapping intervals.

``adaptive_lio_sam.core`` is the ROS-free math; ``adaptive_lio_sam.nodes`` are thin rclpy nodes;
``adaptive_lio_sam.sim`` makes synthetic bags; ``adaptive_lio_sam.tools`` are the command-line
tools (run, evaluate, benchmark, generate_bag).
"""
__version__ = "0.1.0"
