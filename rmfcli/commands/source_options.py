"""The options every command that reads a recording shares: the recording itself and its cloud
topic, its SOR, how to read it (``--meta``, ``--rate``, ``--poses-file``) and which poses to
use (``--poses``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from rmfcli.commands import options as opt
from rmfcli.commands.options import Real

F = TypeVar("F", bound=Callable[..., Any])

POSE_MODES = ("recorded", "lidar-odometry", "auto")  # rmfcli.odometry.POSE_MODES, kept light
MAX_RATE_HZ = 1_000.0  # no spinning LiDAR turns faster

BAG_ARG = click.argument("bag", required=False, type=click.Path(path_type=Path))
CLOUD_TOPIC = click.option(
    "--cloud-topic",
    default=None,
    help="PointCloud2 or VelodyneScan topic (default: the only one).",
)
SOR_K = click.option(
    "--sor-k", type=opt.SOR_K, default=40, show_default=True, help="SOR neighbours k."
)
SOR_N = click.option(
    "--sor-n", type=opt.SOR_N, default=0.01, show_default=True, help="SOR std ratio n."
)
SOR_SEM = click.option(
    "--sor-semantics",
    type=str,
    default="open3d",
    show_default=True,
    help="open3d: k counts the point itself; pcl: k neighbours besides it (docs/data.md).",
)


def bag_or_bundled(bag: Path | None) -> Path:
    """BAG, or the bundled flight (generated on first use)."""
    if bag is not None:
        return bag
    from rmfcli.dataset import bundled_bag

    return bundled_bag(progress=lambda msg: click.echo(msg, err=True))


def bag_name(bag: Path | None) -> Path:
    """BAG, or where the bundled flight lies (without generating it): what outputs are checked
    against before any work."""
    if bag is not None:
        return bag
    from rmfcli.dataset import bundled_bag_path

    return bundled_bag_path()


def poses_option(func: F) -> F:
    """``--poses recorded|lidar-odometry|auto``."""
    return click.option(
        "--poses",
        "poses_mode",
        type=click.Choice(POSE_MODES),
        default="recorded",
        show_default=True,
        help="Which poses: the recording's own; estimated from the LiDAR (KISS-ICP); or auto, "
        "the recording's where it has them, else estimated.",
    )(func)


def reader_options(func: F) -> F:
    """``--meta``, ``--rate``, ``--poses-file``: what pcap captures and frame folders need."""
    for option in reversed(
        [
            click.option(
                "--meta",
                type=click.Path(dir_okay=False, path_type=Path),
                default=None,
                help="An Ouster pcap's metadata JSON (default: the one beside it).",
            ),
            click.option(
                "--rate",
                "rate_hz",
                type=Real(0.0, MAX_RATE_HZ, lo_open=True),
                default=None,
                help="Frames per second of a folder of frames (default: stamps from the file "
                "names).",
            ),
            click.option(
                "--poses-file",
                type=click.Path(dir_okay=False, path_type=Path),
                default=None,
                help="KITTI poses (one line a frame) for a folder of frames or a pcap "
                "(default: poses.txt in the folder).",
            ),
        ]
    ):
        func = option(func)
    return func


def reader_inputs(
    bag: Path, meta: Path | None, poses_file: Path | None
) -> list[tuple[str, Path | None]]:
    """Every file reading BAG reads, named for the clash check (``rmfcli.outputs``): BAG,
    ``--meta`` — or, without it, the metadata JSON an Ouster capture finds beside it — and
    ``--poses-file`` (a frame folder's own ``poses.txt`` lies inside BAG, which the check
    covers). An input that is a FIFO, a device or a socket is refused here, before any is read.

    Raises:
        InputError: BAG, ``--meta`` or ``--poses-file`` is a FIFO, a device or a socket.
    """
    from rmfcli.outputs import check_inputs

    inputs: list[tuple[str, Path | None]] = [
        ("BAG", bag),
        ("--meta", meta),
        ("--poses-file", poses_file),
    ]
    check_inputs(inputs)
    if meta is None and bag.is_file():
        import contextlib

        from rmfcli.errors import RmfError
        from rmfcli.sources.ouster import find_metadata, is_pcap

        # None, or several: reading the capture says so.
        with contextlib.suppress(RmfError):
            if is_pcap(bag):
                inputs.append(("BAG's metadata", find_metadata(bag, None)))
    return inputs


def source_options(meta: Path | None, rate_hz: float | None, poses_file: Path | None) -> Any:
    """The ``rmfcli.sources.SourceOptions`` of the parsed options."""
    from rmfcli.sources import SourceOptions

    return SourceOptions(meta=meta, rate_hz=rate_hz, poses_file=poses_file)
