"""The pipelines behind ``rmfcli inspect``, ``filter`` and ``features``: one function each.

They take an open ``Bag`` and explicit settings, write their outputs atomically (a temporary
sibling renamed when complete) and return a summary dict; the CLI only parses and prints.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rmfcli.bags.reader import INFO_TOPIC, Bag
from rmfcli.bags.recording import FilterRecorder, NullFilterRecorder
from rmfcli.bags.records import PATH_TYPES, POINTCLOUD2, POSE_TYPES, TFMESSAGE
from rmfcli.bags.writer import BagCopy, check_output_name
from rmfcli.errors import BagError
from rmfcli.features import FeatureParams, pointcloud_features
from rmfcli.filtering import SorParams, resolve_backend, statistical_outlier_removal
from rmfcli.geometry import transform_points
from rmfcli.outputs import atomic_path, check_distinct
from rmfcli.pointcloud2 import DATATYPES, decode, select_records

Progress = Callable[[int, int], None]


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


# -- filter ------------------------------------------------------------------------------------


def filter_bag(
    bag: Bag,
    params: SorParams,
    out: Path,
    *,
    cloud_topic: str | None = None,
    record: Path | None = None,
    progress: Progress = _no_progress,
) -> dict[str, Any]:
    """SOR on every cloud of ``bag``; write the result to ``out`` (same format, or ``.npz``).

    In a bag output every other topic is copied unchanged and each filtered cloud keeps its
    header and fields, becoming unorganised (height 1) with only the kept records.

    Returns:
        ``{"input", "output", "cloud_topic", "sor", "backend", "points_in", "points_kept",
        "ms_per_scan", "scans": [{"stamp_ns", "points_in", "points_kept", "ms", "filtered"}]}``;
        points are valid points only.
    """
    check_distinct({"input": bag.path}, {"output": out, "recording": record})
    topic = bag.cloud_topic(cloud_topic)
    check_output_name(bag, out)
    total = bag.topics[topic].count
    scans: list[dict[str, Any]] = []
    npz = out.suffix == ".npz"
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
        for raw in bag.raw_messages(None if not npz else [topic]):
            if raw.topic != topic:
                if copy is not None:
                    copy.write(raw)
                continue
            cloud, msg = bag.decode_cloud(raw, keep_fields=False)
            frame = cloud.frame_id
            t0 = time.perf_counter()
            res = statistical_outlier_removal(cloud.points, params)
            ms = (time.perf_counter() - t0) * 1e3
            scans.append(
                {
                    "stamp_ns": cloud.stamp_ns,
                    "points_in": res.valid,
                    "points_kept": res.kept,
                    "ms": round(ms, 3),
                    "filtered": res.filtered,
                }
            )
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
    pin = sum(s["points_in"] for s in scans)
    pkept = sum(s["points_kept"] for s in scans)
    return {
        "input": str(bag.path),
        "output": str(out),
        "format": "npz" if npz else bag.format,
        "cloud_topic": topic,
        "sor": params.to_dict(),
        "backend": resolve_backend(params),
        "points_in": pin,
        "points_kept": pkept,
        "kept_fraction": round(pkept / pin, 6) if pin else 0.0,
        "ms_per_scan": round(float(np.mean([s["ms"] for s in scans])), 3) if scans else 0.0,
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
    bag: Bag,
    params: FeatureParams,
    sor: SorParams | None,
    out: Path,
    *,
    cloud_topic: str | None = None,
    pose_topic: str | None = None,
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
    total = bag.topics[topic].count
    stamps: list[int] = []
    rows: list[np.ndarray] = []
    mount = None
    frame = ""
    for cloud in bag.clouds(topic, keep_fields=False):
        if mount is None:
            frame = cloud.frame_id
            mount = bag.sensor_poses(frame, [], pose_topic)
        pts = cloud.points
        if sor is not None:
            pts = pts[statistical_outlier_removal(pts, sor).keep]
        body = transform_points(mount.T_body_sensor, pts) if mount.body_frame != frame else pts
        rows.append(pointcloud_features(body, params))
        stamps.append(cloud.stamp_ns)
        progress(len(stamps), total)
    if mount is None:
        raise BagError(f"{bag.path}: topic {topic} has no messages")
    poses = bag.sensor_poses(frame, stamps, pose_topic)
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
            "poses_found": int(poses.valid.sum()),
            "columns": columns,
        }
        with atomic_path(out) as tmp, atomic_path(sidecar) as tmp_side:
            _write_features_csv(
                tmp, columns, st, feats, poses.positions, poses.quaternions, poses.valid
            )
            tmp_side.write_text(json.dumps(side, indent=2) + "\n", encoding="utf-8")
    return {
        **meta,
        "output": str(out),
        "metadata": str(sidecar) if sidecar is not None else None,
        "scans": len(stamps),
        "body_frame_note": why,
        "poses_found": int(poses.valid.sum()),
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


__all__ = ["INFO_TOPIC", "bag_features", "features_sidecar", "filter_bag", "inspect_bag"]
