"""Triangle-mesh files for world files' ``meshes:`` entries: PLY, OBJ and STL in, PLY out.

Reading goes through Open3D (``o3d.io.read_triangle_mesh``) after a check of the file's first
bytes: Open3D's readers print to the terminal and return an empty mesh on a file that is not
what its suffix says, and a user deserves one line naming the file instead. Every problem is a
``WorldError`` naming the file. Writing is a binary little-endian PLY with float64 vertices,
so a world written and read back is the same world to the last bit.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import numpy as np
import numpy.typing as npt

from rmfcli.errors import WorldError

MESH_SUFFIXES = (".ply", ".obj", ".stl")
# A world's meshes together: Embree casts 100k triangles in ~1.5 ms a scan and PyBullet builds
# a 90k-triangle trimesh in 0.15 s, so a million is slow but still flies; more is a mistake
# (a raw scan meshed without decimation) better refused than flown for hours.
MAX_MESH_TRIANGLES = 1_000_000
# No coordinate of a world may lie farther than this from the origin, metres.
MAX_COORDINATE_M = 1_000.0

Mesh = tuple[npt.NDArray[np.float64], npt.NDArray[np.int32]]


def _looks_like(path: Path, suffix: str) -> bool:
    with path.open("rb") as f:
        head = f.read(84)
        size = path.stat().st_size
    if suffix == ".ply":
        return head.startswith(b"ply")
    if suffix == ".stl":
        if head.lstrip().startswith(b"solid"):
            return True
        # Binary STL: an 80-byte header, a face count, 50 bytes a face.
        return len(head) == 84 and size == 84 + 50 * struct.unpack("<I", head[80:84])[0]
    try:  # OBJ is text whose geometry lines start with a keyword
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return any(
        line.split(maxsplit=1)[0] in ("v", "vn", "vt", "f", "o", "g", "mtllib", "#", "s")
        for line in text.splitlines()
        if line.strip()
    )


def read_mesh_file(path: str | os.PathLike[str], limit: int = MAX_MESH_TRIANGLES) -> Mesh:
    """(V, 3) float64 vertices and (T, 3) int32 triangles of the mesh file at ``path``.

    Raises:
        WorldError: naming the file when it is missing, of an unknown kind, not a mesh,
            empty, over ``limit`` triangles, or holds non-finite coordinates.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise WorldError(
            f"{p}: unknown mesh file type {p.suffix!r}; meshes are {', '.join(MESH_SUFFIXES)}"
        )
    if not p.is_file():
        from rmfcli.outputs import special_kind

        kind = special_kind(p)
        raise WorldError(f"{p} is {kind}, not a mesh file" if kind else f"{p}: no such mesh file")
    try:
        ok = _looks_like(p, suffix)
    except OSError as err:
        raise WorldError(f"{p}: cannot read the mesh file: {err.strerror or err}") from None
    if not ok:
        raise WorldError(f"{p}: not a {suffix[1:].upper()} mesh file")
    from rmfcli.quiet import native_output_silenced, quiet_import

    quiet_import("open3d")  # whole: a SIGTERM mid-import exits 1 (rmfcli.quiet)
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    with native_output_silenced():  # RPly's lines on a truncated PLY: the error below says it
        mesh = o3d.io.read_triangle_mesh(p)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    triangles = np.asarray(mesh.triangles, dtype=np.int64)
    if not len(triangles):
        raise WorldError(f"{p}: the mesh has no triangles (empty, or not a triangle mesh)")
    check_mesh(vertices, triangles, str(p), limit)
    return vertices, triangles.astype(np.int32)


def check_mesh(
    vertices: npt.ArrayLike, triangles: npt.ArrayLike, source: str, limit: int = MAX_MESH_TRIANGLES
) -> None:
    """Raise a ``WorldError`` naming ``source`` unless the arrays are a usable triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3 or not len(v):
        raise WorldError(f"{source}: vertices must be a non-empty list of [x, y, z]")
    if t.ndim != 2 or t.shape[1] != 3 or not len(t):
        raise WorldError(f"{source}: faces must be a non-empty list of [i, j, k] triangles")
    if len(t) > limit:
        raise WorldError(
            f"{source}: {len(t):,} triangles, over the limit of {limit:,}; decimate the mesh "
            "(e.g. Open3D's simplify_quadric_decimation) first"
        )
    if not np.isfinite(v).all():
        raise WorldError(f"{source}: the mesh has non-finite (NaN or inf) coordinates")
    far = float(np.abs(v).max())
    if far > MAX_COORDINATE_M:
        raise WorldError(
            f"{source}: a vertex lies {far:.3g} m from the origin, beyond the "
            f"{MAX_COORDINATE_M:g} m a world may span; are the units millimetres?"
        )
    if not np.issubdtype(t.dtype, np.integer) or t.min() < 0 or t.max() >= len(v):
        raise WorldError(f"{source}: faces must index the {len(v)} vertices (0 … {len(v) - 1})")


def write_mesh_file(
    path: str | os.PathLike[str], vertices: npt.ArrayLike, triangles: npt.ArrayLike
) -> None:
    """Write a binary PLY (float64 vertices) at ``path``, through a temporary file."""
    v = np.ascontiguousarray(vertices, dtype="<f8").reshape(-1, 3)
    t = np.ascontiguousarray(triangles, dtype="<i4").reshape(-1, 3)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by rmfcli\n"
        f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(t)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    faces = np.zeros(len(t), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = t
    p = Path(path)
    tmp = p.with_name(p.name + ".part")
    try:
        tmp.write_bytes(header + v.tobytes() + faces.tobytes())
        tmp.replace(p)
    finally:
        tmp.unlink(missing_ok=True)


def pose_matrix(position: tuple[float, ...], rpy_deg: tuple[float, ...]) -> npt.NDArray[np.float64]:
    """(4, 4) T_world_mesh from a position (m) and roll, pitch, yaw (degrees, applied z·y·x)."""
    r, p, y = (math.radians(a) for a in rpy_deg)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = position
    return T
