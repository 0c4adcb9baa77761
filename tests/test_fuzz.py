"""Property-based fuzzing of the readers of outside input (hypothesis): the PointCloud2 decoder,
the waypoint-file reader, the policy-metadata check and the world-file loader. Every input
either works or raises an ``RmfError`` subclass — never another exception — within the
per-example deadline.

The budget keeps the whole file within about 30 s on the 2-core CI machine and draws the same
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
