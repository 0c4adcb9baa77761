"""Property-based fuzzing of the readers of outside input (hypothesis): the PointCloud2 decoder,
the waypoint-file reader, the policy-metadata check, the world-file loader, the poses-file
reader, the Ouster metadata's geometry check, the frames-folder reader and ``train --set``.
Every input either works — and what it gives is within the checks' own limits — or raises an
``RmfError`` subclass, never another exception, within the per-example deadline.

The budget keeps the whole file within about 40 s on the 2-core CI machine and draws the same
inputs each run; ``RMFCLI_FUZZ_EXAMPLES=20000`` searches longer with fresh ones (hypothesis
prints the failing input and how to reproduce it).
"""

from __future__ import annotations

import copy
import json
import math
import os
import string
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from policy_fixtures import oa_metadata

from rmfcli.errors import ConfigError, PolicyError, RmfError, WorldError
from rmfcli.features import FeatureParams
from rmfcli.pointcloud2 import CloudLayout, DecodedCloud, PointField, decode, encode
from rmfcli.replay import read_waypoint_file
from rmfcli.rl.policy_file import check_metadata
from rmfcli.sim.world import World
from rmfcli.sim.world_file import MAX_OBSTACLES, parse_world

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
    return oa_metadata(preset="default")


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


# -- world files --------------------------------------------------------------------------------

# What a world file is made of, and what breaks one: YAML syntax, anchors and aliases, hostile
# numbers, the loader's own keys and shape names. Not explicit tags (`!foo`, `!!int x`) nor
# "=" (YAML 1.1's value key, which resolves to a tag SafeLoader cannot construct), and so no
# "!" or "=" in the plain text either: the loader does not turn what they raise into a
# WorldError yet (KNOWN_LOADER_BUGS below); once it does, add "!foo ", "!!int ",
# "!!timestamp ", "!!python/object:os.system " and "=" to the tokens, "!=" back to the text.
YAML_TOKENS = st.sampled_from(
    [
        *("name:", "floor:", "size:", "boxes:", "cylinders:", "pyramids:", "shapes:"),
        *("meshes:", "spawn:", "waypoints:", "center:", "radius:", "height:", "axis:"),
        *("base:", "yaw:", "type:", "position:", "vertices:", "faces:", "rpy:", "scale:"),
        *("file:", "pillar", "t-block", "u-block", "pyramid", "w", "x.ply", "/dev/null"),
        *("- ", "  ", "\n", "\n  - ", ": ", "[", "]", "{", "}", ",", "#", "'", '"', "|", ">"),
        *("&a ", "*a", "<<: *a", "? ", "---"),
        *("...", "%YAML 1.2", "~", "null", "yes", "no", "true", "0x1F", "0o17", "1_000"),
        *("5e-1", "1e9", "1e309", "-1e308", ".inf", "-.inf", ".nan", "nan", "9" * 400, "-0"),
        *("0", "1", "-2", "3.5", "[0, 0, 1.5]", "[1, 0, 1.5]", "[2, 2]", "[[1, 0, 1.5]]"),
        *("\t", "\u00a0", "é", "\x00", "\ufeff"),
    ]
)
YAML_TEXT = st.one_of(
    st.lists(YAML_TOKENS, max_size=40).map("".join),
    st.text(string.printable.replace("!", "").replace("=", ""), max_size=200),
)

HOSTILE_NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    # Within int64: a mesh face index past it is a known loader bug (KNOWN_LOADER_BUGS).
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.sampled_from([0, -1, 1e-300, 1e300, 1e6, 999.9, 1000.1, True, None, "5e-1", "x"]),
)


def _good_world() -> dict[str, Any]:
    return {
        "name": "fuzz",
        "floor": {"size": [12, 12]},
        "boxes": [{"center": [0, 3, 1], "size": [1, 1, 2], "yaw": 30}],
        "cylinders": [{"center": [3, 0, 1], "radius": 0.3, "height": 2, "axis": [0, 0, 1]}],
        "pyramids": [{"center": [-3, 0, 0], "base": 1, "height": 1, "yaw": 0}],
        "shapes": [{"type": "pillar", "position": [-3, 3], "yaw": 45}],
        # A roof of one triangle 6.5 m over the route, wound to face down into the air (a closed
        # mesh would do, but MESH_SIGN_BUG below misjudges points nearest one of its edges).
        "meshes": [
            {
                "vertices": [[-30, -30, 8], [60, -30, 8], [-30, 60, 8]],
                "faces": [[0, 2, 1]],
                "position": [0, 0, 0],
                "rpy": [0, 0, 0],
                "scale": 1,
            }
        ],
        "spawn": [-2, -2, 1.5],
        "waypoints": [[2, -2, 1.5], [2, 2, 1.5]],
    }


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every place in a document: (key or index, …) down to each value."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def near_valid_worlds(draw: st.DrawFn) -> str:
    """A valid world with a few of its values replaced, removed or multiplied, then written as
    YAML in one of several styles — sometimes with a deep nest or an alias spliced in."""
    doc: dict[Any, Any] = _good_world()
    for _ in range(draw(st.integers(min_value=0, max_value=3))):
        paths = _paths(doc)
        deep = [p for p in paths if len(p) > 1]  # mostly inside an item: the loader's depths
        use_deep = bool(deep) and draw(st.integers(min_value=0, max_value=4)) > 0
        path = draw(st.sampled_from(deep if use_deep else paths))
        parent: Any = doc
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        match draw(st.integers(min_value=0, max_value=4)):
            case 0:
                del parent[key]
            case 1:
                parent[key] = draw(HOSTILE_NUMBER)
            case 2:
                parent[key] = draw(JSON)
            case 3:  # many copies of a list item: towards the obstacle limit
                if isinstance(parent, list):  # copies: one object twice is dumped as an alias
                    # Up to the obstacle limit; meshes to 50: each is its own Embree scene for
                    # the clearance check, so 5,000 take seconds (bounded, but past the deadline).
                    most = 50 if "meshes" in path else MAX_OBSTACLES
                    n = draw(st.sampled_from([2, 50, most]))
                    parent.extend(copy.deepcopy(parent[key]) for _ in range(n))
            case 4:
                parent[key] = draw(st.sampled_from([[], {}, "", [[[[[]]]]], "colour", -1]))
    if draw(st.integers(min_value=0, max_value=5)) == 0:
        doc[draw(st.sampled_from(["colour", "spawn", "name", 3]))] = draw(JSON)
    text = yaml.safe_dump(doc, default_flow_style=draw(st.sampled_from([None, True, False])))
    match draw(st.integers(min_value=0, max_value=5)):
        case 1:
            depth = draw(st.sampled_from([5, 19, 21, 200]))
            text += "extra: " + "[" * depth + "]" * depth + "\n"
        case 2:
            text = text.replace("spawn:", "spawn: &p", 1) + "waypoints2: *p\n"
        case 3:
            text = text[: draw(st.integers(min_value=0, max_value=len(text)))]
    return text


def _check_world_or_world_error(text: str) -> None:
    try:
        world = parse_world(text, "w.yaml")
    except RmfError as err:
        assert isinstance(err, WorldError), type(err)
        assert str(err).startswith("w.yaml")
        return
    assert isinstance(world, World)
    assert len(world.waypoints) >= 1 and len(world.obstacles) <= MAX_OBSTACLES
    points = np.vstack([np.asarray(world.spawn), world.waypoint_array()])
    assert np.isfinite(points).all() and (np.abs(points) <= 1000).all()


# The first mesh of a process imports Open3D (1–3 s on a loaded machine): a longer deadline.
WORLD_BUDGET = settings(BUDGET, max_examples=max(1, _EXAMPLES // 2), deadline=15_000)


@WORLD_BUDGET
@given(YAML_TEXT)
@example("name: w\nspawn: [0, 0, 1]\nwaypoints: [[1, 0, 1]]\n")
@example("a: &a [1]\nb: *a\n")
@example("[" * 5000 + "]" * 5000)
@example("name: w\nspawn: [0, 0, 1e309]\nwaypoints: [[1, 0, 1]]\n")
@example("name: w\nspawn: [0, 0, " + "9" * 5000 + "]\nwaypoints: [[1, 0, 1]]\n")
def test_world_loader_on_any_text_gives_a_world_or_a_world_error(text: str) -> None:
    _check_world_or_world_error(text)


@WORLD_BUDGET
@given(near_valid_worlds())
def test_world_loader_on_near_valid_worlds_gives_a_world_or_a_world_error(text: str) -> None:
    _check_world_or_world_error(text)


def test_the_unmutated_fuzz_world_is_valid() -> None:
    world = parse_world(yaml.safe_dump(_good_world()), "w.yaml")
    assert len(world.waypoints) == 2 and len(world.obstacles) >= 5


# Found by the tests above: world_file.py once called PyYAML's constructors unguarded, so an
# unknown tag raised yaml's ConstructorError, a known one with a bad value its ValueError /
# AttributeError, an integer of more than 4,300 digits Python's ValueError, and a mesh face
# index past int64 numpy's OverflowError — tracebacks instead of ``file:line: reason``.
KNOWN_LOADER_BUGS = [
    "9" * 5000,
    "name: w\nspawn: [0, 0, 1]\nwaypoints: [[1, 0, 1]]\nfloor: " + "9" * 5000 + "\n",
    "!!python/object:os.system",
    "!foo x",
    "name: !foo w\nspawn: [0, 0, 1]\nwaypoints: [[1, 0, 1]]\n",
    "name: w\nspawn: [0, 0, !foo 1]\nwaypoints: [[1, 0, 1]]\n",
    "name: w\nspawn: [0, 0, !!timestamp 1]\nwaypoints: [[1, 0, 1]]\n",
    "!!int x",
    "!!timestamp 2001-13-45",
    "name: w\nspawn: [0, 0, 1]\nwaypoints: [[1, 0, 1]]\nshapes: [{type: !!int x, position: [1, 1]}]\n",
    "name: w\nspawn: [0, 0, 1]\nwaypoints: [[1, 0, 1]]\nmeshes: [{file: !!int q}]\n",
    "{!foo k: 1}",
    "=",
    "name: w\nspawn: [0, 0, =]\nwaypoints: [[1, 0, 1]]\n",
    # _index_rows: np.asarray(rows, dtype=np.int64) raises OverflowError past int64.
    "name: w\nspawn: [0, 0, 1]\nwaypoints: [[1, 0, 1]]\nmeshes: [{vertices: [[0, 0, 0], "
    "[1, 0, 0], [0, 1, 0]], faces: [[9223372036854775808, 1, 2]]}]\n",
]


@pytest.mark.parametrize("text", KNOWN_LOADER_BUGS, ids=lambda t: t[:40])
def test_explicit_yaml_tags_and_huge_integers_give_a_world_error(text: str) -> None:
    _check_world_or_world_error(text)


# Found while writing these tests: ``clearance.mesh_distance`` once took the sign from the
# face normal of the nearest triangle; where the nearest point is an edge or a vertex that face
# may turn away from the point, so a point outside a closed, outward-wound mesh counted as
# inside it (here a unit tetrahedron and a spawn 13.5 m away). The sign now comes from the face
# a ray towards the nearest triangle meets first.
MESH_SIGN_BUG = (
    "name: w\nspawn: [10, 10, 1.5]\nwaypoints: [[5, 5, 1.5]]\nmeshes: [{vertices: [[0, 0, 0], "
    "[1, 0, 0], [0, 1, 0], [0, 0, 1]], faces: [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]}]\n"
)


def test_a_point_outside_a_closed_outward_mesh_is_outside_it() -> None:
    world = parse_world(MESH_SIGN_BUG, "w.yaml")
    assert world.spawn == (10.0, 10.0, 1.5)


# -- poses files (issue 23) ---------------------------------------------------------------------

# The readers added by issue 23 share a quarter of the budget each: the file stays within 60 s.
QUARTER = settings(BUDGET, max_examples=max(1, _EXAMPLES // 4))


@st.composite
def rotations(draw: st.DrawFn) -> np.ndarray:
    """A rotation (from a random unit quaternion), perhaps broken: scaled, mirrored, rounded,
    zeroed or perturbed, or any nine numbers."""
    match draw(st.integers(min_value=0, max_value=6)):
        case 0:
            return np.asarray(draw(st.lists(HOSTILE_FLOAT, min_size=9, max_size=9))).reshape(3, 3)
        case 1:
            return np.zeros((3, 3))
    q = np.asarray(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    q[3] += 1e-3  # never all zero
    w, x, y, z = q / np.linalg.norm(q)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    match draw(st.integers(min_value=0, max_value=4)):
        case 1:
            R = R * draw(st.floats(0.9, 1.1))
        case 2:
            R = R @ np.diag([1.0, 1.0, -1.0])
        case 3:
            R = R + draw(st.floats(-1e-2, 1e-2))
        case 4:
            R = np.round(R, draw(st.integers(min_value=1, max_value=9)))
    return R


HOSTILE_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1e308, -1e-308, 1.0])
)


@st.composite
def kitti_lines(draw: st.DrawFn) -> str:
    if draw(st.integers(min_value=0, max_value=5)) == 0:
        return draw(LINE)  # any text
    R = draw(rotations())
    t = draw(st.lists(HOSTILE_FLOAT, min_size=3, max_size=3))
    values = np.hstack([R, np.asarray(t)[:, None]]).ravel().tolist()
    if draw(st.integers(min_value=0, max_value=9)) == 0:
        values = values[: draw(st.integers(min_value=0, max_value=13))]
    sep = draw(st.sampled_from([" ", ",", "\t", "  "]))
    return sep.join(draw(st.sampled_from(["{:.9g}", "{!r}", "{:.3e}"])).format(v) for v in values)


@QUARTER
@given(lines=st.lists(kitti_lines(), max_size=6), expected=st.none() | st.integers(0, 7))
def test_poses_file_reader_gives_rotations_or_a_bag_error(
    tmp_path_factory: pytest.TempPathFactory, lines: list[str], expected: int | None
) -> None:
    from rmfcli.errors import BagError
    from rmfcli.sources.poses_file import ROTATION_TOL, read_kitti_poses

    path = tmp_path_factory.mktemp("poses") / "poses.txt"
    path.write_text("\n".join(lines), encoding="utf-8", errors="surrogatepass")
    try:
        T = read_kitti_poses(path, expected=expected)
    except RmfError as err:
        assert isinstance(err, BagError) and "\n" not in str(err)
        return
    assert T.ndim == 3 and T.shape[1:] == (4, 4) and len(T) >= 1 and np.isfinite(T).all()
    assert expected is None or len(T) == expected
    R = T[:, :3, :3]
    assert np.abs(np.einsum("fji,fjk->fik", R, R) - np.eye(3)).max() <= ROTATION_TOL
    assert np.abs(np.linalg.det(R) - 1).max() <= ROTATION_TOL


# -- Ouster metadata's sensor geometry ----------------------------------------------------------


def _array(shape: tuple[int, ...], elements: st.SearchStrategy[float]) -> st.SearchStrategy[Any]:
    size = int(np.prod(shape))
    return st.lists(elements, min_size=size, max_size=size).map(
        lambda v: np.asarray(v, dtype=np.float64).reshape(shape)
    )


ANGLE = st.one_of(st.floats(-100, 100), HOSTILE_FLOAT, st.sampled_from([90.0, -90.0, 180.0, 500.0]))


@st.composite
def geometries(draw: st.DrawFn) -> dict[str, Any]:
    beams = draw(st.sampled_from([1, 16, 64]))
    shape = draw(st.sampled_from([(beams,), (beams,), (beams - 1,), (beams, 1), ()]))
    T = np.eye(4)
    T[:3, :3] = draw(rotations())
    T[:3, 3] = draw(
        st.lists(st.one_of(st.floats(-2000, 2000), HOSTILE_FLOAT), min_size=3, max_size=3)
    )
    if draw(st.integers(min_value=0, max_value=5)) == 0:
        T[3] = draw(_array((4,), HOSTILE_FLOAT))
    lidar = draw(st.sampled_from([T, T, T[:3], T.ravel(), "x", None]))
    return {
        "altitudes": draw(_array(shape, ANGLE) | st.sampled_from(["x", None, [[1, 2], [3]]])),
        "azimuths": draw(_array((beams,), ANGLE)),
        "beam_origin_mm": draw(st.one_of(st.floats(-10, 200), HOSTILE_FLOAT, st.just("x"))),
        "lidar_to_sensor": lidar,
        "beams": beams,
        "where": "m.json",
    }


@QUARTER
@given(geometries())
def test_ouster_geometry_check_passes_what_a_sensor_has_or_raises_a_bag_error(
    geometry: dict[str, Any],
) -> None:
    from rmfcli.errors import BagError
    from rmfcli.sources.ouster import MAX_BEAM_ORIGIN_MM, MAX_LIDAR_OFFSET_MM, check_sensor_geometry
    from rmfcli.sources.poses_file import ROTATION_TOL

    try:
        check_sensor_geometry(**geometry)
    except RmfError as err:
        assert (
            isinstance(err, BagError) and str(err).startswith("m.json: ") and "\n" not in str(err)
        )
        return
    alt = np.asarray(geometry["altitudes"], dtype=np.float64)
    assert alt.shape == (geometry["beams"],) and (np.abs(alt) <= 90).all()
    assert (np.abs(np.asarray(geometry["azimuths"])) <= 180).all()
    assert 0 <= float(geometry["beam_origin_mm"]) <= MAX_BEAM_ORIGIN_MM
    T = np.asarray(geometry["lidar_to_sensor"], dtype=np.float64)
    assert T.shape == (4, 4) and np.isfinite(T).all() and (T[3] == [0, 0, 0, 1]).all()
    R = T[:3, :3]
    assert (
        np.abs(R.T @ R - np.eye(3)).max() <= ROTATION_TOL
        and abs(np.linalg.det(R) - 1) <= ROTATION_TOL
    )
    assert (np.abs(T[:3, 3]) <= MAX_LIDAR_OFFSET_MM).all()


# -- folders of frames ----------------------------------------------------------------------------

FRAME_NAMES = st.one_of(
    st.integers(min_value=0, max_value=10**19).map(str),
    st.sampled_from(["1673400472.138", "1673400472.1", "0.0", "a", "frame_7", "1e3", "-1", "٣"]),
    st.text(string.ascii_letters + string.digits + "._-", min_size=1, max_size=12),
)


@st.composite
def frame_folders(draw: st.DrawFn) -> list[tuple[str, bytes]]:
    """Up to 4 ``.bin`` frames: float32 records (hostile values among them), or any bytes."""
    frames = []
    for name in draw(st.lists(FRAME_NAMES, min_size=1, max_size=4, unique=True)):
        if draw(st.booleans()):
            n = draw(st.integers(min_value=0, max_value=6))
            values = draw(
                st.lists(
                    st.floats(width=32, allow_nan=True, allow_infinity=True),
                    min_size=4 * n,
                    max_size=4 * n,
                )
            )
            data = np.asarray(values, dtype="<f4").tobytes()
        else:
            data = draw(st.binary(max_size=70))
        frames.append((name, data))
    return frames


@QUARTER
@given(frames=frame_folders(), rate=st.none() | st.sampled_from([10.0, 0.5]), poses=st.booleans())
# Found by this test: a name of a time past int64 nanoseconds raised numpy's OverflowError.
@example(frames=[("9223372036854775808", b"")], rate=None, poses=False)
@example(frames=[("99999999999999", b""), ("99999999999998", b"")], rate=None, poses=False)
def test_frames_folder_reader_gives_finite_clouds_or_a_bag_error(
    tmp_path_factory: pytest.TempPathFactory,
    frames: list[tuple[str, bytes]],
    rate: float | None,
    poses: bool,
) -> None:
    from rmfcli.errors import BagError
    from rmfcli.sources.frames import FramesSource

    folder = tmp_path_factory.mktemp("frames")
    for name, data in frames:
        (folder / f"{name}.bin").write_bytes(data)
    if poses:
        (folder / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * len(frames))
    try:
        src = FramesSource(folder, rate_hz=rate)
        clouds = list(src.clouds())
        described = src.describe()
    except RmfError as err:
        assert isinstance(err, BagError) and "\n" not in str(err)
        return
    assert len(clouds) == len(frames) == described["frames"]
    stamps = [c.stamp_ns for c in clouds]
    assert stamps == sorted(set(stamps))  # increasing
    for cloud in clouds:
        assert cloud.points.dtype == np.float32 and cloud.points.shape[1] == 3
        assert np.isfinite(cloud.points).all() and (cloud.points != 0).any(axis=1).all()
        assert cloud.layout.height * cloud.layout.width >= len(cloud.points)


# -- --set ------------------------------------------------------------------------------------------

SET_KEYS = st.sampled_from(
    [
        *("algo.learning_rate", "algo.batch_size", "algo.gamma", "algo.tau", "algo.net_arch"),
        *("algo.buffer_size", "algo.n_steps", "algo.name", "expert.demo_steps"),
        *("expert.demo_noise_std", "reward_scale.goal", "confined.q_weight", "steps_per_stage.1"),
        *("lidar_noise.range_std_m", "lidar_noise.dropout_prob", "features.sectors"),
        *("confined.randomisation.latency_max", "num_envs", "steps", "eval_episodes", "seed"),
        *("algo", "algo.nope", "stages", "x.y.z", "steps_per_stage.9", ""),
    ]
)
SET_VALUES = st.one_of(
    NUMBER_TEXT,
    st.sampled_from(["1e-3", "256", "0.98", "[64,64]", "[0]", "[]", "true", "td3", "{a: 1}", "~"]),
    st.text(string.printable, max_size=10),
)


@QUARTER
@given(st.lists(st.tuples(SET_KEYS, st.lists(SET_VALUES, min_size=1, max_size=2)), max_size=3))
# Found by this test: an integer past a float's range raised Randomisation's OverflowError.
@example([("confined.randomisation.latency_max", ["9" * 400])])
@example([("algo.learning_rate", ["nan"]), ("algo.gamma", ["2"])])
def test_set_gives_configs_within_the_limits_or_a_config_error(
    items: list[tuple[str, list[str]]],
) -> None:
    from rmfcli import limits
    from rmfcli.rl.config import preset_config
    from rmfcli.sweep import parse_grid, plan

    texts = [f"{key}={','.join(values)}" for key, values in items]
    try:
        runs = plan(preset_config("default", "oa", (1,)), [0], parse_grid(texts))
    except RmfError as err:
        assert isinstance(err, ConfigError) and "\n" not in str(err)
        return
    for run in runs:
        cfg = run.config
        for section, table in (("", limits.TRAIN), ("algo", limits.ALGO), ("expert", limits.EXPERT),
                               ("reward_scale", limits.REWARD_SCALE)):  # fmt: skip
            obj = getattr(cfg, section) if section else cfg
            for name, limit in table.items():
                value = getattr(obj, name)
                assert value is None or limit.admits(value), (section, name, value)
        assert all(limits.STEPS.admits(v) for v in cfg.steps_per_stage.values())
