"""Commands that fly: ``evaluate`` (the evaluation worlds) and ``replay`` (recorded LiDAR)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from rmfcli.commands import options as opt
from rmfcli.commands.base import cli, flush_warnings, output_file, output_folder, user_errors, warn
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
from rmfcli.suites import SUITES

if TYPE_CHECKING:
    from rmfcli.sim.lidar import LidarNoise

NOISE_KEYS = {key: field for key, (field, _) in opt.NOISE_LIMITS.items()}

POLICY = click.option(
    "--policy",
    "policy_path",
    type=opt.POLICY,
    default=None,
    help=f"A policy file from `rmfcli train`, or a shipped policy by name: {opt.SHIPPED_POLICIES}.",
)
CONTROLLER = click.option(
    "--controller",
    type=click.Choice(["potential-field", "vortex-field"]),
    default=None,
    help="Fly a non-learned baseline instead of a policy: the classic potential field, or "
    "the field with a vortex term around obstacles (training's expert).",
)
RECORD = click.option(
    "--record",
    "record_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    callback=output_file(".rrd"),
    help="Write a rerun recording (.rrd).",
)
JSON_OUT = click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    callback=output_file(),
    help="Write the full report as JSON.",
)
SAFETY_FILTER = click.option(
    "--safety-filter",
    type=click.Choice(["auto", "on", "off"]),
    default="auto",
    show_default=True,
    help="The safety layer, filter and detour (docs/flying.md): auto flies a policy behind the "
    "layer its file pins and a baseline without; on puts any controller behind it (a baseline "
    "behind today's defaults); off flies the bare controller.",
)
SAFETY_SET = click.option(
    "--safety-set",
    "safety_set",
    multiple=True,
    metavar="KEY=VALUE",
    help="Change one setting of the safety layer for this run (repeatable): a filter or detour "
    "setting (`policy info` lists them; filter.KEY / detour.KEY to be explicit), or "
    "detour=off. The report names the settings flown.",
)
CLOUD_EVERY = click.option(
    "--cloud-every",
    type=opt.CLOUD_EVERY,
    default=None,
    help="Log every n-th full cloud in the recording (default 10, i.e. 1 Hz; 1 logs them all: "
    "≈ 350 KB a 28,800-point frame).",
)


def parse_lidar_noise(text: str | None) -> LidarNoise:
    """``range=0.02,dropout=0.05,mist=0.01,mist-range=2`` (or the field names) → ``LidarNoise``."""
    from rmfcli.errors import ConfigError
    from rmfcli.sim.lidar import LidarNoise

    if not text:
        return LidarNoise()
    values: dict[str, float] = {}
    limits = {field: kind for field, kind in opt.NOISE_LIMITS.values()}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key = key.strip()
        name = NOISE_KEYS.get(key, key)
        if not sep or name not in limits:
            raise ConfigError(
                f"--lidar-noise {text!r}: expected KEY=VALUE pairs, keys "
                f"{', '.join(NOISE_KEYS)} (e.g. range=0.02,dropout=0.05)"
            )
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(f"--lidar-noise: {key}={value!r} is not a number") from None
        try:
            values[name] = limits[name].convert(number, None, None)
        except click.BadParameter as err:  # NaN, ±inf or out of its range
            raise ConfigError(f"--lidar-noise: {key}={value}: {err.message}") from None
    return LidarNoise(**values)


def _write_json(path: Path | None, data: Any) -> None:
    if path is None:
        return
    from rmfcli.outputs import finite, write_json

    write_json(path, finite(data))


def _console() -> Any:
    """A rich console; 110 columns when the output is a file or a pipe (rich's default of 80
    would cut the tables' figures short), the terminal's width otherwise."""
    from rich.console import Console

    con = Console()
    return con if con.is_terminal else Console(width=110)


def _fmt(value: Any, spec: str = ".2f") -> str:
    return "—" if value is None else format(value, spec)


# The evaluation table lists each world up to this many; a bigger suite shows its groups.
MAX_WORLD_ROWS = 12

# -- evaluate ---------------------------------------------------------------------------------


@cli.command()
@POLICY
@click.option(
    "--controller",
    type=click.Choice(["potential-field", "vortex-field", "privileged-expert"]),
    default=None,
    help="Fly a non-learned baseline instead of a policy: the classic potential field, the "
    "field with a vortex term around obstacles, or the privileged expert that knows the world "
    "(the confined stage's teacher: a ceiling, it reads no LiDAR).",
)
@click.option(
    "--world",
    "world_names",
    multiple=True,
    help="Bundled world name, YAML file, or `all` (the default without --suite); repeat for "
    "several.",
)
@click.option(
    "--suite",
    "suite_names",
    type=click.Choice(SUITES),
    multiple=True,
    help="A benchmark suite: `thesis` (the seven worlds) or `confined` (63 generated tunnels, "
    "mines and shafts on held-out seeds); reported per kind and difficulty too.",
)
@click.option("--episodes", type=opt.EPISODES, default=10, show_default=True)
@click.option("--seed", type=opt.SEED, default=0, show_default=True)
@click.option(
    "--spawn-jitter",
    type=opt.SPAWN_JITTER_M,
    default=0.2,
    show_default=True,
    help="Uniform jitter of the start per axis, metres.",
)
@click.option(
    "--lidar-noise",
    default=None,
    help="LiDAR corruption, e.g. range=0.02,dropout=0.05,mist=0.01 (metres / probabilities).",
)
@RECORD
@JSON_OUT
@click.option(
    "--plot",
    "plot_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    callback=output_folder,
    help="Write a top view per world with the flown trajectories into this folder.",
)
@CLOUD_EVERY
@click.option(
    "--collision-free-waypoints",
    "collision_free",
    is_flag=True,
    help="Fly waypoints inserted so that every leg keeps --waypoint-clearance from all solids "
    "(always on for a tracking policy, which has no LiDAR).",
)
@click.option(
    "--waypoint-clearance",
    type=opt.WAYPOINT_CLEARANCE_M,
    default=1.0,
    show_default=True,
    help="Clearance of the collision-free waypoints' legs, metres.",
)
@click.option(
    "--workers",
    type=opt.WORKERS,
    default=None,
    help="Episodes flown at once by worker processes on this machine [default: every core; "
    "1 flies them one after another in this process]. With --ray: the most at once.",
)
@click.option(
    "--ray",
    "ray_address",
    type=opt.RAY_ADDRESS,
    default=None,
    help="Fly the episodes as Ray tasks: auto joins the cluster `ray start` runs here, or "
    "starts a local one; HOST:PORT joins that head node (docs/flying.md).",
)
@SAFETY_FILTER
@SAFETY_SET
@user_errors
def evaluate(
    policy_path: Path | None,
    controller: str | None,
    world_names: tuple[str, ...],
    suite_names: tuple[str, ...],
    episodes: int,
    seed: int,
    spawn_jitter: float,
    lidar_noise: str | None,
    record_path: Path | None,
    json_path: Path | None,
    plot_dir: Path | None,
    cloud_every: int | None,
    collision_free: bool,
    waypoint_clearance: float,
    workers: int | None,
    ray_address: str | None,
    safety_filter: str,
    safety_set: tuple[str, ...],
) -> None:
    """Fly the evaluation worlds' waypoints in order and report per world and overall.

    A tracking policy (its file says so) flies collision-free waypoints: the world's, with
    waypoints inserted so that every leg keeps --waypoint-clearance from all solids.
    --collision-free-waypoints flies an obstacle-avoidance policy or the baseline on them too.

    With --record and several worlds, the first episode of each world goes to
    STEM-WORLD.rrd beside the given path.
    """
    from rmfcli.evaluate import (
        TASKS,
        ControllerSource,
        controller_spec,
        record_path_for,
        uses_collision_free_waypoints,
    )
    from rmfcli.evaluate import evaluate as run_evaluation
    from rmfcli.outputs import check_distinct
    from rmfcli.parallel import check_ray_address
    from rmfcli.sim.world_file import bundled_worlds, load_world, world_file_meshes

    if ray_address is not None:
        check_ray_address(ray_address)  # before any work: an unreachable cluster fails fast
    noise = parse_lidar_noise(lidar_noise)
    from rmfcli.suites import suite_worlds

    names: list[str] = []
    if not world_names and not suite_names:
        world_names = ("all",)
    for name in world_names:
        names += bundled_worlds() if name == "all" else [name]
    names = list(dict.fromkeys(names))
    worlds = [load_world(n) for n in names]
    groups: list[str] | None = None
    if suite_names:
        if "confined" in suite_names:
            click.echo("generating the confined suite's worlds", err=True)
        entries = [e for s in dict.fromkeys(suite_names) for e in suite_worlds(s)]
        known = {w.name for w in worlds}
        entries = [e for e in entries if e.world.name not in known]
        groups = ["world"] * len(worlds) + [e.group for e in entries]
        worlds += [e.world for e in entries]
    _check_routes(worlds)
    # Every output, the per-world recordings and top views (evaluate.py writes
    # PLOT_DIR/WORLD.png) included, checked against the inputs and each other before flying.
    check_distinct(
        [
            ("--policy", policy_path),
            *(("--world", n) for n in names if Path(n).is_file()),
            *(("--world's mesh", m) for n in names for m in world_file_meshes(n)),
        ],
        [
            *(
                ("--record", record_path_for(record_path, w.name, len(worlds) > 1))
                for w in worlds
                if record_path is not None
            ),
            *(("--plot", plot_dir / f"{w.name}.png") for w in worlds if plot_dir is not None),
            ("--json", json_path),
        ],
    )
    spec = controller_spec(
        policy_path, controller, tasks=TASKS, safety_filter=safety_filter, safety_set=safety_set
    )
    if uses_collision_free_waypoints(spec, collision_free):
        who = "a tracking policy has no LiDAR: it flies" if spec.task == "tracking" else "flying"
        click.echo(
            f"{who} collision-free waypoints (every leg ≥ {waypoint_clearance:g} m from any "
            "solid; planning them first)",
            err=True,
        )
    from rmfcli.parallel import cpu_count

    total = len(worlds) * episodes
    if ray_address is None:
        # More processes than episodes would only start and stop.
        workers = min(workers or cpu_count(), total)
        where = "in this process" if workers == 1 else f"on {workers} worker processes"
    else:
        workers = workers or 0
        where = f"on the Ray cluster at {ray_address}" + (f", {workers} at once" if workers else "")
    click.echo(f"flying {total} episode(s) {where}", err=True)
    with _progress_bar(total) as progress:
        report = run_evaluation(
            worlds,
            spec,
            episodes=episodes,
            seed=seed,
            lidar_noise=noise,
            spawn_jitter_m=spawn_jitter,
            record=record_path,
            plot_dir=plot_dir,
            cloud_every=cloud_every,
            progress=progress,
            collision_free=collision_free,
            waypoint_clearance_m=waypoint_clearance,
            groups=groups,
            workers=workers,
            ray_address=ray_address,
            source=ControllerSource.of(policy_path, controller, TASKS, safety_filter, safety_set),
        )
    _write_json(json_path, report)
    _print_evaluation(report)
    _warn_errors(report)
    for path in report["recordings"]:
        click.echo(f"wrote {path} — open it with: rerun {path}")
    for path in report["plots"]:
        click.echo(f"wrote {path}")
    if json_path is not None:
        click.echo(f"wrote {json_path}")


def _check_routes(worlds: list[Any]) -> None:
    """Refuse a world with nothing to fly — every waypoint within the goal radius of the spawn
    (the map of a static recording) — which would otherwise be reported as a success on a
    0.0 m path.

    Raises:
        WorldError: naming the world.
    """
    import numpy as np

    from rmfcli.errors import WorldError
    from rmfcli.rewards import RewardParams

    radius = RewardParams().delta_r_m
    for world in worlds:
        away = np.linalg.norm(world.waypoint_array() - np.asarray(world.spawn), axis=1)
        if len(away) and float(away.max()) < radius:
            raise WorldError(
                f"world {world.name} ({world.source or 'generated'}): every waypoint lies within "
                f"{radius:g} m of the spawn, so there is no route to fly (a map of a static "
                "recording?); give the world waypoints (`rmfcli map --waypoints FILE`)"
            )


@contextlib.contextmanager
def _progress_bar(total: int) -> Iterator[Callable[[str, int, int], None]]:
    """One bar on stderr for every episode of an evaluation, however many workers fly them:
    the ``progress(world, done, total)`` of ``rmfcli.evaluate.evaluate``. Where stderr is not
    a terminal (a log file), a line every tenth of the way instead of a redrawn bar."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    if not console.is_terminal:
        step = max(1, total // 10)

        def lines(world: str, done: int, n: int) -> None:
            if done and (done % step == 0 or done == n):
                click.echo(f"{done}/{n} episodes flown (last: {world})", err=True)

        yield lines
        return
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    )
    task = bar.add_task("episodes", total=total)
    with bar:
        yield lambda world, done, n: bar.update(task, completed=done, description=world)


def _warn_errors(report: dict[str, Any]) -> None:
    """One warning on stderr when episodes ended in an error (the controller failed, or the
    worker flying them died)."""
    failed = [
        (name, run)
        for name, world in report["worlds"].items()
        for run in world["runs"]
        if run["outcome"] == "error"
    ]
    if failed:
        name, run = failed[0]
        click.echo(
            f"rmfcli: warning: {len(failed)} episode(s) ended in an error (counted as "
            f"failures); the first, {name} seed {run['seed']}: {run['error']}",
            err=True,
        )


def _print_evaluation(report: dict[str, Any]) -> None:
    from rich import box
    from rich.table import Table

    waypoints = (
        f"collision-free waypoints (legs ≥ {report['waypoint_clearance_m']:g} m)"
        if report["waypoint_set"] == "collision-free"
        else "the worlds' waypoints"
    )
    table = Table(
        title=f"{report['controller']} ({report['task']}): {report['episodes']} episodes per "
        f"world, seed {report['seed']}, {waypoints}",
        title_justify="left",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
    )
    columns = ("world", "success", "coll.", "out", "err.", "wp", "time s", "path m", "dev. m")
    for col in (*columns, "clear. m", "ms"):
        table.add_column(col, justify="left" if col == "world" else "right")
    table.caption = (
        "success: episodes that reached the goal; coll.: collisions; out: left the world's "
        "extent; err.: the controller failed (raised, or a non-finite action; see --json); the "
        "rest timed out; wp: waypoints reached (mean); dev.: mean/max distance to the reference "
        "polyline; clear.: smallest LiDAR range; ms: one decision"
    )
    rows = list(report["worlds"].items())
    groups = list(report.get("groups", {}).items())
    if len(rows) > MAX_WORLD_ROWS and groups:  # a suite: its worlds are many, its groups say more
        rows = []
    rows += [*groups, ("overall", report["overall"])]
    for name, w in rows:
        wp = _fmt(w["waypoints_reached"], ".3g")
        if "waypoints_total" in w:
            wp += f"/{w['waypoints_total']}"
        table.add_row(
            f"[bold]{name}[/]" if name == "overall" else name,
            f"{w['successes']}/{w['episodes']}",
            str(w["collisions"]),
            str(w["out_of_bounds"]),
            str(w["errors"]),
            wp,
            _fmt(w["time_s"], ".1f"),
            _fmt(w["path_length_m"], ".1f"),
            f"{_fmt(w['mean_path_deviation'])}/{_fmt(w['max_path_deviation'])}",
            _fmt(w["min_clearance"]),
            _fmt(w["decision_ms"], ".3f"),
        )
    _console().print(table)


# -- replay -----------------------------------------------------------------------------------


@cli.command()
@BAG_ARG
@POLICY
@CONTROLLER
@CLOUD_TOPIC
@click.option("--pose-topic", default=None, help="Odometry / PoseStamped / TFMessage topic.")
@click.option("--path-topic", default=None, help="nav_msgs/Path or PoseArray topic.")
@SOR_K
@SOR_N
@SOR_SEM
@click.option("--no-filter", is_flag=True, help="Feed the scans unfiltered (no SOR).")
@click.option(
    "--waypoint-spacing",
    type=opt.WAYPOINT_SPACING_M,
    default=3.0,
    show_default=True,
    help="Metres between waypoints along the planner path or the recorded trajectory.",
)
@click.option(
    "--waypoints",
    "waypoint_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Waypoint file: one `x y z` a line, in the frame of the first sensor pose.",
)
@click.option(
    "--sync",
    type=click.Choice(["nearest-pose", "time"]),
    default="nearest-pose",
    show_default=True,
    help="Which scan the RMF sees: the one recorded nearest to it, or at the same time.",
)
@click.option(
    "--sectors", type=opt.SECTORS, default=None, help="s_pc sectors N (default: the policy's)."
)
@click.option(
    "--stacks", type=opt.STACKS, default=None, help="s_pc stacks K (default: the policy's)."
)
@click.option(
    "--elevation",
    type=(opt.ELEVATION_DEG, opt.ELEVATION_DEG),
    default=None,
    help="s_pc elevation band MIN MAX, degrees (default: the policy's).",
)
@click.option("--max-range", type=opt.FEATURE_RANGE_M, default=None, help="s_pc max range, m.")
@click.option(
    "--no-cache", is_flag=True, help="Recompute the SOR masks instead of reading the cache."
)
@click.option(
    "--sensor",
    type=click.Choice(["scans", "map"]),
    default=None,
    help="What the RMF senses: the recorded scans, or a simulated LiDAR in a map built from "
    "them [default: scans; map with --map].",
)
@click.option(
    "--map",
    "map_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Fly this map instead of building one: `rmfcli map`'s world file, or a PLY/OBJ/STL "
    "mesh in the recording's world frame.",
)
@click.option(
    "--lidar-profile",
    default=None,
    help="The simulated LiDAR of --sensor map (default: the policy's).",
)
@click.option(
    "--voxel",
    "voxel_m",
    type=opt.VOXEL_M,
    default=0.1,
    show_default=True,
    help="Voxel size of --sensor map's map, metres.",
)
@poses_option
@reader_options
@RECORD
@JSON_OUT
@CLOUD_EVERY
@SAFETY_FILTER
@SAFETY_SET
@user_errors
def replay(
    bag: Path | None,
    policy_path: Path | None,
    controller: str | None,
    cloud_topic: str | None,
    pose_topic: str | None,
    path_topic: str | None,
    sor_k: int,
    sor_n: float,
    sor_semantics: str,
    no_filter: bool,
    waypoint_spacing: float,
    waypoint_file: Path | None,
    sync: str,
    sectors: int | None,
    stacks: int | None,
    elevation: tuple[float, float] | None,
    max_range: float | None,
    no_cache: bool,
    sensor: str | None,
    map_file: Path | None,
    lidar_profile: str | None,
    voxel_m: float,
    poses_mode: str,
    meta: Path | None,
    rate_hz: float | None,
    poses_file: Path | None,
    record_path: Path | None,
    json_path: Path | None,
    cloud_every: int | None,
    safety_filter: str,
    safety_set: tuple[str, ...],
) -> None:
    """Fly the RMF's own dynamics against a recorded flight's LiDAR scans (SPEC §8).

    Without BAG, the bundled (synthetic) mine flight; without --policy or --controller, the
    shipped obstacle-avoidance policy (`--policy oa`), from any folder.
    """
    from rmfcli.outputs import check_distinct
    from rmfcli.sim.world_file import world_file_meshes

    policy_path, controller = default_controller(policy_path, controller)
    check_distinct(
        [
            *reader_inputs(bag_name(bag), meta, poses_file),
            ("--policy", policy_path),
            ("--waypoints", waypoint_file),
            ("--map", map_file),
            *(("--map's mesh", m) for m in (world_file_meshes(map_file) if map_file else [])),
        ],
        {"--record": record_path, "--json": json_path},
    )
    if sensor is None:
        sensor = "map" if map_file is not None else "scans"
    sor = None
    if not no_filter:
        from rmfcli.filtering import SorParams

        sor = SorParams(k=sor_k, std_ratio=sor_n, semantics=sor_semantics)
    from rmfcli.evaluate import controller_spec

    overrides: dict[str, Any] = {}
    if sectors is not None:
        overrides["sectors"] = sectors
    if stacks is not None:
        overrides["stacks"] = stacks
    if elevation is not None:
        overrides["elevation_min_deg"], overrides["elevation_max_deg"] = elevation
    if max_range is not None:
        overrides["max_range_m"] = max_range

    def spec_for(elevation: float | None) -> Any:
        return controller_spec(
            policy_path,
            controller,
            feature_overrides=overrides,
            safety_filter=safety_filter,
            safety_set=safety_set,
            sensor_elevation_max_deg=elevation,
        )

    # Checked now (a bad policy or --safety-set fails before the recording is read); a
    # bundle's variant is chosen once the recorded sensor's field is known.
    spec = spec_for(None)
    if lidar_profile is not None:
        if sensor != "map":
            raise click.BadParameter(
                "only --sensor map simulates a LiDAR", param_hint="--lidar-profile"
            )
        from rmfcli.sim.lidar_profiles import get_profile

        get_profile(lidar_profile)  # a one-line error naming the known profiles
    from rmfcli.replay import ReplaySettings

    settings = ReplaySettings(
        sor=sor,
        sync=sync,
        waypoint_spacing_m=waypoint_spacing,
        features=spec.features,
        decision_hz=spec.decision_hz,
        sensor=sensor,
        lidar_profile=lidar_profile or spec.lidar_profile,
        map_voxel_m=voxel_m,
        map_file=None if map_file is None else str(map_file),
    )

    def choose(elevation: float | None) -> tuple[Any, str, dict[str, Any]]:
        flown = spec_for(elevation) if elevation is not None else spec
        return flown.make(), flown_name(flown), flown.provenance(None, None)

    result = fly_replay(
        bag,
        None,
        flown_name(spec),
        settings,
        choose_controller=choose,
        waypoint_file=waypoint_file,
        topics=(cloud_topic, pose_topic, path_topic),
        record_path=record_path,
        json_path=json_path,
        cloud_every=cloud_every,
        use_cache=not no_cache,
        poses_mode=poses_mode,
        source_options=source_options(meta, rate_hz, poses_file),
    )
    _print_replay(result)
    if record_path is not None:
        click.echo(f"wrote {record_path} — open it with: rerun {record_path}")
    if json_path is not None:
        click.echo(f"wrote {json_path}")


def flown_name(spec: Any) -> str:
    """The report's name of what flew: a controller behind the layer is another controller,
    and a bundle's variant is named."""
    name = spec.name if spec.variant is None else f"{spec.name} ({spec.variant})"
    return name if spec.layer is None else f"{name} behind the safety layer"


def fly_replay(
    bag: Path | None, controller: Any, controller_name: str, settings: Any, **kwargs: Any
) -> dict[str, Any]:
    """``rmfcli.replay.replay`` with the bundled flight where no BAG is given, its warnings
    printed once it is done — none before an error it ends in (``replay`` and ``demo``)."""
    from rmfcli.replay import replay

    result = replay(
        bag_or_bundled(bag),
        controller,
        settings,
        controller_name=controller_name,
        warn=warn,
        **kwargs,
    )
    flush_warnings()
    return result


def default_controller(
    policy_path: Path | None, controller: str | None
) -> tuple[Path | None, str | None]:
    """What flies when neither ``--policy`` nor ``--controller`` is given: the shipped
    obstacle-avoidance policy (``rmfcli.policies``, installed with the package, so from any
    folder); the classic potential field, with a note, only where an installation lacks it."""
    from rmfcli.policies import DEFAULT, shipped_policy

    if policy_path is not None or controller is not None:
        return policy_path, controller
    default = shipped_policy(DEFAULT)
    if default.is_file():
        return default, None
    click.echo(
        f"rmfcli: note: the shipped policy {default} is missing from this installation; "
        "flying the potential-field baseline",
        err=True,
    )
    return None, "potential-field"


def _print_replay(r: dict[str, Any]) -> None:
    from rich.table import Table

    con = _console()
    if r.get("note") and str(r["note"]).upper().startswith("SYNTHETIC"):
        con.print("[bold yellow]SYNTHETIC DATA[/]: the bundled mine flight is simulated")
    table = Table(
        title=f"replay of {r['source']} — {r['controller']} ({r['reference']}, sync {r['sync']})",
        title_justify="left",
        show_header=False,
    )
    table.add_column("what")
    table.add_column("value", justify="right")
    if r["outcome"] == "error":
        outcome = "did not reach the goal: the controller failed"
    elif r["success"]:
        outcome = "reached the goal"
        if r["min_clearance"] is None:
            outcome += ", seeing no recorded point"
    else:
        outcome = "did not reach the goal"
    table.add_row(
        "waypoints reached", f"{r['waypoints_reached']}/{r['waypoints_total']} ({outcome})"
    )
    table.add_row("time", f"{r['time_s']:.1f} s (recording {r['recorded_s']:.1f} s)")
    table.add_row("path length", f"{r['path_length_m']:.1f} m")
    table.add_row(
        "distance to the reference path",
        f"mean {_fmt(r['mean_path_deviation'])} m, max {_fmt(r['max_path_deviation'])} m",
    )
    in_map = r.get("sensor") == "map"
    table.add_row(
        "smallest LiDAR range to the map" if in_map else "smallest distance to a recorded point",
        "— (no point seen)" if r["min_clearance"] is None else f"{r['min_clearance']:.3f} m",
    )
    times = ", ".join(f"{t:.1f}" for t in r["collision_times_s"][:8])
    more = " …" if len(r["collision_times_s"]) > 8 else ""
    table.add_row(
        "collisions with the map"
        if in_map
        else f"would-be collisions (< {r['collision_radius_m']} m)",
        f"{r['collisions']} steps" + (f" at {times}{more} s" if r["collisions"] else ""),
    )
    if in_map:
        m, f = r["map"], r["fidelity"]
        made = f"{m['file']}" if "file" in m else f"{m['voxels']:,} voxels of {m['voxel_m']:g} m"
        table.add_row(
            "map",
            f"{made}, {m['triangles']:,} triangles, {m['build_s']:.1f} s; "
            f"{m['lidar_profile']} simulated",
        )
        share = f["share_within_voxel"]
        table.add_row(
            "map fidelity (recorded points within a voxel of the map's scan)",
            "—" if share is None else f"{100 * share:.1f} %",
        )
    else:
        table.add_row("scans used / in the bag", f"{r['scans_used']}/{r['scans']}")
    if r["empty_scans"]:
        table.add_row(
            "scans with no valid point (used / in the bag)",
            f"{r['empty_scans_used']}/{r['empty_scans']}",
        )
    if r["sor_skipped_scans"]:
        table.add_row("scans too small for SOR (unfiltered)", str(r["sor_skipped_scans"]))
    table.add_row(
        "decision (features + controller)",
        f"{r['decision_ms']:.3f} ms",
    )
    sor = f", SOR of {r['scans_filtered_now']} scans {r['sor_s']:.1f} s" if r["sor_s"] else ""
    table.add_row(
        "wall time", f"{r['wall_s']:.2f} s (×{_fmt(r['speed_x_real_time'], '.1f')} real time{sor})"
    )
    con.print(table)


__all__ = ["evaluate", "fly_replay", "parse_lidar_noise", "replay"]
