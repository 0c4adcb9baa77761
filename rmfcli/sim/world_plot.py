"""Top and side views of worlds (matplotlib, Agg): obstacles, floor, spawn, waypoints,
trajectories.

The same drawing serves ``rmfcli worlds show --plot``, ``rmfcli worlds generate --plot`` and,
with flown trajectories, the evaluation plots. Everything is in {w}, metres: the top view seen
from above (x right, y up), the side view seen across the world's longer horizontal axis
(that axis right, z up).

Triangle meshes (``MeshSolid``) are drawn by what they bound. A closed mesh wound outwards
(positive volume: a prop, a boulder) is a solid like the primitives, its upward faces shaded by
height. A mesh wound inwards (negative volume: the rock around a tunnel, whose normals point
into the passage) bounds air: the view is filled with rock and the passage is drawn over it,
its floor seen from above (shaded by floor height), its whole outline seen from the side.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.sim.mesh import cylinder_mesh, obstacle_mesh, pyramid_vertices, world_extent
from rmfcli.sim.world import Box, Cylinder, MeshSolid, Obstacle, World

if TYPE_CHECKING:
    from matplotlib.axes import Axes

# Heights above this all get the darkest shade: a 10 m pillar and a 8 m wall read the same.
SHADE_TOP_M = 8.0
ROCK_COLOUR = "#a39e93"
AIR_COLOUR = "#f4f1e8"
# Faces of a cavity's mesh that count as floor in the top view: normal z above this.
FLOOR_NORMAL_Z = 0.3


def mesh_volume(mesh: MeshSolid) -> float:
    """Signed volume bounded by ``mesh``, m³: positive for a solid wound outwards, negative for
    air wound inwards (a tunnel's rock), by the divergence theorem over its triangles."""
    v = mesh.vertices[mesh.triangles]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def is_cavity(obstacle: Obstacle) -> bool:
    """Whether ``obstacle`` is a mesh that bounds air (the rock around passages)."""
    return isinstance(obstacle, MeshSolid) and mesh_volume(obstacle) < 0.0


def _hull(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(K, 2) convex hull of ``points`` (N, 2), counter-clockwise."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(points)
    except QhullError:  # all on a line: a cylinder seen end-on from the side, say
        return np.asarray(points)
    return np.asarray(points[hull.vertices])


def footprint(obstacle: Obstacle) -> npt.NDArray[np.float64]:
    """(K, 2) outline of ``obstacle`` seen from above, counter-clockwise, metres, {w}."""
    if isinstance(obstacle, Box):
        hx, hy = 0.5 * obstacle.size[0], 0.5 * obstacle.size[1]
        c, s = math.cos(math.radians(obstacle.yaw_deg)), math.sin(math.radians(obstacle.yaw_deg))
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        rot = np.array([[c, -s], [s, c]])
        return np.asarray(local @ rot.T + np.asarray(obstacle.center[:2]))
    if isinstance(obstacle, Cylinder):
        if not obstacle.vertical:  # a pipe or a cable: the hull of its two end circles
            v, _ = cylinder_mesh(obstacle, segments=24)
            return _hull(v[:, :2])
        a = np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False)
        return np.column_stack(
            [
                obstacle.center[0] + obstacle.radius * np.cos(a),
                obstacle.center[1] + obstacle.radius * np.sin(a),
            ]
        )
    if isinstance(obstacle, MeshSolid):
        return _hull(obstacle.vertices[:, :2])
    return np.asarray(pyramid_vertices(obstacle)[:4, :2])


def side_outline(obstacle: Obstacle, axis: int) -> npt.NDArray[np.float64]:
    """(K, 2) outline of ``obstacle`` seen from the side: coordinate ``axis`` (0 x, 1 y)
    right, z up, metres, {w}; the convex hull of its mesh (a mesh's own hull)."""
    v, _ = (
        obstacle_mesh(obstacle)
        if not isinstance(obstacle, Cylinder)
        else cylinder_mesh(obstacle, segments=24)
    )
    return _hull(v[:, [axis, 2]])


def _cylinder_half_z(cyl: Cylinder) -> float:
    """Half of a cylinder's vertical extent: its axis' share plus its end circles' tilt."""
    az = abs(cyl.axis[2])
    return 0.5 * cyl.height * az + cyl.radius * math.sqrt(max(0.0, 1.0 - az * az))


def top_height(obstacle: Obstacle) -> float:
    """Height of the obstacle's top, metres, {w}."""
    if isinstance(obstacle, Box):
        return obstacle.center[2] + 0.5 * obstacle.size[2]
    if isinstance(obstacle, Cylinder):
        return obstacle.center[2] + _cylinder_half_z(obstacle)
    if isinstance(obstacle, MeshSolid):
        return float(obstacle.vertices[:, 2].max())
    return obstacle.center[2] + obstacle.height


def bottom_height(obstacle: Obstacle) -> float:
    """Height of the obstacle's bottom, metres, {w} (an arch's beam floats above the floor)."""
    if isinstance(obstacle, Box):
        return obstacle.center[2] - 0.5 * obstacle.size[2]
    if isinstance(obstacle, Cylinder):
        return obstacle.center[2] - _cylinder_half_z(obstacle)
    if isinstance(obstacle, MeshSolid):
        return float(obstacle.vertices[:, 2].min())
    return obstacle.center[2]


def _triangle_samples(
    triangles: npt.NDArray[np.float64], step: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Points at most ``step`` apart over each of ``triangles`` (T, 3, k): (N, k) points and
    the (N,) index of the triangle each lies on."""
    edges = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2).max(axis=1)
    n_of = np.clip(np.ceil(edges / step), 1, 64).astype(np.int64)
    pts, owner = [], []
    for n in np.unique(n_of):
        idx = np.nonzero(n_of == n)[0]
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        w1, w2 = i[keep] / n, j[keep] / n
        w = np.stack([1.0 - w1 - w2, w1, w2], axis=1)  # (S, 3) barycentric weights
        tri = triangles[idx]
        pts.append(np.einsum("sv,tvk->tsk", w, tri).reshape(-1, tri.shape[2]))
        owner.append(np.repeat(idx, len(w)))
    return np.concatenate(pts), np.concatenate(owner)


class _Raster(NamedTuple):
    """An image over the axes' data limits: ``extent`` (left, right, bottom, top), metres."""

    shape: tuple[int, int]
    extent: tuple[float, float, float, float]
    pixel_m: float

    @classmethod
    def over(cls, lo: npt.ArrayLike, hi: npt.ArrayLike, pixels: int = 900) -> _Raster:
        lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        pixel = float(max(hi_ - lo_) / pixels)
        shape = tuple(math.ceil(s / pixel) + 1 for s in (hi_ - lo_)[::-1])
        return cls(
            (shape[0], shape[1]),
            (
                float(lo_[0]),
                float(lo_[0] + shape[1] * pixel),
                float(lo_[1]),
                float(lo_[1] + shape[0] * pixel),
            ),
            pixel,
        )

    def pixels(
        self, points: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(row, column) of the pixel under each of ``points`` (N, 2), metres."""
        col = np.clip(
            ((points[:, 0] - self.extent[0]) / self.pixel_m).astype(np.int64), 0, self.shape[1] - 1
        )
        row = np.clip(
            ((points[:, 1] - self.extent[2]) / self.pixel_m).astype(np.int64), 0, self.shape[0] - 1
        )
        return row, col


def _draw_image(ax: Axes, raster: _Raster, rgba: npt.NDArray[np.float64], zorder: float) -> None:
    ax.imshow(
        rgba,
        origin="lower",
        extent=raster.extent,
        interpolation="nearest",
        zorder=zorder,
        aspect="auto",
    )


def floor_shading(world: World) -> Any | None:
    """The colour mapping of the cavities' floor heights (for a colorbar), or None."""
    import matplotlib as mpl
    import matplotlib.cm as cm
    import matplotlib.colors as mcolors

    cavities = [o for o in world.obstacles if is_cavity(o)]
    if not cavities:
        return None
    lo = min(bottom_height(c) for c in cavities)
    hi = max(top_height(c) for c in cavities)
    norm = mcolors.Normalize(vmin=lo, vmax=max(hi, lo + 1.0))
    cmap = mcolors.ListedColormap(mpl.colormaps["YlOrBr"](np.linspace(0.05, 0.4, 64)))
    return cm.ScalarMappable(norm=norm, cmap=cmap)


def _draw_cavity_top(ax: Axes, mesh: MeshSolid, shading: Any, world: World) -> None:
    """The floor faces of a cavity seen from above, shaded by height (the highest floor over
    a pixel wins: a drift above another is seen over it), rasterised: a mine's 30,000 floor
    triangles as polygons take matplotlib seconds."""
    v = mesh.vertices[mesh.triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    nz = n[:, 2] / np.maximum(np.linalg.norm(n, axis=1), 1e-12)
    floor = v[nz > FLOOR_NORMAL_Z]
    if not len(floor):
        return
    lo, hi = world_extent(world)
    raster = _Raster.over(lo[:2] - 1.0, hi[:2] + 1.0)
    pts, _ = _triangle_samples(floor, 0.7 * raster.pixel_m)
    row, col = raster.pixels(pts[:, :2])
    height = np.full(raster.shape, -np.inf)
    np.maximum.at(height, (row, col), pts[:, 2])
    rgba = shading.to_rgba(np.where(np.isfinite(height), height, 0.0))
    rgba[..., 3] = np.isfinite(height)
    _draw_image(ax, raster, rgba, zorder=0.5)


def draw_world(ax: Axes, world: World, number_waypoints: bool = True) -> Any:
    """Draw ``world`` on ``ax``; returns the colour mapping of obstacle heights (for a colorbar)."""
    import matplotlib as mpl
    import matplotlib.cm as cm
    import matplotlib.colors as mcolors
    from matplotlib.patches import Polygon, Rectangle

    norm = mcolors.Normalize(vmin=0.0, vmax=SHADE_TOP_M)
    cmap = mpl.colormaps["Greys"]
    if world.floor_size is not None:
        sx, sy = world.floor_size
        ax.add_patch(
            Rectangle(
                (-0.5 * sx, -0.5 * sy),
                sx,
                sy,
                facecolor="#f4f1e8",
                edgecolor="#8a8170",
                linewidth=0.8,
                linestyle="--",
                zorder=0,
            )
        )
    cavities = [o for o in world.obstacles if isinstance(o, MeshSolid) and is_cavity(o)]
    if cavities:
        ax.set_facecolor(ROCK_COLOUR)
        shading = floor_shading(world)
        for c in cavities:
            _draw_cavity_top(ax, c, shading, world)
    # Higher tops drawn last, as seen from above; a part that floats (an arch's beam) is
    # hatched and translucent so that the opening under it stays visible.
    solids = [o for o in world.obstacles if not any(o is c for c in cavities)]
    for o in sorted(solids, key=top_height):
        floating = bottom_height(o) > 0.05
        shade = 0.25 + 0.75 * norm(min(top_height(o), SHADE_TOP_M))
        ax.add_patch(
            Polygon(
                footprint(o),
                closed=True,
                facecolor=cmap(shade),
                edgecolor="#303030",
                linewidth=0.4,
                alpha=0.55 if floating else 1.0,
                hatch="///" if floating else None,
                zorder=1,
            )
        )
    wp = world.waypoint_array()
    route = np.vstack([np.asarray(world.spawn)[None, :], wp])
    ax.plot(route[:, 0], route[:, 1], color="#12a4b6", linewidth=0.9, linestyle=":", zorder=2)
    ax.scatter(
        wp[:, 0],
        wp[:, 1],
        s=14,
        color="#12a4b6",
        edgecolor="#065c66",
        linewidth=0.4,
        zorder=3,
        label="waypoints",
    )
    ax.scatter(
        [world.spawn[0]],
        [world.spawn[1]],
        s=40,
        color="#d62728",
        edgecolor="black",
        linewidth=0.5,
        zorder=4,
        label="spawn",
    )
    if len(wp):
        # Above the spawn: a tour that ends where it began would hide the goal otherwise.
        ax.scatter(
            wp[-1:, 0],
            wp[-1:, 1],
            s=70,
            marker="*",
            color="#12a4b6",
            edgecolor="#065c66",
            linewidth=0.5,
            zorder=5,
            label="goal",
        )
    if number_waypoints:
        # One label per place: a route flown up and back down a branch visits it twice.
        places: dict[tuple[float, float], list[int]] = {}
        for i, p in enumerate(wp):
            places.setdefault((round(p[0], 1), round(p[1], 1)), []).append(i)
        for (x, y), idx in places.items():
            ax.annotate(
                ",".join(map(str, idx)),
                (x, y),
                xytext=(3, 3),
                textcoords="offset points",
                fontsize=5.5,
                color="#065c66",
                zorder=6,
            )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    lo, hi = world_extent(world)
    pad = 1.0
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    return cm.ScalarMappable(norm=norm, cmap=cmap)


def side_axis(world: World) -> int:
    """The horizontal axis a side view looks along: 0 (x) or 1 (y), the longer extent."""
    lo, hi = world_extent(world)
    return 0 if hi[0] - lo[0] >= hi[1] - lo[1] else 1


def draw_side(
    ax: Axes,
    world: World,
    axis: int,
    trajectories: Sequence[npt.ArrayLike] = (),
    colours: Sequence[str] = (),
) -> None:
    """Draw ``world`` seen from the side on ``ax``: coordinate ``axis`` (0 x, 1 y) right, z up.

    A cavity's passages are its triangles projected onto that plane (their union is the
    passage's outline); solids are their convex outlines, the spawn, waypoints and
    ``trajectories`` (each (T, 3), metres, {w}) their points.
    """
    import matplotlib.colors as mcolors
    from matplotlib.patches import Polygon

    lo, hi = world_extent(world)
    for o in world.obstacles:
        if is_cavity(o):
            assert isinstance(o, MeshSolid)
            ax.set_facecolor(ROCK_COLOUR)
            raster = _Raster.over(lo[[axis, 2]] - 1.0, hi[[axis, 2]] + 1.0)
            pts, _ = _triangle_samples(
                o.vertices[o.triangles][:, :, [axis, 2]], 0.7 * raster.pixel_m
            )
            air = np.zeros(raster.shape, dtype=bool)
            air[raster.pixels(pts)] = True
            rgba = np.zeros((*raster.shape, 4))
            rgba[air] = mcolors.to_rgba(AIR_COLOUR)
            _draw_image(ax, raster, rgba, zorder=0.5)
    if world.floor_size is not None:
        half = 0.5 * world.floor_size[axis]
        ax.add_patch(
            Polygon(
                [[-half, -0.1], [half, -0.1], [half, 0.0], [-half, 0.0]],
                closed=True,
                facecolor="#d8d2c0",
                edgecolor="#8a8170",
                linewidth=0.6,
                zorder=0.6,
            )
        )
    for o in world.obstacles:
        if is_cavity(o):
            continue
        ax.add_patch(
            Polygon(
                side_outline(o, axis),
                closed=True,
                facecolor="#6e6e6e",
                edgecolor="#303030",
                linewidth=0.4,
                alpha=0.8,
                zorder=1,
            )
        )
    wp = world.waypoint_array()
    route = np.vstack([np.asarray(world.spawn)[None, :], wp])
    ax.plot(route[:, axis], route[:, 2], color="#12a4b6", linewidth=0.9, linestyle=":", zorder=2)
    ax.scatter(
        wp[:, axis], wp[:, 2], s=12, color="#12a4b6", edgecolor="#065c66", linewidth=0.4, zorder=3
    )
    ax.scatter(
        [world.spawn[axis]],
        [world.spawn[2]],
        s=36,
        color="#d62728",
        edgecolor="black",
        linewidth=0.5,
        zorder=4,
    )
    if len(wp):
        ax.scatter(
            wp[-1:, axis],
            wp[-1:, 2],
            s=60,
            marker="*",
            color="#12a4b6",
            edgecolor="#065c66",
            linewidth=0.5,
            zorder=5,
        )
    for i, traj in enumerate(trajectories):
        t = np.asarray(traj, dtype=np.float64).reshape(-1, 3)
        colour = colours[i] if i < len(colours) else None
        ax.plot(t[:, axis], t[:, 2], color=colour, linewidth=1.0, zorder=7)
    pad = 1.0
    ax.set_xlim(lo[axis] - pad, hi[axis] + pad)
    ax.set_ylim(lo[2] - pad, hi[2] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{'xy'[axis]} [m]")
    ax.set_ylabel("z [m]")


def plot_world(
    world: World,
    path: str | os.PathLike[str],
    trajectories: Sequence[npt.ArrayLike] = (),
    labels: Sequence[str] = (),
    title: str | None = None,
    dpi: int = 110,
    width_in: float = 7.0,
    side_view: bool | None = None,
) -> Path:
    """Save a top view of ``world`` (and a side view under it) as a PNG at ``path``; returns
    the path.

    Args:
        trajectories: flown paths, each (T, 3) metres {w}, drawn as lines over the world.
        labels: one legend label per trajectory (default "trajectory i").
        title: the figure title (default: the world's name).
        side_view: add the side view (``draw_side``); None: when the world has a mesh.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if side_view is None:
        side_view = any(isinstance(o, MeshSolid) for o in world.obstacles)
    lo, hi = world_extent(world)
    span = np.maximum(hi - lo, 1.0)
    height_in = min(max(width_in * span[1] / span[0], 3.0), 9.0) + 0.6
    axis = side_axis(world)
    cavity = any(is_cavity(o) for o in world.obstacles)
    if side_view:
        # Both views at the scale the data width gives them (labels and colour bar aside),
        # so that the figure has no gap between them.
        data_in = width_in - 1.8
        top_in = min(data_in * (span[1] + 2.0) / (span[0] + 2.0), 9.0)
        side_in = min(max(data_in * (span[2] + 2.0) / (span[axis] + 2.0), 1.0), 6.0)
        height_in = top_in + side_in + 1.4
        fig, (ax, ax_side) = plt.subplots(
            2,
            1,
            figsize=(width_in, height_in),
            dpi=dpi,
            gridspec_kw={"height_ratios": [top_in + 0.5, side_in + 0.5]},
            layout="constrained",
        )
    else:
        fig, ax = plt.subplots(figsize=(width_in, height_in), dpi=dpi)
    try:
        mappable = draw_world(ax, world)
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        if side_view:
            draw_side(
                ax_side,
                world,
                axis,
                trajectories,
                [colours[(i + 2) % len(colours)] for i in range(len(trajectories))],
            )
            ax_side.set_title("side view", fontsize=8)
        for i, traj in enumerate(trajectories):
            t = np.asarray(traj, dtype=np.float64).reshape(-1, 3)
            label = labels[i] if i < len(labels) else f"trajectory {i}"
            ax.plot(
                t[:, 0],
                t[:, 1],
                color=colours[(i + 2) % len(colours)],
                linewidth=1.2,
                zorder=7,
                label=label,
            )
        ax.set_title(title if title is not None else world.name)
        ax.legend(loc="best", fontsize=7, framealpha=0.85)
        # In rock the clutter's tops (a doorway's wall reaches into the roof) say little; the
        # floor's height says which level a passage is on.
        if world.obstacles and not cavity:
            bar = fig.colorbar(mappable, ax=ax, shrink=0.7, pad=0.02)
            bar.set_label("obstacle top [m]", fontsize=7)
            bar.ax.tick_params(labelsize=6)
        floor_map = floor_shading(world)
        if floor_map is not None:
            bar = fig.colorbar(
                floor_map, ax=[ax, ax_side] if side_view else ax, shrink=0.6, pad=0.02
            )
            bar.set_label("rock floor [m]", fontsize=7)
            bar.ax.tick_params(labelsize=6)
        if not side_view:
            fig.tight_layout()
        out = Path(path)
        tmp = out.with_name(out.stem + ".tmp" + out.suffix)
        # Write then rename: an interrupted plot leaves no half-written PNG behind.
        fig.savefig(tmp, format="png", bbox_inches="tight")
        tmp.replace(out)
    finally:
        plt.close(fig)
    return out
