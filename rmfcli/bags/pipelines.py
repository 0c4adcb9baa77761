"""The pipelines behind ``rmfcli inspect``, ``filter`` and ``features``: one function each.

They take an open ``Source`` (a ``Bag``, an Ouster capture, a folder of frames:
``rmfcli.sources``) and explicit settings, write their outputs atomically (a temporary
sibling renamed when complete) and return a summary dict; the CLI only parses and prints.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from rmfcli.bags.reader import INFO_TOPIC, Bag
from rmfcli.bags.recording import FilterRecorder, NullFilterRecorder
from rmfcli.bags.records import (
    PATH_TYPES,
    POINTCLOUD2,
    POSE_TYPES,
    TFMESSAGE,
    VELODYNE_SCAN,
    BlindScans,
    SensorPoses,
)
from rmfcli.bags.writer import BagCopy, check_output_name
from rmfcli.errors import BagError
from rmfcli.features import FeatureParams, pointcloud_features
from rmfcli.filtering import (
    ScanSor,
    SorParams,
    SorResult,
    resolve_backend,
    resolve_workers,
    sor_results,
    statistical_outlier_removal,
)
from rmfcli.geometry import transform_points
from rmfcli.outputs import atomic_path, check_distinct, output_set
from rmfcli.pointcloud2 import DATATYPES, decode, select_records
from rmfcli.sources.base import Source

Progress = Callable[[int, int], None]
T = TypeVar("T")


def _no_progress(done: int, total: int) -> None:
    pass


# -- inspect -----------------------------------------------------------------------------------


def inspect_bag(bag: Bag) -> dict[str, Any]:
    """What a bag holds, from its index and a few small messages (no cloud but the first decoded).

    Returns:
        ``{"format", "path", "synthetic", "note", "start_ns", "end_ns", "duration_s",
        "topics": [{"name", "type", "count"}], "clouds": [...], "poses": {...}, "path": {...}}``.
    """
    start, end = bag.time_span()
    note = bag.info_text()
    out: dict[str, Any] = {
        "format": bag.format,
        "file": str(bag.path),
        "synthetic": bool(note and note.upper().startswith("SYNTHETIC")),
        "note": note,
        "start_ns": start,
        "end_ns": end,
        "duration_s": round((end - start) / 1e9, 6) if end > start else 0.0,
        "topics": [
            {"name": t.name, "type": t.msgtype, "count": t.count}
            for t in sorted(bag.topics.values(), key=lambda t: t.name)
        ],
    }
    clouds = []
    for name in bag.topics_of_type(POINTCLOUD2):
        entry: dict[str, Any] = {"topic": name, "messages": bag.topics[name].count}
        for raw in bag.raw_messages([name]):
            msg = bag.deserialize(raw)
            from rmfcli.bags.reader import cloud_layout

            layout = cloud_layout(msg)
            entry.update(
                frame_id=str(msg.header.frame_id),
                fields=[
                    {
                        "name": f.name,
                        "offset": f.offset,
                        "type": DATATYPES.get(f.datatype, "?"),
                        "count": f.count,
                    }
                    for f in layout.fields
                ],
                point_step=layout.point_step,
                height=layout.height,
                width=layout.width,
                bigendian=layout.is_bigendian,
                first_points=layout.height * layout.width,
            )
            try:
                entry["first_valid_points"] = int(
                    decode(layout, msg.data, keep_fields=False).points.shape[0]
                )
            except BagError as err:
                entry["error"] = str(err)
            break
        clouds.append(entry)
    for name in bag.topics_of_type(VELODYNE_SCAN):
        clouds.append(_inspect_packets(bag, name))
    out["clouds"] = clouds
    tree = bag.tf_tree()
    pose_topics = bag.topics_of_type(*POSE_TYPES)
    poses: dict[str, Any] = {
        "tf_topics": bag.topics_of_type(TFMESSAGE),
        "tf": tree.describe(),
        "pose_topics": pose_topics,
    }
    if clouds and "frame_id" in clouds[0]:
        try:
            sp = bag.sensor_poses(clouds[0]["frame_id"], [], None)
            poses.update(
                found=not sp.source.startswith("none"),
                source=sp.source,
                body_frame=sp.body_frame,
                world_frame=sp.world_frame,
            )
        except BagError as err:
            poses.update(found=False, error=str(err))
    else:
        poses["found"] = bool(pose_topics) or tree.has_dynamic()
    out["poses"] = poses
    path_topics = bag.topics_of_type(*PATH_TYPES)
    out["path"] = {
        "found": bool(path_topics),
        "topics": [
            {"name": t, "type": bag.topics[t].msgtype, "count": bag.topics[t].count}
            for t in path_topics
        ],
    }
    return out


def _inspect_packets(bag: Bag, name: str) -> dict[str, Any]:
    """A raw Velodyne packet topic: the model and return mode, the first scan decoded."""
    from rmfcli.bags._velodyne import describe_model, packet_model

    entry: dict[str, Any] = {"topic": name, "messages": bag.topics[name].count, "packets": True}
    for raw in bag.raw_messages([name]):
        msg = bag.deserialize(raw)
        entry.update(frame_id=str(msg.header.frame_id), packets_per_scan=len(msg.packets))
        if len(msg.packets):
            entry.update(describe_model(*packet_model(msg.packets[0].data)))
        try:
            cloud, _ = bag.decode_cloud(raw, keep_fields=False)
            entry.update(first_valid_points=len(cloud.points), first_points=len(cloud.points))
        except BagError as err:
            entry["error"] = str(err)
        break
    return entry


def inspect_source(src: Source, poses_mode: str = "recorded") -> dict[str, Any]:
    """What any recording holds (``inspect_bag`` for a bag, the source's own ``describe``
    otherwise, in the same shape), and which poses ``--poses poses_mode`` would use.

    Returns:
        ``inspect_bag``'s keys; a non-bag source adds ``sensor`` (its ``describe()``), and
        ``poses["use"]`` says what the commands would use.
    """
    from rmfcli.odometry import describe_choice

    if isinstance(src, Bag):
        out = inspect_bag(src)
        frame = out["clouds"][0].get("frame_id") if out["clouds"] else None
    else:
        desc: dict[str, Any] = src.describe()  # type: ignore[attr-defined]
        start, end = desc["span_ns"]
        topic = src.cloud_topic()
        first = next(iter(src.clouds(topic, keep_fields=False)))
        frame = first.frame_id
        out = {
            "format": src.format,
            "file": str(src.path),
            "synthetic": False,
            "note": None,
            "start_ns": start,
            "end_ns": end,
            "duration_s": round((end - start) / 1e9, 6) if end > start else 0.0,
            "topics": [{"name": topic, "type": src.format, "count": src.cloud_count(topic)}],
            "clouds": [
                {
                    "topic": topic,
                    "messages": src.cloud_count(topic),
                    "frame_id": frame,
                    "fields": [],
                    "first_valid_points": desc.get("first_valid_points"),
                }
            ],
            "sensor": desc,
            "path": {"found": False, "topics": []},
        }
        recorded = src.sensor_poses(frame, [], None)
        out["poses"] = {
            "tf_topics": [],
            "tf": [],
            "pose_topics": [],
            "found": not recorded.source.startswith("none"),
            "source": recorded.source,
            "body_frame": recorded.body_frame,
            "world_frame": recorded.world_frame,
        }
    if frame is not None and "error" not in out["poses"]:
        recorded = src.sensor_poses(frame, [], None)
        out["poses"]["use"] = describe_choice(poses_mode, recorded)
    out["warnings"] = _inspect_warnings(out)
    return out


def _inspect_warnings(info: dict[str, Any]) -> list[str]:
    """What inspect, which decodes one cloud of each topic, can tell of scans with no valid
    point: that first cloud's (and, of a frames folder, its files of 0 bytes); the commands
    that go through every scan count them all (``BlindScans``)."""
    warnings = []
    for c in info["clouds"]:
        where = f"{info['file']}: {c['topic']}"
        if "error" in c:
            warnings.append(f"{where}: its first cloud cannot be decoded ({c['error']})")
        elif c.get("first_valid_points") == 0:
            warnings.append(
                f"{where}: its first scan holds no valid point (empty, or only NaN, infinite "
                "or (0, 0, 0) points); filter, features and replay count every such scan"
            )
    empty = (info.get("sensor") or {}).get("empty_files")
    if empty:
        frames = info["sensor"]["frames"]
        warnings.append(f"{info['file']}: {empty} of {frames} frame files are empty (0 bytes)")
    return warnings


def resolve_poses(
    src: Source,
    mode: str,
    frame: str,
    stamps_ns: Any,
    pose_topic: str | None,
    odometry: Any = None,
) -> SensorPoses:
    """The poses a command uses at ``stamps_ns``: the recording's, or ``odometry``'s estimate
    (an ``rmfcli.odometry.LidarOdometry`` fed with these scans) where ``mode`` asks for it."""
    from rmfcli.odometry import estimated_poses, needs_estimate

    recorded = src.sensor_poses(frame, [], pose_topic)
    if needs_estimate(mode, recorded):
        if odometry is None:
            raise BagError("internal: lidar odometry asked for but not run")
        return estimated_poses(odometry, stamps_ns, recorded.body_frame, recorded.T_body_sensor)
    return src.sensor_poses(frame, stamps_ns, pose_topic)


def wants_odometry(src: Source, mode: str, frame: str, pose_topic: str | None) -> Any:
    """A fresh ``LidarOdometry`` when ``--poses mode`` needs one on this recording, else None."""
    from rmfcli.odometry import LidarOdometry, needs_estimate

    if needs_estimate(mode, src.sensor_poses(frame, [], pose_topic)):
        return LidarOdometry()
    return None


def write_poses(
    src: Source,
    out: Path,
    mode: str = "auto",
    *,
    cloud_topic: str | None = None,
    pose_topic: str | None = None,
    progress: Progress = _no_progress,
) -> dict[str, Any]:
    """Write the sensor's pose at every scan, ``T_world_sensor``, as the poses ``mode``
    resolves to: KITTI (``.txt``, 12 numbers a line) or TUM (``.tum``, stamp in seconds).
    Scans without a pose are left out (and counted).

    Returns:
        ``{"output", "format", "source", "world_frame", "poses", "scans"}``.
    """
    from rmfcli.geometry import make_transform
    from rmfcli.sources.poses_file import format_poses

    format_poses(out, [], np.empty((0, 4, 4)))  # refuses a wrong suffix before any work
    check_distinct({"input": src.path}, {"--write-poses": out})
    topic = src.cloud_topic(cloud_topic)
    total = src.cloud_count(topic)
    stamps: list[int] = []
    blind = BlindScans()
    odo = None
    frame = ""
    for cloud in src.clouds(topic, keep_fields=False):
        blind.add(cloud)
        if not stamps:
            frame = cloud.frame_id
            odo = wants_odometry(src, mode, frame, pose_topic)
        if odo is not None:
            odo.add(cloud.points)
        stamps.append(cloud.stamp_ns)
        progress(len(stamps), total)
    if not stamps:
        raise BagError(f"{src.path}: topic {topic} has no messages")
    warning = blind.warning(
        str(src.path),
        some="the poses estimated from the LiDAR (--poses auto) see nothing there",
        every="no pose can be estimated from the LiDAR (--poses auto)",
    )
    poses = resolve_poses(src, mode, frame, stamps, pose_topic, odo)
    if not poses.valid.any():
        raise BagError(f"{src.path}: no poses to write ({poses.source}); try --poses auto")
    ok = poses.valid
    T = make_transform(poses.quaternions[ok], poses.positions[ok]) @ poses.T_body_sensor
    text = format_poses(out, np.asarray(stamps)[ok], T)
    with atomic_path(out) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return {
        "output": str(out),
        "format": "kitti" if out.suffix == ".txt" else "tum",
        "source": poses.source,
        "world_frame": poses.world_frame,
        "poses": int(ok.sum()),
        "scans": len(stamps),
        "empty_scans": blind.blind,
        "warnings": [warning] if warning and odo is not None else [],
    }


# -- filter ------------------------------------------------------------------------------------


def filter_bag(
    bag: Source,
    params: SorParams,
    out: Path,
    *,
    cloud_topic: str | None = None,
    record: Path | None = None,
    workers: int | None = None,
    progress: Progress = _no_progress,
) -> dict[str, Any]:
    """SOR on every cloud of ``bag``; write the result to ``out`` (same format, or ``.npz``).

    In a bag output every other topic is copied unchanged and each filtered cloud keeps its
    header and fields, becoming unorganised (height 1) with only the kept records. The SOR
    runs on ``workers`` cores (``rmfcli.filtering.sor_results``: None, every core; 1, this
    process); the outputs are the same, byte for byte, whatever their number.

    Returns:
        ``{"input", "output", "cloud_topic", "sor", "backend", "workers", "points_in",
        "points_kept", "ms_per_scan", "scans": [{"stamp_ns", "points_in", "points_kept", "ms",
        "filtered"}]}``; points are valid points only, ``ms`` a scan's SOR on one core.
    """
    workers = resolve_workers(workers)
    check_distinct({"input": bag.path}, {"output": out, "recording": record})
    topic = bag.cloud_topic(cloud_topic)
    npz = out.suffix == ".npz"
    if not isinstance(bag, Bag) or bag.is_packet_topic(topic):
        if not npz:
            raise BagError(
                f"-o {out}: the clouds of {bag.path} ({topic}) were decoded, not stored as "
                "PointCloud2, so the filtered clouds go to an .npz file"
            )
        return _filter_to_npz(bag, topic, params, out, record, workers, progress)
    check_output_name(bag, out)
    total = bag.topics[topic].count
    scans: list[dict[str, Any]] = []
    blind = BlindScans()
    arrays: dict[str, list[Any]] = {"stamps": [], "kept": [], "removed": []}
    frame = ""
    with contextlib.ExitStack() as stack:
        tmp_out = stack.enter_context(atomic_path(out, directory=bag.path.is_dir() and not npz))
        recorder: FilterRecorder | NullFilterRecorder = NullFilterRecorder()
        if record is not None:
            recorder = FilterRecorder(
                stack.enter_context(atomic_path(record)),
                f"SOR k={params.k} n={params.std_ratio} ({params.semantics}) of {bag.path}",
            )
        copy = None if npz else BagCopy(bag, tmp_out)

        def messages() -> Iterator[tuple[tuple[Any, Any, Any], Any]]:
            for raw in bag.raw_messages(None if not npz else [topic]):
                if raw.topic != topic:
                    yield (raw, None, None), None
                    continue
                cloud, msg = bag.decode_cloud(raw, keep_fields=False)
                yield (raw, cloud, msg), cloud.points

        stream = stack.enter_context(contextlib.closing(_sor_in_order(messages(), params, workers)))
        for (raw, cloud, msg), scan in stream:
            if scan is None:
                if copy is not None:
                    copy.write(raw)
                continue
            frame = cloud.frame_id
            blind.add(cloud)
            res = _scan_row(cloud, scan, scans)
            kept_pts = cloud.points[res.keep]
            removed_pts = cloud.points[~res.keep]
            recorder.log_scan(cloud.stamp_ns, cloud.frame_id, kept_pts, removed_pts)
            if copy is not None:
                layout, data = select_records(cloud.layout, msg.data, cloud.record_index[res.keep])
                new = dataclasses.replace(
                    msg,
                    height=1,
                    width=layout.width,
                    row_step=layout.row_step,
                    data=np.frombuffer(data, dtype=np.uint8),
                    is_dense=True,
                )
                copy.write(raw, bag.serialize(new, raw.msgtype))
            else:
                arrays["stamps"].append(cloud.stamp_ns)
                arrays["kept"].append(kept_pts)
                arrays["removed"].append(removed_pts)
            progress(len(scans), total)
        if copy is not None:
            copy.close()
        else:
            _save_filtered_npz(tmp_out, arrays, frame, params)
        recorder.close()
    return _filter_report(
        bag.path, out, "npz" if npz else bag.format, topic, params, workers, scans, blind
    )


def _filter_to_npz(
    src: Source,
    topic: str,
    params: SorParams,
    out: Path,
    record: Path | None,
    workers: int,
    progress: Progress,
) -> dict[str, Any]:
    """``filter_bag`` for clouds that were never PointCloud2 messages: .npz output only."""
    total = src.cloud_count(topic)
    scans: list[dict[str, Any]] = []
    blind = BlindScans()
    arrays: dict[str, list[Any]] = {"stamps": [], "kept": [], "removed": []}
    frame = ""
    with contextlib.ExitStack() as stack:
        tmp_out = stack.enter_context(atomic_path(out))
        recorder: FilterRecorder | NullFilterRecorder = NullFilterRecorder()
        if record is not None:
            recorder = FilterRecorder(
                stack.enter_context(atomic_path(record)),
                f"SOR k={params.k} n={params.std_ratio} ({params.semantics}) of {src.path}",
            )
        clouds = ((cloud, cloud.points) for cloud in src.clouds(topic, keep_fields=False))
        stream = stack.enter_context(contextlib.closing(_sor_in_order(clouds, params, workers)))
        for cloud, scan in stream:
            assert scan is not None  # every record is a cloud
            frame = cloud.frame_id
            blind.add(cloud)
            res = _scan_row(cloud, scan, scans)
            kept_pts, removed_pts = cloud.points[res.keep], cloud.points[~res.keep]
            recorder.log_scan(cloud.stamp_ns, cloud.frame_id, kept_pts, removed_pts)
            arrays["stamps"].append(cloud.stamp_ns)
            arrays["kept"].append(kept_pts)
            arrays["removed"].append(removed_pts)
            progress(len(scans), total)
        _save_filtered_npz(tmp_out, arrays, frame, params)
        recorder.close()
    return _filter_report(src.path, out, "npz", topic, params, workers, scans, blind)


def _sor_in_order(
    records: Iterable[tuple[T, Any]], params: SorParams, workers: int
) -> Generator[tuple[T, ScanSor | None], None, None]:
    """``records`` — (record, its (M, 3) points or None) — given back in their order, each
    with the SOR of its points (None for a record without), the SOR on ``workers`` cores. The
    records read ahead for the workers wait here, so the memory stays bounded by their window."""
    pending: deque[tuple[T, bool]] = deque()

    def clouds() -> Iterator[Any]:
        for record, points in records:
            pending.append((record, points is not None))
            if points is not None:
                yield points

    with contextlib.closing(sor_results(clouds(), params, workers)) as results:
        for scan in results:
            record, is_cloud = pending.popleft()
            while not is_cloud:
                yield record, None
                record, is_cloud = pending.popleft()
            yield record, scan
    while pending:
        yield pending.popleft()[0], None


def _scan_row(cloud: Any, scan: ScanSor, scans: list[dict[str, Any]]) -> SorResult:
    """The SOR of one decoded cloud, its row (stamp, points in and kept, milliseconds on one
    core) appended to ``scans``."""
    res = scan.result
    scans.append(
        {
            "stamp_ns": cloud.stamp_ns,
            "points_in": res.valid,
            "points_kept": res.kept,
            "ms": round(scan.seconds * 1e3, 3),
            "filtered": res.filtered,
        }
    )
    return res


def _filter_report(
    source: Path,
    out: Path,
    fmt: str,
    topic: str,
    params: SorParams,
    workers: int,
    scans: list[dict[str, Any]],
    blind: BlindScans,
) -> dict[str, Any]:
    """The report of one ``filter`` run over ``scans`` (``_scan_row``'s rows), ``blind`` the
    scans of them with no valid point."""
    pin = sum(s["points_in"] for s in scans)
    warning = blind.warning(
        str(source),
        some="there is nothing to filter in them (the output keeps them, empty)",
        every="there is nothing to filter, and the output holds no point",
    )
    pkept = sum(s["points_kept"] for s in scans)
    return {
        "input": str(source),
        "output": str(out),
        "format": fmt,
        "cloud_topic": topic,
        "sor": params.to_dict(),
        "backend": resolve_backend(params),
        "workers": workers,
        "points_in": pin,
        "points_kept": pkept,
        "kept_fraction": round(pkept / pin, 6) if pin else 0.0,
        "ms_per_scan": round(float(np.mean([s["ms"] for s in scans])), 3) if scans else 0.0,
        "empty_scans": blind.blind,
        "warnings": [warning] if warning else [],
        "scans": scans,
    }


def _save_filtered_npz(
    path: Path, arrays: dict[str, list[Any]], frame: str, params: SorParams
) -> None:
    kept = arrays["kept"]
    removed = arrays["removed"]
    with path.open("wb") as f:
        np.savez_compressed(
            f,
            stamp_ns=np.asarray(arrays["stamps"], dtype=np.int64),
            points=np.concatenate(kept) if kept else np.empty((0, 3), np.float32),
            offsets=np.concatenate([[0], np.cumsum([len(k) for k in kept])]).astype(np.int64),
            removed=np.concatenate(removed) if removed else np.empty((0, 3), np.float32),
            removed_offsets=np.concatenate([[0], np.cumsum([len(r) for r in removed])]).astype(
                np.int64
            ),
            frame_id=np.asarray(frame),
            sor=np.asarray(json.dumps(params.to_dict())),
        )


# -- features ----------------------------------------------------------------------------------


def features_sidecar(out: Path) -> Path | None:
    """Where the metadata of a features CSV goes: ``X.csv.json`` beside ``X.csv`` (None for
    an ``.npz``, which holds its metadata itself)."""
    return out.with_name(out.name + ".json") if out.suffix == ".csv" else None


def bag_features(
    bag: Source,
    params: FeatureParams,
    sor: SorParams | None,
    out: Path,
    *,
    cloud_topic: str | None = None,
    pose_topic: str | None = None,
    poses_mode: str = "recorded",
    progress: Progress = _no_progress,
) -> dict[str, Any]:
    """The body-frame feature stream (SPEC §3) of every cloud, to ``out`` (.csv or .npz).

    One row per scan: ``stamp_ns``, ``d0 … d{N·K−1}`` in SPEC order, and the robot's position
    (x, y, z) and orientation (qx, qy, qz, qw) in the world frame where the bag has poses
    (empty / NaN otherwise). Points are SOR-filtered first unless ``sor`` is None.

    A ``.csv`` is a plain CSV (one header line, one line a scan: what ``pandas.read_csv`` and
    every spreadsheet read); its metadata — source, frames, pose source, feature and SOR
    settings, columns — goes to the sidecar ``X.csv.json`` (``features_sidecar``). An ``.npz``
    holds the same metadata as its ``meta`` entry.

    Returns:
        A summary: scans, body frame (and why), world frame, pose source, outputs.
    """
    if out.suffix not in (".csv", ".npz"):
        raise BagError(f"-o {out}: the features go to a .csv or a .npz file")
    sidecar = features_sidecar(out)
    check_distinct({"input": bag.path}, {"output": out, "its metadata": sidecar})
    topic = bag.cloud_topic(cloud_topic)
    total = bag.cloud_count(topic)
    stamps: list[int] = []
    rows: list[np.ndarray] = []
    blind = BlindScans()
    mount = None
    odo = None
    frame = ""
    for cloud in bag.clouds(topic, keep_fields=False):
        blind.add(cloud)
        if mount is None:
            frame = cloud.frame_id
            mount = bag.sensor_poses(frame, [], pose_topic)
            odo = wants_odometry(bag, poses_mode, frame, pose_topic)
        if odo is not None:
            odo.add(cloud.points)  # raw points: the odometry has its own outlier handling
        pts = cloud.points
        if sor is not None:
            pts = pts[statistical_outlier_removal(pts, sor).keep]
        body = transform_points(mount.T_body_sensor, pts) if mount.body_frame != frame else pts
        rows.append(pointcloud_features(body, params))
        stamps.append(cloud.stamp_ns)
        progress(len(stamps), total)
    if mount is None:
        raise BagError(f"{bag.path}: topic {topic} has no messages")
    warning = blind.warning(
        str(bag.path),
        some=f"their rows see nothing (every distance {params.max_range_m:g} m, --max-range)",
        every=f"the feature stream sees nothing (every distance {params.max_range_m:g} m, "
        "--max-range)",
    )
    poses = resolve_poses(bag, poses_mode, frame, stamps, pose_topic, odo)
    why = (
        f"robot base frame {poses.body_frame!r} (tf gives the sensor's mounting)"
        if poses.body_frame != frame
        else f"sensor frame {frame!r} (tf gives no mounting)"
    )
    feats = np.stack(rows).astype(np.float32) if rows else np.empty((0, params.size), np.float32)
    st = np.asarray(stamps, dtype=np.int64)
    meta = {
        "source": str(bag.path),
        "cloud_topic": topic,
        "body_frame": poses.body_frame,
        "body_frame_is": "base" if poses.body_frame != frame else "sensor",
        "world_frame": poses.world_frame,
        "pose_source": poses.source,
        "features": params.to_dict(),
        "sor": sor.to_dict() if sor is not None else None,
    }
    if sidecar is None:
        with atomic_path(out) as tmp, tmp.open("wb") as f:
            np.savez(
                f,
                stamp_ns=st,
                features=feats,
                position=poses.positions,
                orientation=poses.quaternions,
                pose_valid=poses.valid,
                body_frame=np.asarray(poses.body_frame),
                meta=np.asarray(json.dumps(meta)),
            )
    else:
        columns = _feature_columns(params.size)
        side = {
            **meta,
            "body_frame_note": why,
            "scans": len(stamps),
            "empty_scans": blind.blind,
            "poses_found": int(poses.valid.sum()),
            "columns": columns,
        }
        # The CSV and its metadata as one set: never a new CSV beside an old sidecar.
        with output_set([out, sidecar]) as (tmp, tmp_side):
            _write_features_csv(
                tmp, columns, st, feats, poses.positions, poses.quaternions, poses.valid
            )
            tmp_side.write_text(json.dumps(side, indent=2) + "\n", encoding="utf-8")
    return {
        **meta,
        "output": str(out),
        "metadata": str(sidecar) if sidecar is not None else None,
        "scans": len(stamps),
        "empty_scans": blind.blind,
        "body_frame_note": why,
        "poses_found": int(poses.valid.sum()),
        "warnings": [warning] if warning else [],
    }


def _feature_columns(size: int) -> list[str]:
    return ["stamp_ns", *[f"d{i}" for i in range(size)], "x", "y", "z", "qx", "qy", "qz", "qw"]


def _write_features_csv(
    path: Path,
    columns: list[str],
    stamps: np.ndarray,
    feats: np.ndarray,
    pos: np.ndarray,
    quat: np.ndarray,
    valid: np.ndarray,
) -> None:
    with path.open("w", encoding="utf-8") as f:
        f.write(",".join(columns) + "\n")
        for i in range(len(stamps)):
            d = ",".join(f"{v:.6g}" for v in feats[i])
            p = ",".join(f"{v:.6f}" for v in (*pos[i], *quat[i])) if valid[i] else ",,,,,,"
            f.write(f"{int(stamps[i])},{d},{p}\n")


__all__ = [
    "INFO_TOPIC",
    "bag_features",
    "features_sidecar",
    "filter_bag",
    "inspect_bag",
    "inspect_source",
    "resolve_poses",
    "write_poses",
]
