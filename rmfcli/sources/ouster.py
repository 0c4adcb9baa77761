"""An Ouster ``.pcap`` capture and its sensor metadata JSON, read through ouster-sdk.

Only this module imports ouster-sdk. The metadata is ``meta`` (``--meta FILE``), else
``<capture stem>.json`` beside the capture, else the one ``.json`` in its folder. Before the
SDK reads anything the capture is checked against the metadata with a small pcap scan of our
own, because the SDK is silent where it should not be: a truncated capture just ends, and
metadata of another lidar mode gives half-empty or cropped frames without a word. So:

- a pcap record that runs past the end of the file → truncated capture, an error;
- no packet at all, or UDP datagrams only to the IMU port or to other ports than the
  metadata's lidar port → no LiDAR packets in the capture, an error;
- no UDP payload of the size the metadata's packet profile implies → metadata of another
  sensor or profile, an error;
- column measurement ids that do not span exactly the metadata's columns per frame → metadata
  of another lidar mode (e.g. 2048 × 10 for a 1024 × 10 capture), an error.

Each frame becomes one cloud in the **sensor frame** (``os_sensor``: the SDK's XYZ look-up
table with the metadata's lidar-to-sensor transform, no user extrinsics), the points with a
range > 0, stamped with the first valid column's timestamp (the sensor's clock: time since
boot unless it was PTP-synchronised). Fields: ``range`` (float32, m, as the sensor measured
it, from the lidar origin), ``reflectivity`` (uint16), ``ring`` (uint16 beam index, 0 = top),
``time`` (float32, s after the frame stamp).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rmfcli.bags.reader import decoded_cloud
from rmfcli.bags.records import Cloud, SensorPoses
from rmfcli.errors import BagError
from rmfcli.sources.base import SingleStreamSource, no_poses, poses_from_matrices
from rmfcli.sources.poses_file import read_kitti_poses, rotation_errors

PCAP_MAGICS = {
    b"\xd4\xc3\xb2\xa1": "<",  # microsecond stamps, little-endian
    b"\xa1\xb2\xc3\xd4": ">",
    b"\x4d\x3c\xb2\xa1": "<",  # nanosecond stamps
    b"\xa1\xb2\x3c\x4d": ">",
}
SENSOR_FRAME = "os_sensor"
# The sensor geometry that metadata may give (ouster-sdk takes any numbers: a zero transform
# makes every point the origin, 1e308 every point infinite): the lidar within 1 m of the sensor
# frame's origin, the beams within 0.1 m of the lidar's axis, and beam angles that are angles —
# altitudes within ±90°, azimuth offsets within ±180°.
MAX_LIDAR_OFFSET_MM = 1000.0
MAX_BEAM_ORIGIN_MM = 100.0


class PcapScan(NamedTuple):
    """What our own pass over a capture found.

    Attributes:
        records: pcap records.
        udp: (destination port, payload) of each unfragmented IPv4 UDP datagram.
        fragments: IP fragments seen (their payloads are not checked).
    """

    records: int
    udp: list[tuple[int, bytes]]
    fragments: int


def is_pcap(path: Path) -> bool:
    """True when ``path`` is a file that starts with a (non-ng) pcap magic."""
    if not path.is_file():
        return False
    with path.open("rb") as f:
        return f.read(4) in PCAP_MAGICS


def scan_pcap(path: Path) -> PcapScan:
    """Walk the records of a pcap file (Ethernet or Linux cooked link layers).

    Raises:
        BagError: a file too short for its header, or a record that runs past the end of
            the file (a truncated capture).
    """
    data = path.read_bytes()
    if len(data) < 24 or data[:4] not in PCAP_MAGICS:
        raise BagError(f"{path}: not a pcap capture (no pcap header)")
    end = PCAP_MAGICS[data[:4]]
    link = struct.unpack(end + "I", data[20:24])[0]
    off, records, fragments = 24, 0, 0
    udp: list[tuple[int, bytes]] = []
    while off < len(data):
        if off + 16 > len(data):
            raise BagError(f"{path}: truncated capture (record {records + 1} has no full header)")
        incl = struct.unpack(end + "I", data[off + 8 : off + 12])[0]
        if off + 16 + incl > len(data):
            raise BagError(
                f"{path}: truncated capture (record {records + 1} needs {incl} bytes, "
                f"{len(data) - off - 16} are left)"
            )
        frame = data[off + 16 : off + 16 + incl]
        off += 16 + incl
        records += 1
        ip = _ip_payload(frame, link)
        if ip is None or len(ip) < 20 or ip[0] >> 4 != 4 or ip[9] != 17:
            continue
        if struct.unpack(">H", ip[6:8])[0] & 0x3FFF:  # more-fragments flag or an offset
            fragments += 1
            continue
        ihl = (ip[0] & 15) * 4
        dport, ulen = struct.unpack(">HH", ip[ihl + 2 : ihl + 6])
        udp.append((dport, ip[ihl + 8 : ihl + ulen]))
    return PcapScan(records, udp, fragments)


def _ip_payload(frame: bytes, link: int) -> bytes | None:
    if link == 1:  # Ethernet, with at most one VLAN tag
        kind, start = struct.unpack(">H", frame[12:14])[0], 14
        if kind == 0x8100:
            kind, start = struct.unpack(">H", frame[16:18])[0], 18
        return frame[start:] if kind == 0x0800 else None
    if link == 113:  # Linux cooked capture
        return frame[16:] if struct.unpack(">H", frame[14:16])[0] == 0x0800 else None
    if link == 101:  # raw IP
        return frame
    return None


def find_metadata(pcap: Path, meta: Path | None) -> Path:
    """The metadata JSON of ``pcap`` (module docstring).

    Raises:
        BagError: none found (or several candidates and no ``--meta``).
    """
    if meta is not None:
        if not meta.is_file():
            raise BagError(f"--meta {meta}: no such file")
        return meta
    beside = pcap.with_suffix(".json")
    if beside.is_file():
        return beside
    jsons = sorted(pcap.parent.glob("*.json"))
    if len(jsons) == 1:
        return jsons[0]
    if not jsons:
        raise BagError(
            f"{pcap}: an Ouster capture needs its sensor metadata JSON; none beside it, give "
            "--meta FILE"
        )
    raise BagError(
        f"{pcap}: several JSON files beside it ({', '.join(p.name for p in jsons)}); choose "
        "the sensor metadata with --meta FILE"
    )


def check_sensor_geometry(
    *,
    altitudes: Any,
    azimuths: Any,
    beam_origin_mm: Any,
    lidar_to_sensor: Any,
    beams: int,
    where: str,
) -> None:
    """Refuse sensor metadata whose geometry no Ouster has (see ``MAX_LIDAR_OFFSET_MM``):
    ``altitudes`` and ``azimuths`` the beams' altitude and azimuth angles (degrees, one each of the
    ``beams``), ``beam_origin_mm`` the lidar origin to beam origin distance, ``lidar_to_sensor``
    the 4 × 4 transform (millimetres; its rotation a rotation, its last row 0 0 0 1).

    Raises:
        BagError: naming ``where`` (the metadata file), the key and what is wrong.
    """

    def numbers(value: Any, key: str, shape: tuple[int, ...]) -> np.ndarray:
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise BagError(f"{where}: {key} is not numbers") from None
        if array.shape != shape:
            want = " × ".join(map(str, shape)) or "one"
            raise BagError(f"{where}: {key} must be {want} numbers, got {array.size}")
        if not np.isfinite(array).all():
            raise BagError(f"{where}: {key} holds a number that is not finite")
        return array

    for key, value, most in (
        ("beam_altitude_angles", altitudes, 90.0),
        ("beam_azimuth_angles", azimuths, 180.0),
    ):
        angles = numbers(value, key, (beams,))
        if (np.abs(angles) > most).any():
            worst = float(angles[np.argmax(np.abs(angles))])
            raise BagError(f"{where}: {key} must lie within ±{most:g}°, got {worst:g}°")
    origin = float(numbers(beam_origin_mm, "lidar_origin_to_beam_origin_mm", ()))
    if not 0.0 <= origin <= MAX_BEAM_ORIGIN_MM:
        raise BagError(
            f"{where}: lidar_origin_to_beam_origin_mm must be in [0, {MAX_BEAM_ORIGIN_MM:g}] mm, "
            f"got {origin:g}"
        )
    T = numbers(lidar_to_sensor, "lidar_to_sensor_transform", (4, 4))
    if not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise BagError(f"{where}: lidar_to_sensor_transform's last row must be 0 0 0 1")
    bad = rotation_errors(T[None, :3, :3])
    if bad is not None:
        raise BagError(f"{where}: lidar_to_sensor_transform: {bad[1]}")
    offset = float(np.abs(T[:3, 3]).max())  # not the norm: it would overflow
    if offset > MAX_LIDAR_OFFSET_MM:
        raise BagError(
            f"{where}: lidar_to_sensor_transform puts the lidar {offset:.4g} mm from the sensor "
            f"frame on an axis (an Ouster's is a few cm; at most {MAX_LIDAR_OFFSET_MM:g} mm)"
        )


def _import_sdk() -> Any:
    try:
        from ouster.sdk import core, open_source
    except ImportError as err:
        raise BagError(
            "reading an Ouster pcap needs the ouster-sdk package (pip install "
            "'rmfcli[sources]'; scripts/setup-venv.sh installs it)"
        ) from err
    return core, open_source


class OusterPcapSource(SingleStreamSource):
    """An Ouster capture (module docstring)."""

    TOPIC = "lidar"

    def __init__(
        self, pcap: Path, *, meta: Path | None = None, poses_file: Path | None = None
    ) -> None:
        self.path = pcap
        self.format = "ouster-pcap"
        self.meta = find_metadata(pcap, meta)
        core, self._open_source = _import_sdk()
        try:
            self.info = core.SensorInfo(self.meta.read_text(errors="replace"))
        except (RuntimeError, ValueError) as err:
            first = str(err).strip().splitlines()
            raise BagError(
                f"{self.meta}: not Ouster sensor metadata ({' '.join(first[:3])[:200]})"
            ) from err
        self._core = core
        check_sensor_geometry(
            altitudes=self.info.beam_altitude_angles,
            azimuths=self.info.beam_azimuth_angles,
            beam_origin_mm=self.info.lidar_origin_to_beam_origin_mm,
            lidar_to_sensor=self.info.lidar_to_sensor_transform,
            beams=int(self.info.format.pixels_per_column),
            where=str(self.meta),
        )
        self._check_capture()
        self.poses_file = poses_file
        self._frames: list[Cloud] | None = None

    # -- checks ----------------------------------------------------------------------------
    def _check_capture(self) -> None:
        info, core = self.info, self._core
        pf = core.PacketFormat(info)
        size = int(pf.lidar_packet_size)
        scan = scan_pcap(self.path)
        port = int(info.config.udp_port_lidar or 0)
        lidar = [p for d, p in scan.udp if len(p) == size and (not port or d == port)]
        if not lidar:
            if scan.fragments and not scan.udp:
                return  # fragmented jumbo packets: left to the SDK's reassembly
            self._check_lidar_packets_exist(scan, port)
            sizes = sorted({len(p) for _, p in scan.udp}, reverse=True)[:4]
            raise BagError(
                f"{self.meta}: metadata of another sensor or packet profile for {self.path.name} "
                f"({info.prod_line} {info.config.lidar_mode} {info.format.udp_profile_lidar} "
                f"packets are {size} bytes; the capture's are {', '.join(map(str, sizes)) or 'none'})"
            )
        cpf = int(info.format.columns_per_frame)
        head, col = int(pf.packet_header_size), int(pf.col_size)
        mids = {
            struct.unpack_from("<H", p, head + c * col + 8)[0]
            for p in lidar
            for c in range(int(pf.columns_per_packet))
        }
        lo, hi = min(mids), max(mids)
        window = info.format.column_window
        if hi >= cpf or (
            len(lidar) * int(pf.columns_per_packet) >= cpf
            and hi - lo + 1 < (window[1] - window[0] + 1)
        ):
            raise BagError(
                f"{self.meta}: metadata of another lidar mode for {self.path.name}: it says "
                f"{info.config.lidar_mode} ({cpf} columns a frame), the packets' columns run "
                f"{lo}…{hi}"
            )

    def _check_lidar_packets_exist(self, scan: PcapScan, port: int) -> None:
        """Raise a ``BagError`` when no datagram of the capture can be a LiDAR packet — none at
        all, or only ones to the IMU port or to other ports than the metadata's lidar port —
        which is the capture's fault, not its metadata's."""
        imu = int(self.info.config.udp_port_imu or 0)
        if any(d != imu and (not port or d == port) for d, _ in scan.udp):
            return  # datagrams where LiDAR packets go: their size is the metadata's to explain
        if not scan.records:
            why = "the capture holds no packet"
        elif not scan.udp:
            why = f"none of its {scan.records} packets is an IPv4 UDP datagram"
        else:
            seen: dict[int, set[int]] = {}
            for d, p in scan.udp:
                seen.setdefault(d, set()).add(len(p))
            ports = ", ".join(
                f"{d} ({'IMU, ' if d == imu else ''}{'/'.join(map(str, sorted(n)[:3]))} bytes)"
                for d, n in sorted(seen.items())[:4]
            )
            where = f"the lidar port {port} of {self.meta.name}" if port else "a LiDAR port"
            to = "port" if len(seen) == 1 else "ports"
            why = f"none of its {len(scan.udp)} UDP datagrams goes to {where}: they go to {to} {ports}"
        raise BagError(f"no LiDAR packets in {self.path}: {why}")

    # -- frames ----------------------------------------------------------------------------
    def _read(self) -> list[Cloud]:
        if self._frames is not None:
            return self._frames
        core = self._core
        lut = core.XYZLut(self.info, use_extrinsics=False)
        frames: list[Cloud] = []
        self._columns: list[int] = []  # valid columns of each frame
        try:
            src = self._open_source(str(self.path), meta=[str(self.meta)])
        except Exception as err:  # the SDK raises RuntimeError / ValueError / its own types
            raise BagError(f"{self.path}: ouster-sdk cannot open it ({err})") from err
        try:
            for frame_set in src:
                scan = frame_set[0]
                if scan is None:
                    continue
                rng = scan.field("RANGE")
                cols = (np.asarray(scan.status) & 1).astype(bool)
                ok = (rng > 0) & cols[None, :]
                if not cols.any():
                    continue
                ts = np.asarray(scan.timestamp, dtype=np.int64)
                stamp = int(ts[cols][0])
                xyz = lut(rng)
                ring = np.broadcast_to(np.arange(rng.shape[0], dtype=np.uint16)[:, None], rng.shape)
                t = np.broadcast_to(((ts - stamp) / 1e9).astype(np.float32)[None, :], rng.shape)
                fields = {
                    "range": (rng[ok] / 1000.0).astype(np.float32),
                    "reflectivity": scan.field("REFLECTIVITY")[ok].astype(np.uint16),
                    "ring": ring[ok],
                    "time": t[ok],
                }
                cloud = decoded_cloud(stamp, stamp, SENSOR_FRAME, xyz[ok], fields)
                frames.append(cloud)
                self._columns.append(int(cols.sum()))
        finally:
            src.close()
        if not frames:
            raise BagError(f"{self.path}: no complete Ouster frame in the capture")
        self._frames = frames
        return frames

    def cloud_count(self, topic: str) -> int:
        return len(self._read())

    def clouds(self, topic: str | None = None, *, keep_fields: bool = True) -> Iterator[Cloud]:
        self.cloud_topic(topic)
        for c in self._read():
            yield c if keep_fields else c._replace(fields={})

    def sensor_poses(
        self, sensor_frame: str, stamps_ns: Any, pose_topic: str | None = None
    ) -> SensorPoses:
        """The ``--poses-file`` pose of each frame asked for; none without one."""
        self.check_pose_topic(pose_topic)
        st = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        if self.poses_file is None:
            return no_poses(sensor_frame, st, "a pcap capture carries no poses")
        frames = np.asarray([c.stamp_ns for c in self._read()], dtype=np.int64)
        T = read_kitti_poses(self.poses_file, expected=len(frames))
        index = np.clip(np.searchsorted(frames, st), 0, len(frames) - 1)
        valid = frames[index] == st
        return poses_from_matrices(
            sensor_frame, "poses_file", st, T[index], f"poses file {self.poses_file}", valid
        )

    def describe(self) -> dict[str, Any]:
        """Inspect's view: the sensor, its mode and profile, the frames."""
        info = self.info
        frames = self._read()
        width = int(info.format.columns_per_frame)
        return {
            "sensor": str(info.prod_line),
            "serial": str(info.sn),
            "firmware": str(info.fw_rev),
            "mode": str(info.config.lidar_mode),
            "profile": str(info.format.udp_profile_lidar),
            "beams": int(info.format.pixels_per_column),
            "metadata": str(self.meta),
            "frames": len(frames),
            "complete_frames": sum(n == width for n in self._columns),
            "first_valid_points": len(frames[0].points),
            "span_ns": (frames[0].stamp_ns, frames[-1].stamp_ns),
        }
