"""Every kind of recording behind one interface (``Source``): bags (ROS 1, ROS 2, MCAP; clouds
as PointCloud2 or raw Velodyne packets), Ouster pcap captures, folders of frame files.

``open_source(path, options)`` tells the kind from the content: a folder with metadata.yaml is a
ROS 2 bag and any other folder a folder of frames; a file that starts with a pcap magic is an
Ouster capture; anything else goes to the bag reader, which knows the bag formats and refuses
the rest. The readers of pcap (ouster-sdk) and packets (velodyne-decoder) are imported only
when such a recording is opened.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rmfcli.errors import BagError
from rmfcli.sources.base import Source


@dataclass(frozen=True)
class SourceOptions:
    """What some kinds of recording need besides their path.

    Attributes:
        meta: an Ouster capture's metadata JSON (default: found beside it).
        rate_hz: frames per second of a frames folder (default: stamps from the names).
        poses_file: a KITTI poses file for a frames folder or a capture (one line a frame).
    """

    meta: Path | None = None
    rate_hz: float | None = None
    poses_file: Path | None = None


def source_kind(path: Path) -> str:
    """``bag``, ``ouster-pcap`` or ``frames-folder`` (see the module docstring)."""
    from rmfcli.sources.ouster import is_pcap

    if path.is_dir() and not (path / "metadata.yaml").exists():
        return "frames-folder"
    if is_pcap(path):
        return "ouster-pcap"
    return "bag"


def open_source(path: str | Path, options: SourceOptions | None = None) -> Source:
    """Open any supported recording.

    Raises:
        BagError: a missing or unreadable recording, or an option its kind does not take.
    """
    p = Path(path)
    opts = options or SourceOptions()
    kind = source_kind(p)
    if opts.meta is not None and kind != "ouster-pcap":
        raise BagError(f"--meta {opts.meta}: {p} is no pcap capture; --meta is for Ouster pcap")
    if opts.rate_hz is not None and kind != "frames-folder":
        raise BagError(f"--rate: {p} is no folder of frames; its clouds carry their own stamps")
    if kind == "frames-folder":
        from rmfcli.sources.frames import FramesSource

        return FramesSource(p, rate_hz=opts.rate_hz, poses_file=opts.poses_file)
    if kind == "ouster-pcap":
        from rmfcli.sources.ouster import OusterPcapSource

        return OusterPcapSource(p, meta=opts.meta, poses_file=opts.poses_file)
    if opts.poses_file is not None:
        raise BagError(
            f"--poses-file {opts.poses_file}: a bag carries its own poses (--pose-topic); a "
            "poses file is for frame folders and pcap captures"
        )
    from rmfcli.bags import open_bag

    return open_bag(p)


__all__ = ["Source", "SourceOptions", "open_source", "source_kind"]
