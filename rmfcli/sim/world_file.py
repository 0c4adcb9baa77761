"""World files (SPEC §10): load, validate and write the YAML description of a world.

A world file holds a name, an optional floor, solid primitives, the thesis' named shapes, a
spawn and the waypoints; units are metres, frame {w}, z up, angles in degrees about z. Every
mistake is reported as a ``WorldError`` whose first line names the file, the line and the
reason, e.g. ``worlds/s.yaml:12: boxes[3].size[1]: must be > 0, got -2``. Line numbers come
from the YAML node tree (``yaml.compose``), so the loader walks nodes rather than plain data.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rmfcli.errors import WorldError
from rmfcli.sim.clearance import RMF_CLEARANCE_M, signed_distance
from rmfcli.sim.mesh_io import (
    MAX_COORDINATE_M,
    MAX_MESH_TRIANGLES,
    check_mesh,
    pose_matrix,
    read_mesh_file,
    write_mesh_file,
)
from rmfcli.sim.world import (
    SHAPE_TYPES,
    Box,
    Cylinder,
    MeshSolid,
    Obstacle,
    Pyramid,
    Vec3,
    World,
    named_shape,
)

TOP_KEYS = (
    "name",
    "floor",
    "boxes",
    "cylinders",
    "pyramids",
    "shapes",
    "meshes",
    "spawn",
    "waypoints",
)
_REQUIRED_TOP = ("name", "spawn", "waypoints")
WORLD_SUFFIXES = (".yaml", ".yml")
# Limits where a number stops making physical sense (docs/worlds.md): a world file is written
# by hand or by a generator, never with more of these.
MAX_OBSTACLES = 5_000
MAX_WAYPOINTS = 10_000
MAX_NESTING = 20


@dataclass(frozen=True)
class _Ctx:
    """Where we are: the file's name (for messages), a dotted path into the document, and the
    folder that relative mesh paths start from."""

    source: str
    where: str
    base_dir: Path | None = None

    def at(self, key: str | int) -> _Ctx:
        if isinstance(key, int):
            return _Ctx(self.source, f"{self.where}[{key}]", self.base_dir)
        return _Ctx(self.source, f"{self.where}.{key}" if self.where else key, self.base_dir)

    def error(self, node: yaml.Node | None, reason: str) -> WorldError:
        line = f":{node.start_mark.line + 1}" if node is not None else ""
        prefix = f"{self.where}: " if self.where else ""
        return WorldError(f"{self.source}{line}: {prefix}{reason}")


class _Refused(yaml.MarkedYAMLError):
    """A document the loader will not build: aliases or nesting past ``MAX_NESTING``."""


class _WorldLoader(yaml.SafeLoader):
    """YAML 1.2's numbers (``5e-1`` and ``1e9`` are floats, not strings as YAML 1.1 has it),
    no aliases (``*a`` can multiply one box into millions), bounded nesting."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise _Refused(
                problem="aliases (*name) are not allowed in a world file; write the items out",
                problem_mark=event.start_mark,
            )
        self._depth += 1
        try:
            if self._depth > MAX_NESTING:
                raise _Refused(
                    problem=f"nested deeper than {MAX_NESTING} levels; a world file is flat",
                    problem_mark=self.peek_event().start_mark,
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_WorldLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)

_SCALAR = yaml.SafeLoader("")


# What PyYAML's constructors raise on a scalar they cannot build: an unknown or hostile tag
# (``!foo 1``, ``!!python/object``), ``!!timestamp 1``, ``!!int x``, 5,000 digits.
_CONSTRUCT_ERRORS = (yaml.YAMLError, ValueError, OverflowError, TypeError, AttributeError)


def _construct(node: yaml.Node) -> Any:
    """The plain value of a scalar node; raises ``_UnusableValueError`` where there is none."""
    try:
        return _SCALAR.construct_object(node)
    except _CONSTRUCT_ERRORS:
        raise _UnusableValueError(node) from None


class _UnusableValueError(Exception):
    def __init__(self, node: yaml.Node) -> None:
        super().__init__(node)
        self.node = node


def _kind(node: yaml.Node) -> str:
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    try:
        value = _construct(node)
    except _UnusableValueError:
        return f"{node.tag.rsplit(':', 1)[-1]} {str(node.value)[:20]!r}"
    return "nothing" if value is None else f"{type(value).__name__} {value!r}"


def _mapping(
    node: yaml.Node, ctx: _Ctx, known: Iterable[str], required: Iterable[str] = ()
) -> dict[str, tuple[yaml.Node, yaml.Node]]:
    """The entries of a mapping node by key, as (key node, value node); unknown keys rejected."""
    if not isinstance(node, yaml.MappingNode):
        raise ctx.error(node, f"expected a mapping, got {_kind(node)}")
    known = tuple(known)
    out: dict[str, tuple[yaml.Node, yaml.Node]] = {}
    for key_node, value_node in node.value:
        key = _scalar(key_node, ctx)
        if not isinstance(key, str):
            raise ctx.error(key_node, f"keys must be strings, got {_kind(key_node)}")
        if key not in known:
            raise ctx.error(key_node, f"unknown key {key!r}; known keys: {', '.join(known)}")
        if key in out:
            raise ctx.error(key_node, f"duplicate key {key!r}")
        out[key] = (key_node, value_node)
    for key in required:
        if key not in out:
            raise ctx.error(node, f"missing key {key!r}")
    return out


def _sequence(node: yaml.Node, ctx: _Ctx) -> list[yaml.Node]:
    if not isinstance(node, yaml.SequenceNode):
        raise ctx.error(node, f"expected a list, got {_kind(node)}")
    return list(node.value)


def _scalar(node: yaml.Node, ctx: _Ctx) -> Any:
    if not isinstance(node, yaml.ScalarNode):
        return None
    try:
        return _construct(node)
    except _UnusableValueError:  # a 5,000-digit integer, an unknown tag
        raise ctx.error(node, f"not a usable value: {str(node.value)[:20]!r}") from None


def _number(node: yaml.Node, ctx: _Ctx, positive: bool = False) -> float:
    value = _scalar(node, ctx)
    # bool is an int in Python, but `size: [yes, 1, 1]` is surely a mistake.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ctx.error(node, f"expected a number, got {_kind(node)}")
    try:
        x = float(value)
    except OverflowError:
        raise ctx.error(node, "a number too large to mean anything in metres") from None
    if not math.isfinite(x):
        raise ctx.error(node, f"must be finite, got {value}")
    if positive and x <= 0.0:
        raise ctx.error(node, f"must be > 0, got {value}")
    if abs(x) > MAX_COORDINATE_M:
        raise ctx.error(
            node,
            f"{value:g} is beyond the {MAX_COORDINATE_M:g} m a world may span (docs/worlds.md)",
        )
    return x


def _vector(node: yaml.Node, ctx: _Ctx, length: int, positive: bool = False) -> tuple[float, ...]:
    items = _sequence(node, ctx)
    if len(items) != length:
        raise ctx.error(node, f"expected {length} numbers, got {len(items)}")
    return tuple(_number(n, ctx.at(i), positive) for i, n in enumerate(items))


def _vec3(node: yaml.Node, ctx: _Ctx, positive: bool = False) -> Vec3:
    x, y, z = _vector(node, ctx, 3, positive)
    return (x, y, z)


def _string(node: yaml.Node, ctx: _Ctx) -> str:
    value = _scalar(node, ctx)
    if not isinstance(value, str) or not value.strip():
        raise ctx.error(node, f"expected a non-empty string, got {_kind(node)}")
    return value


def _yaw(entries: dict[str, tuple[yaml.Node, yaml.Node]], ctx: _Ctx) -> float:
    return _number(entries["yaw"][1], ctx.at("yaw")) if "yaw" in entries else 0.0


def _parse_box(node: yaml.Node, ctx: _Ctx) -> list[Obstacle]:
    e = _mapping(node, ctx, ("center", "size", "yaw"), ("center", "size"))
    return [
        Box(
            _vec3(e["center"][1], ctx.at("center")),
            _vec3(e["size"][1], ctx.at("size"), positive=True),
            _yaw(e, ctx),
        )
    ]


def _unit(node: yaml.Node, ctx: _Ctx) -> Vec3:
    x, y, z = _vec3(node, ctx)
    norm = math.sqrt(x * x + y * y + z * z)
    if norm < 1e-9:
        raise ctx.error(node, "an axis needs a direction, got the zero vector")
    if abs(x) < 1e-12 and abs(y) < 1e-12 and z > 0:
        return (0.0, 0.0, 1.0)
    return (x / norm, y / norm, z / norm)


def _parse_cylinder(node: yaml.Node, ctx: _Ctx) -> list[Obstacle]:
    e = _mapping(node, ctx, ("center", "radius", "height", "axis"), ("center", "radius", "height"))
    axis = _unit(e["axis"][1], ctx.at("axis")) if "axis" in e else (0.0, 0.0, 1.0)
    return [
        Cylinder(
            _vec3(e["center"][1], ctx.at("center")),
            _number(e["radius"][1], ctx.at("radius"), positive=True),
            _number(e["height"][1], ctx.at("height"), positive=True),
            axis,
        )
    ]


def _index_rows(node: yaml.Node, ctx: _Ctx) -> np.ndarray:
    rows = []
    for i, row in enumerate(_sequence(node, ctx)):
        items = _sequence(row, ctx.at(i))
        if len(items) != 3:
            raise ctx.at(i).error(row, f"a face is 3 vertex indices, got {len(items)}")
        values = [_scalar(n, ctx.at(i)) for n in items]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            raise ctx.at(i).error(row, "vertex indices must be integers")
        if not all(0 <= v < 2**31 for v in values):
            raise ctx.at(i).error(row, "vertex indices must be ≥ 0 and index a vertex")
        rows.append(values)
    return np.asarray(rows, dtype=np.int64).reshape(-1, 3)


def _parse_mesh(node: yaml.Node, ctx: _Ctx) -> list[Obstacle]:
    """A ``meshes:`` entry: ``file`` (PLY/OBJ/STL, relative to the world file) or inline
    ``vertices`` and ``faces``, placed by ``position`` (m) and ``rpy`` (degrees) and ``scale``."""
    keys = ("file", "vertices", "faces", "position", "rpy", "scale")
    e = _mapping(node, ctx, keys)
    if ("file" in e) == ("vertices" in e or "faces" in e):
        raise ctx.error(node, "a mesh needs either file: or both vertices: and faces:")
    if "file" in e:
        rel = _string(e["file"][1], ctx.at("file"))
        path = Path(rel) if ctx.base_dir is None else ctx.base_dir / rel
        try:
            vertices, triangles = read_mesh_file(path)
        except WorldError as err:
            raise ctx.at("file").error(e["file"][1], str(err)) from None
        label = rel
    else:
        if "faces" not in e or "vertices" not in e:
            raise ctx.error(node, "an inline mesh needs both vertices: and faces:")
        vctx = ctx.at("vertices")
        vertices = np.asarray(
            [_vec3(n, vctx.at(i)) for i, n in enumerate(_sequence(e["vertices"][1], vctx))]
        ).reshape(-1, 3)
        triangles = _index_rows(e["faces"][1], ctx.at("faces"))
        try:
            check_mesh(vertices, triangles, "the inline mesh")
        except WorldError as err:
            raise ctx.error(node, str(err)) from None
        label = ctx.where
    position = _vec3(e["position"][1], ctx.at("position")) if "position" in e else (0.0, 0.0, 0.0)
    rpy = _vec3(e["rpy"][1], ctx.at("rpy")) if "rpy" in e else (0.0, 0.0, 0.0)
    scale = _number(e["scale"][1], ctx.at("scale"), positive=True) if "scale" in e else 1.0
    T = pose_matrix(position, rpy)
    placed = (vertices * scale) @ T[:3, :3].T + T[:3, 3]
    try:
        check_mesh(placed, triangles, label)
    except WorldError as err:
        raise ctx.error(node, str(err)) from None
    if np.linalg.det(T[:3, :3]) < 0:  # pragma: no cover - rpy is always a proper rotation
        triangles = triangles[:, ::-1]
    return [MeshSolid(placed, triangles.astype(np.int32), label)]


def _parse_pyramid(node: yaml.Node, ctx: _Ctx) -> list[Obstacle]:
    e = _mapping(node, ctx, ("center", "base", "height", "yaw"), ("center", "base", "height"))
    return [
        Pyramid(
            _vec3(e["center"][1], ctx.at("center")),
            _number(e["base"][1], ctx.at("base"), positive=True),
            _number(e["height"][1], ctx.at("height"), positive=True),
            _yaw(e, ctx),
        )
    ]


def _parse_shape(node: yaml.Node, ctx: _Ctx) -> list[Obstacle]:
    e = _mapping(node, ctx, ("type", "position", "yaw"), ("type", "position"))
    kind = _string(e["type"][1], ctx.at("type"))
    if kind not in SHAPE_TYPES:
        raise ctx.at("type").error(
            e["type"][1], f"unknown shape type {kind!r}; known: {', '.join(SHAPE_TYPES)}"
        )
    x, y = _vector(e["position"][1], ctx.at("position"), 2)
    return list(named_shape(kind, x, y, _yaw(e, ctx)))


_PARSERS: dict[str, Callable[[yaml.Node, _Ctx], list[Obstacle]]] = {
    "boxes": _parse_box,
    "cylinders": _parse_cylinder,
    "pyramids": _parse_pyramid,
    "shapes": _parse_shape,
    "meshes": _parse_mesh,
}


def _describe(obstacle: Obstacle) -> str:
    return type(obstacle).__name__.lower()


def parse_world(text: str, source: str = "<string>", base_dir: Path | None = None) -> World:
    """The world described by the YAML ``text``; ``source`` names it in error messages and
    ``base_dir`` is where relative mesh files are looked for (the world file's folder).

    Raises:
        WorldError: with ``source``, the line and the reason for the first problem found.
    """
    root_ctx = _Ctx(source, "", base_dir)
    try:
        root = yaml.compose(text, Loader=_WorldLoader)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        line = f":{mark.line + 1}" if mark is not None else ""
        raise WorldError(f"{source}{line}: not valid YAML: {err.problem or err}") from err
    except yaml.YAMLError as err:
        raise WorldError(f"{source}: not valid YAML: {err}") from err
    except RecursionError:
        raise WorldError(f"{source}: nested too deeply to be a world file") from None
    if root is None:
        raise WorldError(
            f"{source}: the file is empty; a world needs at least {', '.join(_REQUIRED_TOP)}"
        )
    top = _mapping(root, root_ctx, TOP_KEYS, _REQUIRED_TOP)

    name = _string(top["name"][1], root_ctx.at("name"))
    floor_size: tuple[float, float] | None = None
    if "floor" in top:
        fnode = top["floor"][1]
        fctx = root_ctx.at("floor")
        fe = _mapping(fnode, fctx, ("size",), ("size",))
        sx, sy = _vector(fe["size"][1], fctx.at("size"), 2, positive=True)
        floor_size = (sx, sy)

    obstacles: list[Obstacle] = []
    labels: list[str] = []  # where each obstacle came from, for messages
    for key, parse in _PARSERS.items():
        if key not in top:
            continue
        for i, item in enumerate(_sequence(top[key][1], root_ctx.at(key))):
            parts = parse(item, root_ctx.at(key).at(i))
            obstacles.extend(parts)
            labels.extend([f"{key}[{i}] (line {item.start_mark.line + 1})"] * len(parts))
            if len(obstacles) > MAX_OBSTACLES:
                raise root_ctx.at(key).error(
                    item, f"more than {MAX_OBSTACLES} obstacles; use a mesh for that much detail"
                )
    triangles = sum(len(o.triangles) for o in obstacles if isinstance(o, MeshSolid))
    if triangles > MAX_MESH_TRIANGLES:
        raise root_ctx.at("meshes").error(
            top["meshes"][1],
            f"{triangles:,} triangles in all, over the limit of {MAX_MESH_TRIANGLES:,}",
        )

    spawn_node = top["spawn"][1]
    spawn = _vec3(spawn_node, root_ctx.at("spawn"))
    wp_ctx = root_ctx.at("waypoints")
    wp_nodes = _sequence(top["waypoints"][1], wp_ctx)
    if not wp_nodes:
        raise wp_ctx.error(top["waypoints"][1], "a world needs at least one waypoint (the goal)")
    if len(wp_nodes) > MAX_WAYPOINTS:
        raise wp_ctx.error(top["waypoints"][1], f"more than {MAX_WAYPOINTS} waypoints")
    waypoints = tuple(_vec3(n, wp_ctx.at(i)) for i, n in enumerate(wp_nodes))

    world = World(
        name=name,
        obstacles=tuple(obstacles),
        floor_size=floor_size,
        spawn=spawn,
        waypoints=waypoints,
        source=source,
    )
    problem = _first_clearance_problem(world, [spawn_node, *wp_nodes], labels, source)
    if problem is not None:
        raise problem
    return world


def _first_clearance_problem(
    world: World,
    point_nodes: list[yaml.Node] | None,
    obstacle_labels: list[str] | None,
    source: str | None,
) -> WorldError | None:
    """The error for a spawn or waypoint too close to a solid, or None when all are clear."""
    points = np.vstack([np.asarray(world.spawn, dtype=np.float64), world.waypoint_array()])
    labels = ["spawn"] + [f"waypoints[{i}]" for i in range(len(world.waypoints))]
    solids: list[Obstacle] = list(world.obstacles)
    per_solid = (
        np.stack(
            [signed_distance(points, [o]) for o in solids]
            + ([signed_distance(points, (), world.floor_size)] if world.floor_size else []),
            axis=1,
        )
        if solids or world.floor_size
        else np.full((len(points), 1), math.inf)
    )
    nearest = per_solid.argmin(axis=1)
    clearance = per_solid[np.arange(len(points)), nearest]
    prefix = source or world.source or world.name
    for i, (label, d) in enumerate(zip(labels, clearance, strict=True)):
        if world.floor_size is not None and points[i, 2] < 0.0 and _over_floor(points[i], world):
            reason = f"{label} {_fmt_point(points[i])} is below the floor (z < 0)"
        elif d < RMF_CLEARANCE_M:
            j = int(nearest[i])
            if j < len(solids):
                what = (
                    obstacle_labels[j]
                    if obstacle_labels is not None
                    else f"obstacle #{j} ({_describe(solids[j])})"
                )
            else:
                what = "the floor"
            where = "inside" if d < 0 else f"{d:.2f} m from"
            reason = (
                f"{label} {_fmt_point(points[i])} is {where} {what}; the RMF needs "
                f"≥ {RMF_CLEARANCE_M} m of clearance from every solid"
            )
        else:
            continue
        line = f":{point_nodes[i].start_mark.line + 1}" if point_nodes is not None else ""
        return WorldError(f"{prefix}{line}: {reason}")
    return None


def _over_floor(point: np.ndarray, world: World) -> bool:
    assert world.floor_size is not None
    return bool(
        abs(point[0]) <= 0.5 * world.floor_size[0] and abs(point[1]) <= 0.5 * world.floor_size[1]
    )


def _fmt_point(p: Iterable[float]) -> str:
    return "(" + ", ".join(f"{x:g}" for x in p) + ")"


def check_world(world: World) -> None:
    """Check a world built in code the way a world file is checked: spawn and waypoints clear.

    Raises:
        WorldError: naming the world and the first point too close to a solid.
    """
    if not world.waypoints:
        raise WorldError(f"{world.source or world.name}: a world needs at least one waypoint")
    problem = _first_clearance_problem(world, None, None, None)
    if problem is not None:
        raise problem


def load_world_file(path: str | os.PathLike[str]) -> World:
    """The world in the YAML file at ``path``.

    Raises:
        WorldError: when the file is missing, unreadable or invalid (file, line, reason).
    """
    from rmfcli.outputs import special_kind

    p = Path(path)
    kind = special_kind(p)
    if kind is not None:  # reading one would block, or never end
        raise WorldError(f"{p} is {kind}, not a world file")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise WorldError(f"{p}: no such world file") from err
    except (OSError, UnicodeDecodeError) as err:
        raise WorldError(f"{p}: cannot read the world file: {err}") from err
    return parse_world(text, source=str(p), base_dir=p.parent)


def world_file_meshes(path: str | os.PathLike[str]) -> list[Path]:
    """The mesh files the world file at ``path`` names (``meshes: - file:``), where they lie:
    inputs of a command that reads the world, for its clash check. Nothing for a bundled
    world's name, or a file that is not a world file (the loader says what is wrong)."""
    p = Path(path)
    if not p.is_file():
        return []
    try:  # the loader's own YAML rules: no alias multiplies an entry
        doc = yaml.load(p.read_text(encoding="utf-8"), Loader=_WorldLoader)
    except (OSError, UnicodeDecodeError, RecursionError, *_CONSTRUCT_ERRORS):
        return []
    meshes = doc.get("meshes") if isinstance(doc, dict) else None
    if not isinstance(meshes, list):
        return []
    return [
        p.parent / m["file"]
        for m in meshes
        if isinstance(m, dict) and isinstance(m.get("file"), str)
    ]


def _bundled_dir() -> Any:
    return resources.files("rmfcli").joinpath("worlds")


def bundled_worlds() -> list[str]:
    """Names of the worlds shipped with rmfcli, sorted."""
    return sorted(
        entry.name[: -len(".yaml")]
        for entry in _bundled_dir().iterdir()
        if entry.name.endswith(".yaml")
    )


def load_world(name_or_path: str | os.PathLike[str]) -> World:
    """A bundled world by name (``straight``), or the world file at a path (``my/w.yaml``).

    A string counts as a path when it ends in .yaml / .yml or names an existing file.

    Raises:
        WorldError: for an unknown name (listing the bundled ones) or an invalid file.
    """
    s = os.fspath(name_or_path)
    if s.endswith(WORLD_SUFFIXES) or os.sep in s or Path(s).is_file():
        return load_world_file(s)
    entry = _bundled_dir().joinpath(f"{s}.yaml")
    if not entry.is_file():
        raise WorldError(
            f"unknown world {s!r}; bundled worlds: {', '.join(bundled_worlds())} "
            "(or give the path of a .yaml world file)"
        )
    return parse_world(
        entry.read_text(encoding="utf-8"), source=f"{s}.yaml", base_dir=Path(str(entry)).parent
    )


# --- writing -------------------------------------------------------------------------------


def _num(x: float) -> str:
    """A number as YAML: integral values without a decimal point, the rest exactly (repr)."""
    x = float(x)
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _flow(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_flow(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    if isinstance(value, bool) or value is None:
        return yaml.safe_dump(value).split("\n")[0]
    if isinstance(value, (int, float)):
        return _num(value)
    return str(yaml.safe_dump(str(value), default_style=None).split("\n")[0])


def format_world_yaml(
    doc: dict[str, Any], comments: dict[str, str] | None = None, header: str = ""
) -> str:
    """YAML text for a world document (the dict form of a world file), one item per line.

    ``comments`` maps a top-level key to a comment line written above it; ``header`` is
    written first as comment lines. Keys are written in ``TOP_KEYS`` order.
    """
    unknown = set(doc) - set(TOP_KEYS)
    if unknown:
        raise ValueError(f"unknown world keys: {sorted(unknown)}")
    comments = comments or {}
    lines = [f"# {h}".rstrip() for h in header.splitlines()]
    for key in TOP_KEYS:
        if key not in doc:
            continue
        if key in comments:
            lines.extend(f"# {c}" for c in comments[key].splitlines())
        value = doc[key]
        if key in ("boxes", "cylinders", "pyramids", "shapes", "meshes", "waypoints"):
            lines.append(f"{key}:")
            lines.extend(f"  - {_flow(item)}" for item in value)
        else:
            lines.append(f"{key}: {_flow(value)}")
    return "\n".join(lines) + "\n"


def world_document(world: World, mesh_files: list[str] | None = None) -> dict[str, Any]:
    """The dict form of ``world`` (primitives only: named shapes were expanded on loading).

    Meshes are referenced by ``mesh_files`` (one name per mesh, relative to the world file)
    when given, else written inline.
    """
    doc: dict[str, Any] = {"name": world.name}
    if world.floor_size is not None:
        doc["floor"] = {"size": list(world.floor_size)}
    boxes = [o for o in world.obstacles if isinstance(o, Box)]
    cylinders = [o for o in world.obstacles if isinstance(o, Cylinder)]
    pyramids = [o for o in world.obstacles if isinstance(o, Pyramid)]
    if boxes:
        doc["boxes"] = [
            {"center": list(b.center), "size": list(b.size), "yaw": b.yaw_deg} for b in boxes
        ]
    if cylinders:
        doc["cylinders"] = [
            {"center": list(c.center), "radius": c.radius, "height": c.height}
            | ({} if c.vertical else {"axis": list(c.axis)})
            for c in cylinders
        ]
    if pyramids:
        doc["pyramids"] = [
            {"center": list(p.center), "base": p.base, "height": p.height, "yaw": p.yaw_deg}
            for p in pyramids
        ]
    meshes = [o for o in world.obstacles if isinstance(o, MeshSolid)]
    if meshes:
        if mesh_files is not None:
            doc["meshes"] = [{"file": name} for name in mesh_files]
        else:
            doc["meshes"] = [
                {"vertices": m.vertices.tolist(), "faces": m.triangles.tolist()} for m in meshes
            ]
    doc["spawn"] = list(world.spawn)
    doc["waypoints"] = [list(w) for w in world.waypoints]
    return doc


def dump_world(world: World) -> str:
    """YAML text that ``parse_world`` turns back into an equal world.

    Obstacles are regrouped by kind (boxes, cylinders, pyramids), so the round trip keeps
    the set of obstacles but not their order across kinds.
    """
    return format_world_yaml(world_document(world))


def mesh_file_names(world: World, path: str | os.PathLike[str]) -> list[str]:
    """The names ``save_world`` gives the meshes of ``world`` beside the world file ``path``:
    ``tunnel.ply`` for one mesh, ``tunnel.mesh-0.ply`` … for several."""
    stem = Path(path).stem
    n = sum(isinstance(o, MeshSolid) for o in world.obstacles)
    return [f"{stem}.ply"] if n == 1 else [f"{stem}.mesh-{i}.ply" for i in range(n)]


def world_files(world: World, path: str | os.PathLike[str]) -> list[Path]:
    """Every file ``save_world`` writes for ``world`` at ``path``: its meshes, then the world
    file."""
    p = Path(path)
    return [*(p.parent / name for name in mesh_file_names(world, p)), p]


def write_world(world: World, path: str | os.PathLike[str], header: str = "") -> list[Path]:
    """Write ``world`` to ``path`` and its meshes as binary PLY files beside it, in place (no
    temporary files: for a path ``rmfcli.outputs.output_set`` gave); returns ``world_files``."""
    files = world_files(world, path)
    meshes = [o for o in world.obstacles if isinstance(o, MeshSolid)]
    for file, mesh in zip(files, meshes, strict=False):
        write_mesh_file(file, mesh.vertices, mesh.triangles)
    names = [f.name for f in files[:-1]]
    files[-1].write_text(
        format_world_yaml(world_document(world, names if meshes else None), header=header),
        encoding="utf-8",
    )
    return files


def save_world(world: World, path: str | os.PathLike[str], header: str = "") -> list[Path]:
    """Write ``world`` to ``path`` and its meshes as binary PLY files beside it; returns every
    file written. They are written as one set (``rmfcli.outputs.output_set``): a failure or a
    stop at any moment leaves all the old files or all the new, never a new mesh beside an old
    world file, and no half file."""
    from rmfcli.outputs import output_set

    files = world_files(world, path)
    with output_set(files) as tmps:
        write_world(world, tmps[-1], header)
    return files
