"""Commands on recorded data: ``inspect``, ``filter``, ``features`` and ``dataset mine``."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click

from rmfcli.commands import options as opt
from rmfcli.commands.base import cli, output_file, user_errors, warn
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


@contextmanager
def _progress(label: str) -> Iterator[Any]:
    """A rich progress bar on stderr; yields a ``(done, total)`` callback."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    with Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as bar:
        task = bar.add_task(label, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


@cli.command("inspect")
@click.argument("bag", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@poses_option
@click.option(
    "--write-poses",
    type=click.Path(path_type=Path),
    default=None,
    callback=output_file(".txt", ".tum"),
    help="Write the sensor's pose at every scan (the poses --poses picks; KISS-ICP's where "
    "it estimates them): KITTI for .txt, TUM for .tum.",
)
@CLOUD_TOPIC
@click.option("--pose-topic", default=None, help="Odometry/PoseStamped/TFMessage topic.")
@reader_options
@user_errors
def inspect_cmd(
    bag: Path,
    as_json: bool,
    poses_mode: str,
    write_poses: Path | None,
    cloud_topic: str | None,
    pose_topic: str | None,
    meta: Path | None,
    rate_hz: float | None,
    poses_file: Path | None,
) -> None:
    """Show what a recording holds: format, time span, topics, clouds, poses, path.

    BAG is a ROS 1 / ROS 2 bag or MCAP (PointCloud2 or raw Velodyne packets), an Ouster .pcap
    (metadata JSON beside it or --meta) or a folder of .pcd/.ply/.bin frames. Reads the index
    and a few small messages; it decodes every cloud only for --write-poses.
    """
    from rmfcli.bags.pipelines import inspect_source
    from rmfcli.bags.pipelines import write_poses as write_poses_file
    from rmfcli.outputs import check_distinct
    from rmfcli.sources import open_source

    check_distinct(reader_inputs(bag, meta, poses_file), {"--write-poses": write_poses})
    with open_source(bag, source_options(meta, rate_hz, poses_file)) as src:
        info = inspect_source(src, poses_mode)
        if write_poses is not None:
            with _progress("poses") as update:
                info["written"] = write_poses_file(
                    src,
                    write_poses,
                    poses_mode,
                    cloud_topic=cloud_topic,
                    pose_topic=pose_topic,
                    progress=update,
                )
    for line in [*info["warnings"], *info.get("written", {}).get("warnings", [])]:
        warn(line)
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    _print_inspect(info)


def _print_inspect(info: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    if info["synthetic"]:
        con.print(f"[bold yellow]SYNTHETIC DATA[/]: {info['note']}")
    elif info["note"]:
        con.print(info["note"])
    con.print(
        f"{info['file']}: [bold]{info['format']}[/], {info['duration_s']:.3f} s "
        f"({info['start_ns']} … {info['end_ns']} ns)"
    )
    table = Table("topic", "type", "messages")
    for t in info["topics"]:
        table.add_row(t["name"], t["type"], str(t["count"]))
    con.print(table)
    sensor = info.get("sensor")
    if sensor is not None and "mode" in sensor:
        con.print(
            f"sensor: {sensor['sensor']} (serial {sensor['serial']}, firmware "
            f"{sensor['firmware']}), mode {sensor['mode']}, profile {sensor['profile']}, "
            f"{sensor['beams']} beams; {sensor['frames']} frames "
            f"({sensor['complete_frames']} complete); metadata {sensor['metadata']}"
        )
    elif sensor is not None:
        con.print(
            f"frames: {sensor['frames']} .{sensor['kind']} files ({sensor['first_file']} … "
            f"{sensor['last_file']}), stamps from {sensor['stamps']}"
        )
    for c in info["clouds"]:
        if c.get("packets"):
            con.print(
                f"cloud {c['topic']} (frame {c.get('frame_id', '?')}): raw Velodyne packets of "
                f"a {c.get('model', '?')}, {c.get('return_mode', '?')} return, "
                f"{c.get('packets_per_scan', '?')} packets a scan, first scan "
                f"{c.get('first_valid_points', '?')} points"
                + (f" ({c['error']})" if "error" in c else "")
            )
            continue
        if "fields" in c and not c["fields"] and "sensor" in info:
            con.print(
                f"cloud {c['topic']} (frame {c['frame_id']}): {c['messages']} clouds, first "
                f"{c['first_valid_points']} valid points"
            )
            continue
        fields = " ".join(f"{f['name']}:{f['type']}@{f['offset']}" for f in c.get("fields", []))
        con.print(
            f"cloud {c['topic']} (frame {c.get('frame_id', '?')}): "
            f"{c.get('height', 0)} × {c.get('width', 0)} points, point_step "
            f"{c.get('point_step', '?')}, first scan {c.get('first_valid_points', '?')} valid; "
            f"fields {fields}"
        )
    p = info["poses"]
    if p.get("found"):
        con.print(f"poses: {p['source']}; body frame {p['body_frame']} in {p['world_frame']}")
    else:
        why = f" ({p['error']})" if "error" in p else ""
        body = f"; body frame {p['body_frame']}" if p.get("body_frame") else ""
        con.print(f"poses: none found{why}{body}")
    if "use" in p:
        con.print(f"poses used (--poses): {p['use']}")
    for line in p["tf"]:
        con.print(f"  tf {line}")
    path = info["path"]
    con.print(
        "path: "
        + (", ".join(f"{t['name']} ({t['type']}, {t['count']})" for t in path["topics"]) or "none")
    )
    if "written" in info:
        w = info["written"]
        con.print(
            f"wrote {w['poses']} of {w['scans']} poses ({w['format']}, {w['source']}) → "
            f"{w['output']}"
        )


@cli.command("filter")
@BAG_ARG
@SOR_K
@SOR_N
@SOR_SEM
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    callback=output_file(),
    help="Output bag (same format as BAG) or .npz; default ./<name>_sor<suffix>.",
)
@click.option(
    "--record",
    type=click.Path(path_type=Path),
    default=None,
    callback=output_file(".rrd"),
    help="Write a rerun .rrd.",
)
@click.option(
    "--json",
    "json_out",
    type=click.Path(path_type=Path),
    default=None,
    callback=output_file(),
    help="Write the summary as JSON.",
)
@click.option(
    "--workers",
    type=opt.WORKERS,
    default=None,
    help="Worker processes the SOR runs on, one core each [default: every core; 1 filters in "
    "this process, on one core]. The output is the same whatever the number.",
)
@CLOUD_TOPIC
@reader_options
@user_errors
def filter_cmd(
    bag: Path | None,
    sor_k: int,
    sor_n: float,
    sor_semantics: str,
    output: Path | None,
    record: Path | None,
    json_out: Path | None,
    workers: int | None,
    cloud_topic: str | None,
    meta: Path | None,
    rate_hz: float | None,
    poses_file: Path | None,
) -> None:
    """Statistical outlier removal on every cloud of BAG (default: the bundled mine dataset).

    Writes a bag of the same format with the filtered clouds and every other topic copied
    unchanged (or an .npz), and prints scans, points in, points kept and ms per scan. The SOR
    runs on every core (--workers); the output is the same, byte for byte, on any number.
    """
    from rmfcli.bags.pipelines import filter_bag
    from rmfcli.filtering import SorParams
    from rmfcli.outputs import check_distinct, write_json
    from rmfcli.sources import open_source, source_kind

    params = SorParams(k=sor_k, std_ratio=sor_n, semantics=sor_semantics)
    name = bag_name(bag)
    if output is None:
        stem = name.name[: -len(name.suffix)] if name.suffix else name.name
        # Clouds that were never PointCloud2 (pcap, frame files) can only go to .npz.
        suffix = name.suffix if source_kind(name) == "bag" else ".npz"
        output = Path(f"{stem}_sor{suffix}")
    check_distinct(
        reader_inputs(name, meta, poses_file),
        {"-o": output, "--record": record, "--json": json_out},
    )
    path = bag_or_bundled(bag)
    with (
        open_source(path, source_options(meta, rate_hz, poses_file)) as b,
        _progress("filter") as update,
    ):
        summary = filter_bag(
            b,
            params,
            output,
            cloud_topic=cloud_topic,
            record=record,
            workers=workers,
            progress=update,
        )
    if json_out is not None:
        write_json(json_out, summary)
    for line in summary["warnings"]:
        warn(line)
    pin, pk = summary["points_in"], summary["points_kept"]
    click.echo(
        f"{len(summary['scans'])} scans, {pin} points in, {pk} kept "
        f"({100 * pk / max(pin, 1):.1f} %), "
        f"{summary['ms_per_scan']:.1f} ms per scan ({summary['backend']}, one core each, "
        f"{summary['workers']} at once) → {summary['output']}"
    )
    if record is not None:
        click.echo(f"recording: {record}")


@cli.command("features")
@BAG_ARG
@SOR_K
@SOR_N
@SOR_SEM
@click.option("--no-filter", is_flag=True, help="Skip SOR.")
@click.option("--sectors", type=opt.SECTORS, default=8, show_default=True)
@click.option("--stacks", type=opt.STACKS, default=3, show_default=True)
@click.option(
    "--elevation",
    type=(opt.ELEVATION_DEG, opt.ELEVATION_DEG),
    default=(-22.5, 22.5),
    show_default=True,
    metavar="MIN MAX",
    help="Elevation band of the stacks, degrees.",
)
@click.option(
    "--max-range", type=opt.FEATURE_RANGE_M, default=20.0, show_default=True, help="Metres."
)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    required=True,
    callback=output_file(),
    help="OUT.csv or OUT.npz",
)
@CLOUD_TOPIC
@click.option(
    "--pose-topic", default=None, help="Odometry/PoseStamped/TFMessage topic for the poses."
)
@poses_option
@reader_options
@user_errors
def features_cmd(
    bag: Path | None,
    sor_k: int,
    sor_n: float,
    sor_semantics: str,
    no_filter: bool,
    sectors: int,
    stacks: int,
    elevation: tuple[float, float],
    max_range: float,
    output: Path,
    cloud_topic: str | None,
    pose_topic: str | None,
    poses_mode: str,
    meta: Path | None,
    rate_hz: float | None,
    poses_file: Path | None,
) -> None:
    """The recorded clouds as the body-frame feature stream a policy sees (SPEC §3).

    One row per scan: stamp_ns, d0 … d(N·K−1) and the robot's pose (x y z qx qy qz qw) where
    the bag has one. A .csv is a plain CSV with its metadata (frames, settings) in OUT.csv.json;
    an .npz holds both.
    """
    from rmfcli.bags.pipelines import bag_features, features_sidecar
    from rmfcli.features import FeatureParams
    from rmfcli.filtering import SorParams
    from rmfcli.outputs import check_distinct
    from rmfcli.sources import open_source

    params = FeatureParams(sectors, stacks, elevation[0], elevation[1], max_range)
    sor = None if no_filter else SorParams(k=sor_k, std_ratio=sor_n, semantics=sor_semantics)
    check_distinct(
        reader_inputs(bag_name(bag), meta, poses_file),
        {"-o": output, "-o's metadata": features_sidecar(output)},
    )
    path = bag_or_bundled(bag)
    with (
        open_source(path, source_options(meta, rate_hz, poses_file)) as b,
        _progress("features") as update,
    ):
        summary = bag_features(
            b,
            params,
            sor,
            output,
            cloud_topic=cloud_topic,
            pose_topic=pose_topic,
            poses_mode=poses_mode,
            progress=update,
        )
    for line in summary["warnings"]:
        warn(line)
    sidecar = f" (metadata: {summary['metadata']})" if summary["metadata"] else ""
    click.echo(
        f"{summary['scans']} scans → {summary['output']}{sidecar}; "
        f"body frame: {summary['body_frame_note']}; "
        f"poses: {summary['pose_source']} ({summary['poses_found']} of {summary['scans']})"
    )


@cli.group("dataset")
def dataset_group() -> None:
    """The bundled (synthetic) dataset."""


@dataset_group.command("mine")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    callback=output_file(),
    help="Where to write the bag (default: the cache under datasets/).",
)
@click.option("--seed", type=opt.SEED, default=0, show_default=True)
@click.option(
    "--duration",
    type=opt.DURATION_S,
    default=None,
    help="Seconds of flight [default: 30]; longer than the route's ~146 s lap flies it again.",
)
@click.option("--force", is_flag=True, help="Regenerate even if the cached bag exists.")
@user_errors
def dataset_mine_cmd(output: Path | None, seed: int, duration: float | None, force: bool) -> None:
    """Generate the SYNTHETIC room-and-pillar mine flight (ROS 1 bag), deterministic per seed."""
    from rmfcli.dataset import MineConfig, bundled_bag, generate_mine_bag

    if output is None and duration is None:
        path = bundled_bag(seed=seed, force=force, progress=lambda m: click.echo(m, err=True))
    else:
        cfg = (
            MineConfig(seed=seed)
            if duration is None
            else MineConfig(seed=seed, duration_s=duration)
        )
        path = output or Path(f"mine_seed{seed}.bag")
        generate_mine_bag(path, cfg)
    click.echo(f"SYNTHETIC mine flight: {path} ({path.stat().st_size / 1e6:.1f} MB)")
