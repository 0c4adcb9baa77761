"""Recorded flights: one reader facade over ROS 1 / ROS 2 / MCAP, typed records, writers.

Only ``_rosbags`` imports rosbags and only ``_mcap`` imports mcap.
"""

from rmfcli.bags.reader import Bag, detect_format, open_bag, stitch_paths
from rmfcli.bags.records import Cloud, PlannerPath, PoseTrack, RawMessage, SensorPoses, TopicInfo

__all__ = [
    "Bag",
    "Cloud",
    "PlannerPath",
    "PoseTrack",
    "RawMessage",
    "SensorPoses",
    "TopicInfo",
    "detect_format",
    "open_bag",
    "stitch_paths",
]
