"""PointCloud2 decoding: layouts, padding, byte order, organised clouds, invalid points."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from rmfcli.errors import BagError
from rmfcli.pointcloud2 import (
    FLOAT32,
    FLOAT64,
    UINT8,
    UINT16,
    CloudLayout,
    PointField,
    decode,
    encode,
    select_records,
)


def test_hand_packed_big_endian_record_with_padding() -> None:
    # x y z float32 BE at 4/8/12 (0..3 padding), ring uint16 BE at 16, 4 bytes padding at the end.
    fields = (
        PointField("x", 4, FLOAT32),
        PointField("y", 8, FLOAT32),
        PointField("z", 12, FLOAT32),
        PointField("ring", 16, UINT16),
    )
    rec1 = b"\xff" * 4 + struct.pack(">fffH", 1.5, -2.0, 3.25, 7) + b"\0" * 4
    rec2 = b"\0" * 4 + struct.pack(">fffH", 0.0, 0.0, 0.0, 9) + b"\0" * 4  # no return
    layout = CloudLayout(fields, 1, 2, 22, 44, True)
    dec = decode(layout, rec1 + rec2)
    np.testing.assert_array_equal(dec.points, [[1.5, -2.0, 3.25]])
    assert dec.fields["ring"].tolist() == [7]
    assert dec.fields["ring"].dtype == np.dtype("=u2")
    assert dec.record_index.tolist() == [0] and dec.total == 2


@pytest.mark.parametrize("bigendian", [False, True])
@pytest.mark.parametrize("point_step", [None, 40])
def test_encode_decode_round_trip(bigendian: bool, point_step: int | None) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(100, 3)).astype(np.float32)
    inten = rng.uniform(0, 255, 100).astype(np.float32)
    ring = rng.integers(0, 16, 100).astype(np.uint16)
    t = rng.uniform(0, 0.1, 100)  # float64
    normal = rng.normal(size=(100, 3)).astype(np.float32)  # a count-3 field
    layout, data = encode(
        pts,
        {"intensity": inten, "ring": ring, "time": t, "normal": normal},
        point_step=point_step,
        bigendian=bigendian,
    )
    assert layout.is_bigendian is bigendian
    assert [f.datatype for f in layout.fields][3:] == [FLOAT32, UINT16, FLOAT64, FLOAT32]
    dec = decode(layout, data)
    np.testing.assert_array_equal(dec.points, pts)
    np.testing.assert_array_equal(dec.fields["intensity"], inten)
    np.testing.assert_array_equal(dec.fields["ring"], ring)
    np.testing.assert_array_equal(dec.fields["time"], t)
    np.testing.assert_array_equal(dec.fields["normal"], normal)


def test_organised_cloud_with_row_padding_drops_nan_and_zero() -> None:
    h, w = 4, 5
    pts = np.arange(h * w * 3, dtype=np.float32).reshape(-1, 3) + 1.0
    pts[3] = 0.0
    pts[7] = (np.nan, 1.0, 1.0)
    pts[11] = (1.0, np.inf, 1.0)
    layout, data = encode(pts, {"v": np.arange(h * w, dtype=np.uint8)}, height=h)
    # Pad every row with 3 junk bytes: row_step > width × point_step.
    step = layout.point_step
    rows = [data[r * w * step : (r + 1) * w * step] + b"\xab\xcd\xef" for r in range(h)]
    padded = layout._replace(row_step=w * step + 3)
    dec = decode(padded, b"".join(rows))
    keep = [i for i in range(h * w) if i not in (3, 7, 11)]
    np.testing.assert_array_equal(dec.points, pts[keep])
    assert dec.fields["v"].tolist() == keep
    assert dec.record_index.tolist() == keep
    # Selecting records re-emits them unchanged as an unorganised cloud.
    lay2, data2 = select_records(padded, b"".join(rows), dec.record_index[:4])
    assert (lay2.height, lay2.width, lay2.row_step) == (1, 4, 4 * step)
    np.testing.assert_array_equal(decode(lay2, data2).points, pts[keep[:4]])


def test_missing_xyz_truncated_and_misfit_fields_are_errors() -> None:
    layout = CloudLayout(
        (PointField("x", 0, FLOAT32), PointField("intensity", 4, FLOAT32)), 1, 1, 8, 8
    )
    with pytest.raises(BagError, match=r"no y/z field \(it has: x, intensity\)"):
        decode(layout, b"\0" * 8)
    good, data = encode(np.ones((10, 3), np.float32))
    with pytest.raises(BagError, match="truncated"):
        decode(good, data[:-1])
    bad = good._replace(fields=(*good.fields, PointField("i", 12, UINT8)))
    with pytest.raises(BagError, match="does not fit"):
        decode(bad, data)
    weird = good._replace(fields=(*good.fields[:2], PointField("z", 8, 42)))
    with pytest.raises(BagError, match="unknown datatype 42"):
        decode(weird, data)


def test_empty_cloud() -> None:
    layout, data = encode(np.empty((0, 3), np.float32))
    dec = decode(layout, data)
    assert dec.points.shape == (0, 3) and dec.total == 0
    # x not at offset 0 (a leading intensity field): the strided fast path must not run.
    shifted = CloudLayout(
        fields=(
            PointField("intensity", 0, FLOAT32),
            PointField("x", 4, FLOAT32),
            PointField("y", 8, FLOAT32),
            PointField("z", 12, FLOAT32),
        ),
        point_step=16,
        width=0,
        height=1,
        row_step=0,
        is_bigendian=False,
    )
    assert decode(shifted, b"").points.shape == (0, 3)


def test_extra_fields_named_like_parts_of_xyz_keep_their_dtype() -> None:
    pts = np.ones((3, 3), np.float32)
    layout, data = encode(pts, {"xy": np.arange(3, dtype=np.uint16)}, order=("xy",))
    xy = next(f for f in layout.fields if f.name == "xy")
    assert xy.datatype == UINT16
    np.testing.assert_array_equal(decode(layout, data, keep_fields=True).fields["xy"], [0, 1, 2])
