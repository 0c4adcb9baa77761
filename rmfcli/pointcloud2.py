"""sensor_msgs/PointCloud2 payloads to and from numpy, with no ROS and no I/O.

A PointCloud2 is a ``height × width`` grid of fixed-size point records (``point_step`` bytes,
rows ``row_step`` bytes apart) whose named fields sit at given offsets. This module reads any
such layout — padding inside ``point_step`` or at the end of a row, either endianness,
organised (``height > 1``) clouds — and drops the points that are not returns: NaN or
infinite coordinates and the (0, 0, 0) "no return" markers of organised clouds.

It knows nothing of message classes: ``rmfcli.bags`` turns a message into a ``CloudLayout``
and its ``data`` bytes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.errors import BagError

# sensor_msgs/PointField datatype constants.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPES: dict[int, str] = {
    INT8: "i1",
    UINT8: "u1",
    INT16: "i2",
    UINT16: "u2",
    INT32: "i4",
    UINT32: "u4",
    FLOAT32: "f4",
    FLOAT64: "f8",
}
_DATATYPE_OF_KIND = {np.dtype(v).str[1:]: k for k, v in DATATYPES.items()}


@dataclass(frozen=True)
class PointField:
    """One field of a point record, as sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int = 1


class CloudLayout(NamedTuple):
    """Everything of a PointCloud2 but its data."""

    fields: tuple[PointField, ...]
    height: int
    width: int
    point_step: int
    row_step: int
    is_bigendian: bool = False


class DecodedCloud(NamedTuple):
    """The valid points of a cloud.

    Attributes:
        points: (N, 3) float32, metres, in the cloud's frame.
        fields: every other field, each (N,) or (N, count), its own dtype in native byte order.
        record_index: (N,) int64, each point's record index in the full cloud (row-major), so
            that the original records can be re-emitted (``select_records``).
        total: number of records in the cloud, valid or not.
    """

    points: npt.NDArray[np.float32]
    fields: dict[str, npt.NDArray[Any]]
    record_index: npt.NDArray[np.int64]
    total: int


def _record_dtype(layout: CloudLayout) -> np.dtype[Any]:
    order = ">" if layout.is_bigendian else "<"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    for f in layout.fields:
        if f.datatype not in DATATYPES:
            raise BagError(
                f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype} "
                "(PointField knows 1…8)"
            )
        # Empty or repeated names are padding in some drivers (PCL writes "_"): skip them.
        if not f.name or f.name in names or f.count < 1:
            continue
        base = np.dtype(order + DATATYPES[f.datatype])
        size = base.itemsize * f.count
        if f.offset < 0 or f.offset + size > layout.point_step:
            raise BagError(
                f"PointCloud2 field {f.name!r} (offset {f.offset}, {size} bytes) does not fit "
                f"in point_step {layout.point_step}"
            )
        names.append(f.name)
        formats.append(base if f.count == 1 else (base, (f.count,)))
        offsets.append(f.offset)
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": layout.point_step}
    )


def _records(
    layout: CloudLayout, data: bytes | memoryview | npt.NDArray[np.uint8]
) -> npt.NDArray[Any]:
    """(height·width,) structured view (or copy, where rows are padded) of the records."""
    dtype = _record_dtype(layout)
    h, w, step, row = layout.height, layout.width, layout.point_step, layout.row_step
    buf = np.frombuffer(data, dtype=np.uint8)
    if h * w == 0:
        return np.empty(0, dtype=dtype)
    if row < w * step:
        raise BagError(
            f"PointCloud2 row_step {row} is shorter than width × point_step = {w * step}"
        )
    need = (h - 1) * row + w * step
    if buf.size < need:
        raise BagError(
            f"PointCloud2 data is truncated: {buf.size} bytes for {h} × {w} points of "
            f"{step} bytes (row_step {row}) needs {need}"
        )
    if row == w * step or h == 1:
        return buf[: h * w * step].view(dtype) if h * w * step else np.empty(0, dtype)
    rows = np.lib.stride_tricks.as_strided(buf, shape=(h, w * step), strides=(row, 1))
    return np.ascontiguousarray(rows).reshape(-1).view(dtype)


def decode(
    layout: CloudLayout,
    data: bytes | memoryview | npt.NDArray[np.uint8],
    *,
    keep_fields: bool = True,
) -> DecodedCloud:
    """Decode a PointCloud2 payload and drop the points that are not returns.

    Args:
        layout: fields, size and byte order of the cloud.
        data: its ``data`` bytes.
        keep_fields: also return the fields other than x, y, z.

    Returns:
        The valid points (finite and not all zero), see ``DecodedCloud``.

    Raises:
        BagError: a field missing from x, y, z or with a count other than 1, a field that
            does not fit, truncated data.
    """
    # The first field of a name counts (as in _record_dtype, which skips repeated names).
    off: dict[str, PointField] = {}
    for f in layout.fields:
        off.setdefault(f.name, f)
    missing = [c for c in "xyz" if c not in off]
    if missing:
        raise BagError(
            f"PointCloud2 has no {'/'.join(missing)} field (it has: "
            f"{', '.join(f.name for f in layout.fields) or 'none'}); "
            "it is not a point cloud in metres"
        )
    for c in "xyz":
        if off[c].count != 1:
            raise BagError(
                f"PointCloud2 field {c!r} has count {off[c].count}; x, y and z must each hold "
                "one number (count 1)"
            )
    rec = _records(layout, data)
    total = rec.shape[0]
    x, y, z = rec["x"], rec["y"], rec["z"]
    fx, fy, fz = off["x"], off["y"], off["z"]
    if (
        total > 0  # numpy refuses a strided view into an empty buffer at a non-zero offset
        and fx.datatype == fy.datatype == fz.datatype == FLOAT32
        and fy.offset == fx.offset + 4
        and fz.offset == fx.offset + 8
        and not layout.is_bigendian
        and rec.flags.c_contiguous
    ):
        # Fast path (nearly every driver): one strided copy of the three floats.
        xyz = np.ndarray(
            (total, 3),
            dtype="<f4",
            buffer=rec.view(np.uint8).reshape(-1),
            offset=fx.offset,
            strides=(layout.point_step, 4),
        ).copy()
    else:
        xyz = np.empty((total, 3), dtype=np.float32)
        # float64 coordinates beyond float32's range become inf, which drops them below as
        # not returns: nothing to warn about.
        with np.errstate(over="ignore", invalid="ignore"):
            xyz[:, 0] = x
            xyz[:, 1] = y
            xyz[:, 2] = z
    # One pass: ‖p‖² is finite only when every coordinate is, and 0 only at the origin (and
    # below 1e-19 m, where float32 squares underflow: no sensor reports such points).
    r2 = np.einsum("ij,ij->i", xyz, xyz)
    valid = np.isfinite(r2) & (r2 > 0)
    index = np.flatnonzero(valid).astype(np.int64)
    all_valid = index.size == total
    points = xyz if all_valid else xyz[index]
    fields: dict[str, npt.NDArray[Any]] = {}
    if keep_fields:
        for name in rec.dtype.names or ():
            if name in ("x", "y", "z"):
                continue
            col = rec[name]
            col = col if all_valid else col[index]
            fields[name] = col.astype(col.dtype.newbyteorder("="), copy=True)
    return DecodedCloud(points, fields, index, total)


def select_records(
    layout: CloudLayout,
    data: bytes | memoryview | npt.NDArray[np.uint8],
    index: npt.NDArray[np.integer],
) -> tuple[CloudLayout, bytes]:
    """The records ``index`` of a cloud, unchanged, as a new unorganised cloud.

    The result has ``height`` 1 and ``width`` len(index), the same fields, ``point_step`` and
    byte order, and no row padding.
    """
    step = layout.point_step
    raw = np.dtype((np.void, step))
    rec = (
        _records(layout._replace(fields=()), data).view(raw)
        if layout.height * layout.width
        else (np.empty(0, dtype=raw))
    )
    out = rec[np.asarray(index, dtype=np.int64)]
    n = int(out.shape[0])
    return layout._replace(height=1, width=n, row_step=n * step), out.tobytes()


def encode(
    points: npt.NDArray[np.floating[Any]],
    fields: Mapping[str, npt.NDArray[Any]] | None = None,
    *,
    order: Sequence[str] | None = None,
    point_step: int | None = None,
    height: int = 1,
    bigendian: bool = False,
) -> tuple[CloudLayout, bytes]:
    """Pack points (and per-point fields) into a PointCloud2 payload.

    Args:
        points: (N, 3) x, y, z, written as float32.
        fields: extra (N,) or (N, count) arrays, each written in its own dtype (which must be
            one PointField knows: int8…uint32, float32, float64).
        order: field order after x, y, z; defaults to the mapping's order.
        point_step: record size, at least the packed size (the rest is padding).
        height: rows of an organised cloud; N must be a multiple of it.
        bigendian: byte order of the payload.

    Returns:
        The layout and the data bytes.
    """
    pts = np.asarray(points)
    extra = dict(fields or {})
    names = list(order) if order is not None else list(extra)
    byteorder = ">" if bigendian else "<"
    spec: list[PointField] = []
    offset = 0
    dtypes: list[tuple[str, np.dtype[Any], int]] = []
    for name, arr in [("x", pts[:, 0]), ("y", pts[:, 1]), ("z", pts[:, 2])] + [
        (n, np.asarray(extra[n])) for n in names
    ]:
        base = np.dtype(np.float32) if name in ("x", "y", "z") else np.asarray(arr).dtype
        kind = base.str[1:]
        if kind not in _DATATYPE_OF_KIND:
            raise ValueError(f"field {name!r}: dtype {base} has no PointField datatype")
        count = 1 if np.ndim(arr) == 1 else int(np.shape(arr)[1])
        spec.append(PointField(name, offset, _DATATYPE_OF_KIND[kind], count))
        dtypes.append((name, np.dtype(byteorder + kind), count))
        offset += base.itemsize * count
    step = offset if point_step is None else int(point_step)
    if step < offset:
        raise ValueError(f"point_step {step} is smaller than the packed record ({offset} bytes)")
    n = len(pts)
    if height < 1 or n % height:
        raise ValueError(f"{n} points do not make {height} rows")
    layout = CloudLayout(tuple(spec), height, n // height, step, (n // height) * step, bigendian)
    rec = np.zeros(n, dtype=_record_dtype(layout))
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    for name in names:
        rec[name] = extra[name]
    return layout, rec.tobytes()
