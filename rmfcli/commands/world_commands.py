"""Commands on worlds: ``worlds`` (list the bundled ones), ``worlds show NAME|FILE`` and
``worlds generate KIND`` (a tunnel, mine or shaft of rock, written as a world file)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from rmfcli.commands import options as opt
from rmfcli.commands.base import cli, output_file, user_errors

if TYPE_CHECKING:
    from rmfcli.sim.world import World


def route_length_m(world: World) -> float:
    """Length of the straight legs spawn → waypoint 0 → … → goal, metres."""
    from rmfcli.sim.course import route_length_m as length

    return length(world.spawn, world.waypoint_array())


def world_summary(world: World) -> dict[str, Any]:
    """The facts ``worlds show`` prints: counts by primitive, route, extent (metres, {w})."""
    import numpy as np

    from rmfcli.sim.clearance import world_distance
    from rmfcli.sim.mesh import world_extent
    from rmfcli.sim.world import MeshSolid

    lo, hi = world_extent(world)
    pts = np.vstack([np.asarray(world.spawn, dtype=np.float64)[None], world.waypoint_array()])
    clearance = world_distance(pts, world)
    counts = Counter(
        "mesh" if isinstance(o, MeshSolid) else type(o).__name__.lower() for o in world.obstacles
    )
    return {
        "name": world.name,
        "source": world.source,
        "obstacles": dict(sorted(counts.items())),
        "floor_m": list(world.floor_size) if world.floor_size is not None else None,
        "spawn_m": list(world.spawn),
        "waypoints": len(world.waypoints),
        "route_length_m": round(route_length_m(world), 2),
        "waypoint_z_m": [float(pts[1:, 2].min()), float(pts[1:, 2].max())],
        "spawn_clearance_m": round(float(clearance[0]), 3),
        "min_waypoint_clearance_m": round(float(clearance[1:].min()), 3),
        "extent_m": {
            "min": [round(float(v), 3) for v in lo],
            "max": [round(float(v), 3) for v in hi],
        },
    }


@cli.group("worlds", invoke_without_command=True)
@click.pass_context
@user_errors
def worlds_group(ctx: click.Context) -> None:
    """List the bundled worlds (the evaluation worlds of thesis §7.2).

    `rmfcli worlds show NAME|FILE` checks one world and prints its summary; any
    `--world` option takes the same names, or the path of a YAML world file (docs/worlds.md).
    """
    if ctx.invoked_subcommand is not None:
        return
    from rich.console import Console
    from rich.table import Table

    from rmfcli.sim.world_file import bundled_worlds, load_world

    table = Table(title="bundled worlds", title_justify="left")
    for col, justify in (
        ("name", "left"),
        ("primitives", "right"),
        ("waypoints", "right"),
        ("route [m]", "right"),
        ("floor [m]", "right"),
    ):
        table.add_column(col, justify=justify)  # type: ignore[arg-type]
    for name in bundled_worlds():
        world = load_world(name)
        floor = "—" if world.floor_size is None else "{:g} × {:g}".format(*world.floor_size)
        table.add_row(
            name,
            str(len(world.obstacles)),
            str(len(world.waypoints)),
            f"{route_length_m(world):.1f}",
            floor,
        )
    Console().print(table)


@worlds_group.command("show")
@click.argument("world")
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    callback=output_file(),
    help="Also save a top view of the world as this PNG.",
)
@click.option(
    "--lidar-profile",
    default="os1-64",
    show_default=True,
    help="LiDAR profile for the view from the spawn (os1-64, puck-lite).",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@user_errors
def show_cmd(world: str, plot_path: Path | None, lidar_profile: str, as_json: bool) -> None:
    """Check WORLD (a bundled name or a .yaml file) and print its summary.

    A bad world file is reported as one line naming the file, the line and the reason,
    and the command exits with status 2.
    """
    from rmfcli.outputs import check_distinct
    from rmfcli.sim.lidar_profiles import get_profile
    from rmfcli.sim.world_file import load_world, world_file_meshes

    profile = get_profile(lidar_profile)
    w = load_world(world)
    check_distinct(
        [
            ("WORLD", Path(world) if Path(world).is_file() else None),
            *(("WORLD's mesh", m) for m in world_file_meshes(world)),
        ],
        {"--plot": plot_path},
    )
    summary = world_summary(w)
    summary["lidar_at_spawn"] = spawn_view(w, profile.name)
    if plot_path is not None:
        from rmfcli.sim.world_plot import plot_world

        plot_world(w, plot_path)
        summary["plot"] = str(plot_path)
    if as_json:
        import json

        click.echo(json.dumps(summary, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"world {w.name}", title_justify="left", show_header=False)
    table.add_column("what")
    table.add_column("value")
    table.add_row("source", summary["source"] or "—")
    obstacles = summary["obstacles"]
    plural = {"box": "boxes", "cylinder": "cylinders", "pyramid": "pyramids", "mesh": "meshes"}
    kinds = ", ".join(f"{n} {plural[k] if n != 1 else k}" for k, n in obstacles.items())
    table.add_row("obstacles", f"{len(w.obstacles)} primitives" + (f" ({kinds})" if kinds else ""))
    table.add_row(
        "floor", "none" if w.floor_size is None else "{:g} × {:g} m at z = 0".format(*w.floor_size)
    )
    table.add_row(
        "spawn",
        "({:g}, {:g}, {:g}) m".format(*w.spawn)
        + f", {summary['spawn_clearance_m']:.2f} m from the nearest solid",
    )
    table.add_row(
        "waypoints",
        f"{summary['waypoints']}, z {summary['waypoint_z_m'][0]:g}–"
        f"{summary['waypoint_z_m'][1]:g} m, nearest solid "
        f"{summary['min_waypoint_clearance_m']:.2f} m",
    )
    table.add_row("route", f"{summary['route_length_m']:.1f} m (spawn → goal, straight legs)")
    lo, hi = summary["extent_m"]["min"], summary["extent_m"]["max"]
    table.add_row(
        "extent",
        ", ".join(f"{axis} {a:.1f}…{b:.1f}" for axis, a, b in zip("xyz", lo, hi, strict=True))
        + " m",
    )
    view = summary["lidar_at_spawn"]
    table.add_row(
        "LiDAR at spawn",
        f"{view['profile']}: {view['returns']} of {view['rays']} rays return, nearest "
        f"{view['nearest_m']:.2f} m",
    )
    if plot_path is not None:
        table.add_row("plot", str(plot_path))
    Console().print(table)


@worlds_group.command("generate")
@click.argument("kind")
@click.option(
    "--seed",
    type=opt.SEED,
    required=True,
    help="With KIND and --difficulty it fixes the world.",
)
@click.option(
    "--difficulty",
    type=opt.DIFFICULTY,
    default=0.5,
    show_default=True,
    help="0 (wide passages, no clutter) … 1 (narrower, much clutter).",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    callback=output_file(".yaml", ".yml"),
    help="The world file to write (.yaml); the rock's mesh goes beside it as a .ply.",
)
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    callback=output_file(".png"),
    help="Also save a top and a side view of the world as this PNG.",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@user_errors
def generate_cmd(
    kind: str, seed: int, difficulty: float, output: Path, plot_path: Path | None, as_json: bool
) -> None:
    """Generate a confined world of KIND (tunnel, mine or shaft) and write it to -o.

    Rock carved around passages with bends, junctions, rooms and raises, clutter that grows
    with --difficulty (hanging rocks, fallen blocks, props, pipes, cables, narrowings,
    doorways) and planner-like waypoints every 5–10 m (docs/worlds.md). The same KIND,
    --seed and --difficulty always give the same world; `rmfcli worlds show FILE` checks it.
    """
    from rmfcli.outputs import check_distinct, output_set
    from rmfcli.sim.generate import check_generate_args, generate
    from rmfcli.sim.world_file import world_files, write_world

    check_generate_args(kind, difficulty)
    # The rock's .ply beside -o cannot be the .png of --plot: only these two can clash.
    check_distinct({}, [("-o", output), ("--plot", plot_path)])
    g = generate(kind, seed, difficulty)
    files = world_files(g.world, output)
    # The world, its mesh and its plot as one set: all new, or (stopped, failed) all as before.
    with output_set([*files, *([plot_path] if plot_path is not None else [])]) as tmps:
        write_world(
            g.world,
            tmps[len(files) - 1],
            header=f"rmfcli worlds generate {kind} --seed {seed} --difficulty {difficulty:g}",
        )
        if plot_path is not None:
            from rmfcli.sim.world_plot import plot_world

            plot_world(g.world, tmps[-1], side_view=True)
    summary: dict[str, Any] = {
        "name": g.world.name,
        "kind": kind,
        "seed": seed,
        "difficulty": difficulty,
        "files": [str(f) for f in files],
        "rock_triangles": len(g.rock.triangles),
        "clutter": g.clutter,
        "waypoints": len(g.world.waypoints),
        "route_length_m": round(route_length_m(g.world), 2),
        "seconds": round(g.seconds, 3),
    }
    if plot_path is not None:
        summary["plot"] = str(plot_path)
    if as_json:
        import json

        click.echo(json.dumps(summary, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"world {g.world.name}", title_justify="left", show_header=False)
    table.add_column("what")
    table.add_column("value")
    table.add_row("files", ", ".join(summary["files"]))
    table.add_row("rock", f"{summary['rock_triangles']:,} triangles")
    placed = {k: n for k, n in g.clutter.items() if n and k != "removed"}
    table.add_row(
        "clutter", ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in placed.items()) or "none"
    )
    table.add_row(
        "waypoints",
        f"{summary['waypoints']}, {summary['route_length_m']:.1f} m (spawn → goal, straight legs)",
    )
    table.add_row("generated in", f"{g.seconds:.2f} s")
    if plot_path is not None:
        table.add_row("plot", str(plot_path))
    Console().print(table)


def spawn_view(world: World, profile: str) -> dict[str, Any]:
    """One scan of ``profile`` from the world's spawn (Open3D backend): what the RMF sees first."""
    import numpy as np

    from rmfcli.sim.lidar import Lidar

    lidar = Lidar(profile, "open3d")
    lidar.set_world(world)
    ranges = lidar.scan(np.asarray(world.spawn, dtype=np.float64), np.eye(3))
    lidar.close()
    hits = ranges[np.isfinite(ranges)]
    return {
        "profile": profile,
        "rays": len(ranges),
        "returns": len(hits),
        "nearest_m": float(hits.min()) if len(hits) else float("inf"),
    }
