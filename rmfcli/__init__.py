"""rmfcli: LiDAR-based collision avoidance for the Resilient Micro Flyer, without ROS."""

__version__ = "0.1.0"
