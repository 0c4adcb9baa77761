"""Watertight triangle meshes of the boundary of carved free space in an occupancy grid.

The grid is a boolean array ``free[i, j, k]`` of cubic cells of side ``cell`` metres; cell
(i, j, k) spans ``origin + cell·[i, i+1) × [j, j+1) × [k, k+1)`` in {w}. Everything that is
not free is rock, including everything outside the grid, so the free cells must stay clear of
the grid's faces for the surface to be closed.

The surface is made of the square faces between a free and a rock cell, two triangles each,
wound counter-clockwise seen from the free cell (normals point into the air). It is a closed
2-manifold when every 2 × 2 × 2 block of cells has its free cells and its rock cells each
face-connected within the block (``make_manifold`` fills free cells until that holds): then
every edge belongs to exactly two triangles and every vertex to one fan.

The staircase's corners are then moved, keeping that topology: by surface nets onto the level
set of the field the occupancy was thresholded from (``surface_net_vertices``; each vertex
stays inside its 2 × 2 × 2 block, so the surface does not fold), and by a few passes of
Taubin smoothing (``taubin_smooth``), which evens out the triangles without shrinking the
rock. Each square is split along its shorter diagonal.
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt
from scipy import ndimage, sparse

BoolGrid = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

# A cell of a 2 × 2 × 2 block is bit x + 2y + 4z of the block's code.
_BLOCK_OFFSETS = tuple((x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1))


@functools.lru_cache(maxsize=1)
def non_manifold_blocks() -> npt.NDArray[np.bool_]:
    """(256,) True for the block codes whose free or rock cells are not face-connected.

    On the small sphere around the block's centre vertex the eight cells are eight octants;
    the surface there is one disc exactly when both the free and the rock octants form one
    connected region (two cells sharing only an edge meet at a pinch, not along a side).
    """
    table = np.zeros(256, dtype=bool)
    for code in range(256):
        for want in (1, 0):
            cells = {b for b in range(8) if (code >> b) & 1 == want}
            if not cells:
                continue
            seen, stack = set(), [min(cells)]
            while stack:
                b = stack.pop()
                if b in seen:
                    continue
                seen.add(b)
                stack.extend(b ^ bit for bit in (1, 2, 4) if (b ^ bit) in cells)
            if seen != cells:
                table[code] = True
    return table


def block_codes(free: BoolGrid) -> npt.NDArray[np.uint8]:
    """(nx−1, ny−1, nz−1) code of every 2 × 2 × 2 block; block (i, j, k) starts at cell (i, j, k)."""
    f = free.astype(np.uint8)
    nx, ny, nz = f.shape
    code = np.zeros((nx - 1, ny - 1, nz - 1), dtype=np.uint8)
    for bit, (dx, dy, dz) in enumerate(_BLOCK_OFFSETS):
        code |= f[dx : nx - 1 + dx, dy : ny - 1 + dy, dz : nz - 1 + dz] << np.uint8(bit)
    return code


def keep_component(free: BoolGrid, seed_cell: tuple[int, int, int]) -> BoolGrid:
    """Only the free cells face-connected to ``seed_cell`` (which must be free)."""
    labels, _ = ndimage.label(free)
    keep = labels[seed_cell]
    if keep == 0:
        raise ValueError(f"cell {seed_cell} is not free")
    return np.asarray(labels == keep)


def make_manifold(
    free: BoolGrid, seed_cell: tuple[int, int, int], max_rounds: int = 100
) -> BoolGrid:
    """``free`` with the cells that would pinch the surface filled with rock.

    Every round fills all free cells of each offending 2 × 2 × 2 block, then drops the free
    cells no longer connected to ``seed_cell``; the free set only shrinks, so this ends. In
    a carved passage it touches a few cells at the rock's surface, never the middle of the air.

    Raises:
        RuntimeError: if the surface is still not manifold after ``max_rounds`` rounds.
    """
    table = non_manifold_blocks()
    out = keep_component(free, seed_cell)
    for _ in range(max_rounds):
        bad = np.nonzero(table[block_codes(out)])
        if not len(bad[0]):
            return out
        for dx, dy, dz in _BLOCK_OFFSETS:
            out[bad[0] + dx, bad[1] + dy, bad[2] + dz] = False
        out = keep_component(out, seed_cell)
    raise RuntimeError(f"the carved space is not manifold after {max_rounds} rounds")


def boundary_quads(free: BoolGrid) -> npt.NDArray[np.int64]:
    """(Q, 4) corner indices of the faces between free and rock cells, counter-clockwise seen
    from the free side. Corner (i, j, k) of the (nx+1, ny+1, nz+1) corner lattice has index
    ``(i·(ny+1) + j)·(nz+1) + k``."""
    _, ny, nz = free.shape
    stride = np.array([(ny + 1) * (nz + 1), nz + 1, 1], dtype=np.int64)
    quads = []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        lo = np.take(free, np.arange(free.shape[axis] - 1), axis=axis)
        hi = np.take(free, np.arange(1, free.shape[axis]), axis=axis)
        for free_above in (True, False):
            cells = np.argwhere(hi & ~lo if free_above else lo & ~hi)
            if not len(cells):
                continue
            corner = cells.astype(np.int64)
            corner[:, axis] += 1  # the face lies on the plane between cell i and i + 1
            # (0,0), (1,0), (1,1), (0,1) in (b, c) is counter-clockwise seen from +axis.
            offsets = np.zeros((4, 3), dtype=np.int64)
            offsets[[1, 2], b] = 1
            offsets[[2, 3], c] = 1
            if not free_above:
                offsets = offsets[::-1]
            quads.append((corner[:, None, :] + offsets[None]) @ stride)
    if not quads:
        return np.zeros((0, 4), dtype=np.int64)
    return np.concatenate(quads)


def taubin_smooth(
    vertices: FloatArray,
    edges: npt.NDArray[np.int64],
    iterations: int = 8,
    lam: float = 0.5,
    mu: float = -0.53,
) -> FloatArray:
    """Taubin's λ|μ smoothing (SIGGRAPH 1995) of ``vertices`` (V, 3) over ``edges`` (E, 2)
    (an edge listed k times weighs k times).

    Each iteration moves every vertex by λ, then by μ < −λ, times the offset to its
    neighbours' mean: the first step smooths, the second undoes the shrinking. Moves are a
    fraction of the edge length, so a voxel staircase of side ``cell`` becomes a smooth
    surface within about half a cell of it.
    """
    n = len(vertices)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    adj = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    deg = np.asarray(adj.sum(axis=1)).ravel()
    mean_op = sparse.diags(1.0 / np.maximum(deg, 1.0)) @ adj
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        v += lam * (mean_op @ v - v)
        v += mu * (mean_op @ v - v)
    return v


# The 12 edges of a 2 × 2 × 2 block, as pairs of its cells (bit x + 2y + 4z).
_BLOCK_EDGES = np.array(
    [(a, a | bit) for bit in (1, 2, 4) for a in range(8) if not a & bit], dtype=np.int64
)


def surface_net_vertices(
    corners: npt.NDArray[np.int64],
    free: BoolGrid,
    field: npt.NDArray[np.floating],
    origin: npt.ArrayLike,
    cell: float,
    level: float = 1.0,
) -> FloatArray:
    """Positions (V, 3), metres, of the corner-lattice vertices ``corners`` (V, 3) by surface
    nets (Gibson 1998): each vertex at the mean of the points where ``field`` crosses
    ``level`` along the edges of the 2 × 2 × 2 block of cells around it (linear between
    the cell centres) that join a free and a rock cell.

    The vertex stays inside its block, so neighbouring vertices cannot pass each other and
    the voxel surface's topology is kept; where ``free`` was edited after the field was
    computed (a filled pinch) the field is clamped to agree with it.
    """
    nx, ny, nz = free.shape
    o = np.asarray(origin, dtype=np.float64)
    offsets = np.array(_BLOCK_OFFSETS, dtype=np.int64)  # (8, 3)
    cells = corners[:, None, :] - 1 + offsets[None, :, :]  # (V, 8, 3)
    cells = np.clip(cells, 0, np.array([nx - 1, ny - 1, nz - 1]))
    occ = free[cells[..., 0], cells[..., 1], cells[..., 2]]
    f = field[cells[..., 0], cells[..., 1], cells[..., 2]].astype(np.float64)
    # Free cells below the level, rock cells above it, whatever edits came after the field.
    f = np.where(occ, np.minimum(f, level - 1e-3), np.maximum(f, level + 1e-3))
    a, b = _BLOCK_EDGES[:, 0], _BLOCK_EDGES[:, 1]
    crossing = occ[:, a] != occ[:, b]  # (V, 12)
    df = np.where(crossing, f[:, b] - f[:, a], 1.0)  # never 0 across a crossing
    t = np.clip(np.where(crossing, (level - f[:, a]) / df, 0.0), 0.0, 1.0)
    pa = offsets[a].astype(np.float64)
    pb = offsets[b].astype(np.float64)
    local = (
        pa[None] + t[..., None] * (pb - pa)[None]
    )  # (V, 12, 3) in cells from the block's first cell
    count = np.maximum(crossing.sum(axis=1, keepdims=True), 1)
    mean = (local * crossing[..., None]).sum(axis=1) / count
    # Cell (i, j, k)'s centre is origin + cell·(i + 0.5, …); the block's first cell is corner − 1.
    return np.asarray(o + cell * (corners - 1 + 0.5 + mean))


def surface_mesh(
    free: BoolGrid,
    origin: npt.ArrayLike,
    cell: float,
    smoothing_iterations: int = 8,
    field: npt.NDArray[np.floating] | None = None,
    level: float = 1.0,
) -> tuple[FloatArray, IntArray]:
    """The smoothed boundary of ``free`` as (V, 3) float64 vertices, metres, {w}, and (T, 3)
    int32 triangles wound counter-clockwise seen from free space.

    With ``field`` (values at the cell centres; free where below ``level``) the vertices are
    placed by surface nets (``surface_net_vertices``) instead of on the staircase's corners,
    so that the smoothing only evens out the triangles. ``free`` must already be manifold
    (``make_manifold``) and clear of the grid's faces.
    """
    quads = boundary_quads(free)
    nx, ny, nz = free.shape
    # Compact the corner lattice to the corners in use (a table, not a sort: O(corners)).
    in_use = np.zeros((nx + 1) * (ny + 1) * (nz + 1), dtype=bool)
    in_use[quads.ravel()] = True
    used = np.flatnonzero(in_use)
    new_index = np.zeros(len(in_use), dtype=np.int64)
    new_index[used] = np.arange(len(used))
    q = new_index[quads]
    ijk = np.stack([used // ((ny + 1) * (nz + 1)), (used // (nz + 1)) % (ny + 1), used % (nz + 1)])
    vertices = np.asarray(origin, dtype=np.float64) + cell * ijk.T.astype(np.float64)
    # Smoothing over the squares' sides only: their diagonals would pull it askew. Each side
    # belongs to two squares, so every edge comes twice, which leaves the neighbours' mean
    # as it is.
    edges = np.concatenate([q[:, [0, 1]], q[:, [1, 2]], q[:, [2, 3]], q[:, [3, 0]]])
    if field is not None:
        vertices = surface_net_vertices(ijk.T.astype(np.int64), free, field, origin, cell, level)
    if smoothing_iterations:
        vertices = taubin_smooth(vertices, edges, smoothing_iterations)
    # Each square is split along its shorter diagonal: the two triangles then bend along the
    # fold the vertices' positions make, not across it.
    d02 = np.linalg.norm(vertices[q[:, 0]] - vertices[q[:, 2]], axis=1)
    d13 = np.linalg.norm(vertices[q[:, 1]] - vertices[q[:, 3]], axis=1)
    split02 = (d02 <= d13)[:, None]
    first = np.where(split02, q[:, [0, 1, 2]], q[:, [0, 1, 3]])
    second = np.where(split02, q[:, [0, 2, 3]], q[:, [1, 2, 3]])
    triangles = np.concatenate([first, second]).astype(np.int32)
    return vertices, triangles


def value_noise(
    shape: tuple[int, int, int],
    cell: float,
    spacing: float,
    rng: np.random.Generator,
) -> npt.NDArray[np.float32]:
    """Smooth noise in [−1, 1] on the centres of a grid of ``shape`` cells of side ``cell``.

    Uniform random values on a lattice of ``spacing`` metres, interpolated along each axis
    with smoothstep weights (C¹, never outside the lattice values' range). Separable, so it
    costs a few multiply-adds a cell.
    """
    mats = []
    for n in shape:
        x = (np.arange(n) + 0.5) * cell / spacing
        i0 = np.floor(x).astype(np.int64)
        f = x - i0
        w = f * f * (3.0 - 2.0 * f)
        m = np.zeros((n, int(i0.max()) + 2), dtype=np.float32)
        m[np.arange(n), i0] = 1.0 - w
        m[np.arange(n), i0 + 1] = w
        mats.append(m)
    lattice = rng.uniform(-1.0, 1.0, size=tuple(m.shape[1] for m in mats)).astype(np.float32)
    out = np.einsum("ia,abc->ibc", mats[0], lattice)
    out = np.einsum("jb,ibc->ijc", mats[1], out)
    return np.asarray(np.einsum("kc,ijc->ijk", mats[2], out), dtype=np.float32)
