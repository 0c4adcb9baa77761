"""Property-based fuzzing of the readers of outside input (hypothesis): the PointCloud2 decoder,
the waypoint-file reader and the policy-metadata check. Every input either works or raises an
``RmfError`` subclass — never another exception — within the per-example deadline.

The budget keeps the whole file within about 30 s on the 2-core CI machine and draws the same
inputs each run; ``RMFCLI_FUZZ_EXAMPLES=20000`` searches longer with fresh ones (hypothesis
prints the failing input and how to reproduce it).
"""

from __future__ import annotations

import json
import math
import os
import string
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rmfcli.errors import ConfigError, PolicyError, RmfError
from rmfcli.features import FeatureParams
from rmfcli.pointcloud2 import CloudLayout, DecodedCloud, PointField, decode, encode
from rmfcli.replay import read_waypoint_file
from rmfcli.rl.policy_file import check_metadata, policy_metadata

# RMFCLI_FUZZ_EXAMPLES=20000 searches longer, with fresh random inputs each run.
_EXAMPLES = int(os.environ.get("RMFCLI_FUZZ_EXAMPLES", "800"))
BUDGET = settings(
    max_examples=_EXAMPLES,
    # Generous against a loaded machine; what it catches is a hang or a blow-up, not a slow run.
    deadline=timedelta(seconds=2),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    # The CI budget sees the same inputs each run, so a failure reproduces.
    derandomize="RMFCLI_FUZZ_EXAMPLES" not in os.environ,
    database=None,
)

# -- PointCloud2 --------------------------------------------------------------------------------

NAMES = st.sampled_from(["x", "y", "z", "intensity", "ring", "", "_", "xy", "t"])
SMALL = st.integers(min_value=0, max_value=48)
FIELDS = st.builds(
    PointField,
    name=NAMES,
    offset=st.one_of(SMALL, st.integers(min_value=-4, max_value=2**32)),
    datatype=st.integers(min_value=0, max_value=10),
    count=st.integers(min_value=0, max_value=3),
)


@st.composite
def clouds(draw: st.DrawFn) -> tuple[CloudLayout, bytes]:
    """Layouts from well-formed (encode's) to hostile, with data of any length."""
    if draw(st.booleans()):
        n = draw(st.integers(min_value=0, max_value=12))
        pts = draw(
            st.lists(
                st.floats(width=32, allow_nan=True, allow_infinity=True),
                min_size=3 * n,
                max_size=3 * n,
            )
        )
        layout, data = encode(
            np.asarray(pts, dtype=np.float32).reshape(n, 3),
            {"ring": np.arange(n, dtype=np.uint16)},
            point_step=draw(st.sampled_from([None, 16, 20, 32])),
            bigendian=draw(st.booleans()),
        )
        # Then break one thing, or not.
        fields = list(layout.fields)
        match draw(st.integers(min_value=0, max_value=5)):
            case 1:
                i = draw(st.integers(min_value=0, max_value=len(fields) - 1))
                fields[i] = draw(FIELDS)
            case 2:
                fields.append(draw(FIELDS))
            case 3:
                layout = layout._replace(row_step=draw(SMALL), width=draw(SMALL))
            case 4:
                data = data[: draw(st.integers(min_value=0, max_value=len(data)))]
            case 5:
                layout = layout._replace(height=draw(st.integers(min_value=0, max_value=4)))
        return layout._replace(fields=tuple(fields)), data
    xyz = [
        PointField(
            name,
            draw(SMALL),
            draw(st.sampled_from([7, 7, 8, 1, 0, 11])),
            draw(st.sampled_from([1, 1, 1, 0, 2])),
        )
        for name in "xyz"
        if draw(st.integers(min_value=0, max_value=9)) > 0  # mostly there
    ]
    fields = draw(st.permutations(xyz + draw(st.lists(FIELDS, max_size=3))))
    height = draw(st.integers(min_value=0, max_value=4))
    width = draw(st.integers(min_value=0, max_value=8))
    step = draw(SMALL)
    # Mostly a consistent row_step and just enough data, so that decoding gets past the size
    # checks; sometimes anything.
    row = draw(
        st.one_of(
            st.just(width * step),
            st.integers(min_value=0, max_value=8).map(lambda pad: width * step + pad),
            st.integers(min_value=0, max_value=400),
        )
    )
    need = max(0, (height - 1) * row + width * step)
    size = draw(
        st.one_of(
            st.just(need),
            st.integers(min_value=-3, max_value=3).map(lambda d: max(0, need + d)),
            st.integers(min_value=0, max_value=600),
        )
    )
    layout = CloudLayout(tuple(fields), height, width, step, row, draw(st.booleans()))
    return layout, draw(st.binary(min_size=size, max_size=size))


# Found by this test: a coordinate field with count 0 was dropped from the record dtype, so
# the decoder's lookup of it raised numpy's ValueError.
EMPTY_X_COUNT_0 = CloudLayout(
    (PointField("x", 0, 7, 0), PointField("y", 4, 7, 1), PointField("z", 8, 7, 1)), 1, 0, 12, 0
)


@BUDGET
@given(clouds(), st.booleans())
@example((EMPTY_X_COUNT_0, b""), False)
@example((EMPTY_X_COUNT_0._replace(width=1, row_step=12), bytes(12)), True)
def test_pointcloud2_decode_works_or_raises_the_projects_error(
    cloud: tuple[CloudLayout, bytes], keep_fields: bool
) -> None:
    layout, data = cloud
    try:
        out = decode(layout, data, keep_fields=keep_fields)
    except RmfError:
        return
    assert isinstance(out, DecodedCloud)
    assert out.points.dtype == np.float32 and out.points.shape == (len(out.record_index), 3)
    assert np.isfinite(out.points).all() and out.total == layout.height * layout.width
    assert (out.record_index >= 0).all() and (out.record_index < max(out.total, 1)).all()


def test_a_coordinate_field_with_count_0_is_the_projects_error() -> None:
    layout, data = encode(np.ones((2, 3), np.float32))
    for i in range(3):
        fields = list(layout.fields)
        fields[i] = fields[i].__class__(fields[i].name, fields[i].offset, fields[i].datatype, 0)
        with pytest.raises(RmfError, match="count 0"):
            decode(layout._replace(fields=tuple(fields)), data)


# -- waypoint files -----------------------------------------------------------------------------

NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**400), max_value=10**400).map(str),
    st.sampled_from(["1e309", "-0", "nan", "inf", "1_0", "٣", "0x10", "1e", ".", "+", "--1"]),
)
LINE = st.lists(
    st.one_of(NUMBER_TEXT, st.text(string.printable + "\t\u00a0\u2028é#,", max_size=12)),
    max_size=5,
).flatmap(lambda parts: st.sampled_from([" ", ",", ", ", "\t"]).map(lambda sep: sep.join(parts)))


@BUDGET
@given(
    lines=st.lists(LINE, max_size=12),
    newline=st.sampled_from(["\n", "\r\n", "\r"]),
    garbage=st.booleans(),
)
def test_waypoint_file_reader_works_or_raises_the_projects_error(
    tmp_path_factory: pytest.TempPathFactory, lines: list[str], newline: str, garbage: bool
) -> None:
    path = tmp_path_factory.mktemp("wp") / "w.txt"
    text = newline.join(lines)
    if garbage:
        path.write_bytes(text.encode("utf-8", "surrogatepass") + b"\xff\xfe\x00 1 2 3")
    else:
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        wps = read_waypoint_file(path)
    except RmfError as err:
        assert isinstance(err, ConfigError) and "\n" not in str(err)
        return
    assert wps.ndim == 2 and wps.shape[1] == 3 and len(wps) >= 1
    assert np.isfinite(wps).all()


# -- policy metadata ----------------------------------------------------------------------------

JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4)
    ),
    max_leaves=12,
)


def _good() -> dict[str, Any]:
    return policy_metadata(
        task="oa",
        features=FeatureParams(),
        lidar_profile="os1-64",
        decision_hz=10,
        action_scale_mps2=1.0,
        observation_size=30,
        preset="default",
        stage=1,
        steps=0,
        seed=0,
    )


@st.composite
def metadata(draw: st.DrawFn) -> Any:
    """The real metadata with some keys (top-level or feature) dropped or replaced, or anything."""
    if draw(st.integers(min_value=0, max_value=4)) == 0:
        return draw(JSON)
    meta = _good()
    feats = dict(meta["features"])
    for target in (meta, feats):
        for key in draw(st.lists(st.sampled_from([*sorted(target), "colour"]), max_size=3)):
            if draw(st.booleans()):
                target.pop(key, None)
            else:
                target[key] = draw(JSON | st.floats() | st.integers())
    if draw(st.booleans()):
        meta["features"] = feats
    if draw(st.booleans()):  # what a file gives: through JSON (NaN survives it in Python)
        meta = json.loads(json.dumps(meta))
    return meta


@BUDGET
@given(metadata())
def test_policy_metadata_check_works_or_raises_policy_error(meta: Any) -> None:
    try:
        features = check_metadata(meta, "p.pt")
    except RmfError as err:
        assert isinstance(err, PolicyError) and "\n" not in str(err) and len(str(err)) < 400
        return
    assert isinstance(features, FeatureParams)
    assert meta["observation_size"] == 6 + (features.size if meta["task"] == "oa" else 1)
    assert math.isfinite(float(meta["action_scale_mps2"]))


def test_the_real_metadata_passes_and_a_path_is_no_metadata(tmp_path: Path) -> None:
    assert check_metadata(_good()) == FeatureParams()
    with pytest.raises(PolicyError, match="not a mapping"):
        check_metadata(str(tmp_path), "p.pt")
