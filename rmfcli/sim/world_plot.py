"""Top views of worlds (matplotlib, Agg): obstacles, floor, spawn, waypoints, trajectories.

The same drawing serves ``rmfcli worlds show --plot`` and, with flown trajectories, the
evaluation plots. Everything is in {w}, metres, seen from above (x right, y up).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from rmfcli.sim.mesh import pyramid_vertices
from rmfcli.sim.world import Box, Cylinder, Obstacle, World

if TYPE_CHECKING:
    from matplotlib.axes import Axes

# Heights above this all get the darkest shade: a 10 m pillar and a 8 m wall read the same.
SHADE_TOP_M = 8.0


def footprint(obstacle: Obstacle) -> npt.NDArray[np.float64]:
    """(K, 2) outline of ``obstacle`` seen from above, counter-clockwise, metres, {w}."""
    if isinstance(obstacle, Box):
        hx, hy = 0.5 * obstacle.size[0], 0.5 * obstacle.size[1]
        c, s = math.cos(math.radians(obstacle.yaw_deg)), math.sin(math.radians(obstacle.yaw_deg))
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        rot = np.array([[c, -s], [s, c]])
        return np.asarray(local @ rot.T + np.asarray(obstacle.center[:2]))
    if isinstance(obstacle, Cylinder):
        a = np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False)
        return np.column_stack(
            [
                obstacle.center[0] + obstacle.radius * np.cos(a),
                obstacle.center[1] + obstacle.radius * np.sin(a),
            ]
        )
    return np.asarray(pyramid_vertices(obstacle)[:4, :2])


def top_height(obstacle: Obstacle) -> float:
    """Height of the obstacle's top, metres, {w}."""
    if isinstance(obstacle, Box):
        return obstacle.center[2] + 0.5 * obstacle.size[2]
    if isinstance(obstacle, Cylinder):
        return obstacle.center[2] + 0.5 * obstacle.height
    return obstacle.center[2] + obstacle.height


def bottom_height(obstacle: Obstacle) -> float:
    """Height of the obstacle's bottom, metres, {w} (an arch's beam floats above the floor)."""
    if isinstance(obstacle, Box):
        return obstacle.center[2] - 0.5 * obstacle.size[2]
    if isinstance(obstacle, Cylinder):
        return obstacle.center[2] - 0.5 * obstacle.height
    return obstacle.center[2]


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
    # Higher tops drawn last, as seen from above; a part that floats (an arch's beam) is
    # hatched and translucent so that the opening under it stays visible.
    for o in sorted(world.obstacles, key=top_height):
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
    lo, hi = world.extent()
    pad = 1.0
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    return cm.ScalarMappable(norm=norm, cmap=cmap)


def plot_world(
    world: World,
    path: str | os.PathLike[str],
    trajectories: Sequence[npt.ArrayLike] = (),
    labels: Sequence[str] = (),
    title: str | None = None,
    dpi: int = 110,
    width_in: float = 7.0,
) -> Path:
    """Save a top view of ``world`` as a PNG at ``path``; returns the path.

    Args:
        trajectories: flown paths, each (T, 3) metres {w}, drawn as lines over the world.
        labels: one legend label per trajectory (default "trajectory i").
        title: the figure title (default: the world's name).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = world.extent()
    span = np.maximum(hi[:2] - lo[:2], 1.0)
    height_in = min(max(width_in * span[1] / span[0], 3.0), 9.0) + 0.6
    fig, ax = plt.subplots(figsize=(width_in, height_in), dpi=dpi)
    try:
        mappable = draw_world(ax, world)
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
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
        if world.obstacles:
            bar = fig.colorbar(mappable, ax=ax, shrink=0.7, pad=0.02)
            bar.set_label("obstacle top [m]", fontsize=7)
            bar.ax.tick_params(labelsize=6)
        fig.tight_layout()
        out = Path(path)
        tmp = out.with_name(out.stem + ".tmp" + out.suffix)
        # Write then rename: an interrupted plot leaves no half-written PNG behind.
        fig.savefig(tmp, format="png", bbox_inches="tight")
        tmp.replace(out)
    finally:
        plt.close(fig)
    return out
