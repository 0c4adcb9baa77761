"""``rmfcli map``: a voxel map of a recording, written as a mesh world the simulator flies."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from rmfcli.commands import options as opt
from rmfcli.commands.base import cli, flush_warnings, output_file, user_errors, warn
from rmfcli.commands.source_options import (
    BAG_ARG,
    CLOUD_TOPIC,
    SOR_K,
    SOR_N,
    SOR_SEM,
    bag_name,
    bag_or_bundled,
    poses_option,
    reader_inputs,
    reader_options,
    source_options,
)


@cli.command("map")
@BAG_ARG
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    callback=output_file(".yaml", ".yml"),
    help="OUT.yaml: the world file (`evaluate --world OUT.yaml`); its mesh goes beside it as "
    "OUT.ply, the voxel centroids (to look at) as OUT.points.ply.",
)
@click.option(
    "--voxel",
    "voxel_m",
    type=opt.VOXEL_M,
    default=0.1,
    show_default=True,
    help="Voxel side, metres.",
)
@CLOUD_TOPIC
@click.option("--pose-topic", default=None, help="Odometry / PoseStamped / TFMessage topic.")
@SOR_K
@SOR_N
@SOR_SEM
@click.option("--no-filter", is_flag=True, help="Map the scans unfiltered (no SOR).")
@click.option(
    "--waypoint-spacing",
    type=opt.WAYPOINT_SPACING_M,
    default=3.0,
    show_default=True,
    help="Metres between the world's waypoints along the recorded trajectory.",
)
@click.option(
    "--waypoints",
    "waypoint_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The world's waypoints from a file instead: one `x y z` a line, in the frame of the "
    "first sensor pose (as `replay --waypoints`).",
)
@click.option(
    "--fidelity-every",
    type=opt.FIDELITY_EVERY,
    default=1,
    show_default=True,
    help="Measure the fidelity at every n-th recorded pose.",
)
@click.option(
    "--no-cache", is_flag=True, help="Recompute the SOR masks instead of reading the cache."
)
@poses_option
@reader_options
@click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    callback=output_file(),
    help="Write the summary as JSON.",
)
@user_errors
def map_cmd(
    bag: Path | None,
    output: Path,
    voxel_m: float,
    cloud_topic: str | None,
    pose_topic: str | None,
    sor_k: int,
    sor_n: float,
    sor_semantics: str,
    no_filter: bool,
    waypoint_spacing: float,
    waypoint_file: Path | None,
    fidelity_every: int,
    no_cache: bool,
    poses_mode: str,
    meta: Path | None,
    rate_hz: float | None,
    poses_file: Path | None,
    json_path: Path | None,
) -> None:
    """A voxel map of a recording, written as a mesh world the simulator flies.

    The SOR-filtered scans, through their recorded poses, fill voxels; the voxels' surface,
    fitted to the points, is the world's mesh (spawn at the first sensor pose, waypoints
    along the recorded trajectory). The fidelity compares, at every recorded pose, the scan
    simulated in the map with the recorded one (docs/data.md, "Maps from recordings").
    Without BAG, the bundled (synthetic) mine flight.
    """
    from rmfcli.filtering import SorParams
    from rmfcli.mapping import map_file_names, map_recording
    from rmfcli.outputs import check_distinct

    mesh_path, points_path = map_file_names(output)
    check_distinct(
        [*reader_inputs(bag_name(bag), meta, poses_file), ("--waypoints", waypoint_file)],
        [
            ("-o", output),
            ("-o's mesh", mesh_path),
            ("-o's point cloud", points_path),
            ("--json", json_path),
        ],
    )
    sor = None if no_filter else SorParams(k=sor_k, std_ratio=sor_n, semantics=sor_semantics)
    path = bag_or_bundled(bag)
    summary = map_recording(
        path,
        output,
        voxel_m=voxel_m,
        sor=sor,
        topics=(cloud_topic, pose_topic),
        waypoint_spacing=waypoint_spacing,
        waypoint_file=waypoint_file,
        fidelity_every=fidelity_every,
        use_cache=not no_cache,
        poses_mode=poses_mode,
        options=source_options(meta, rate_hz, poses_file),
        warn=warn,
    )
    flush_warnings()
    if json_path is not None:
        from rmfcli.outputs import write_json
        from rmfcli.provenance import provenance

        # A map flies nothing: no policy, no layer, no seed — the code and its inputs.
        summary["provenance"] = provenance(
            policy=None, layer=None, seed=None, source=str(bag_name(bag))
        )
        write_json(json_path, summary)
    _print_summary(summary)
    if json_path is not None:
        click.echo(f"wrote {json_path}")


def _print_summary(s: dict[str, Any]) -> None:
    note = s.get("note")
    if note and str(note).upper().startswith("SYNTHETIC"):
        click.echo("SYNTHETIC DATA: the bundled mine flight is simulated")
    kind = "static sensor, " if s["static_sensor"] else ""
    click.echo(
        f"map of {s['source']}: {kind}{s['scans_mapped']} of {s['scans']} scans, "
        f"{s['points']:,} points → {s['voxels']:,} voxels of {s['voxel_m']:g} m"
    )
    m = s["mesh"]
    click.echo(
        f"mesh: {m['triangles']:,} triangles, {m['vertices']:,} vertices "
        f"({m['voxels']:,} voxels of {m['voxel_m']:g} m)"
    )
    n = len(s["waypoints"])
    click.echo(f"route: spawn {tuple(s['spawn'])}, {n} waypoint{'s' * (n != 1)} ({s['route']})")
    f = s["fidelity"]
    if f["points"]:
        err = f["range_error_m"]
        errors = (
            f"range error median {err['median']:.3f} m, p95 {err['p95']:.3f} m"
            if err["median"] is not None
            else "no ray met the map"
        )
        every = f", every {f['every']}th pose" if f["every"] > 1 else ""
        click.echo(
            f"fidelity ({f['scans']} scans{every}, {f['points']:,} points): "
            f"{100 * f['share_within_voxel']:.1f} % within {f['voxel_m']:g} m of a simulated "
            f"hit; {errors}; {100 * f['miss_share']:.2f} % of rays miss"
        )
    t = s["seconds"]
    click.echo(
        f"time: {t['total']:.1f} s (read and map {t['read_and_map']:.1f}, mesh {t['mesh']:.1f}, "
        f"fidelity {t['fidelity']:.1f}, write {t['write']:.1f})"
    )
    world, mesh, points = s["files"]
    click.echo(f"wrote {world} (world), {mesh} (mesh), {points} (voxel centroids)")
    if all(w == s["spawn"] for w in s["waypoints"]):
        # Its one waypoint is its spawn (a static sensor's): evaluate refuses it rather than
        # report a success on a 0 m path.
        click.echo(
            "no route to fly: the one waypoint is the spawn (a static sensor); give waypoints "
            "(rmfcli map --waypoints FILE) to fly it with rmfcli evaluate"
        )
    else:
        click.echo(f"fly it: rmfcli evaluate --world {world}")


__all__ = ["map_cmd"]
