"""rmfcli: LiDAR-based collision avoidance for the Resilient Micro Flyer, without ROS.

Importing the package registers the gymnasium environments ``rmfcli/ObstacleAvoidance-v0`` and
``rmfcli/Tracking-v0`` (gymnasium itself is light; PyBullet and Open3D load only when an
environment is made).
"""

__version__ = "0.1.0"


def _register_envs() -> None:
    try:
        from rmfcli.sim.registration import register
    except ImportError:  # pragma: no cover - gymnasium missing: the CLI still answers --help
        return
    register()


_register_envs()
