"""The simulator: worlds, vehicle dynamics and control, LiDAR, and the gymnasium environments."""
