"""Commands of the simulator: ``demo`` and ``bench``."""

from __future__ import annotations

from pathlib import Path

import click

from rmfcli.cli import cli, user_errors


@cli.command()
@click.option(
    "--world", default="straight", show_default=True, help="Bundled world name or YAML file."
)
@click.option(
    "--record",
    "record_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("demo.rrd"),
    show_default=True,
    help="The rerun recording to write.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@user_errors
def demo(world: str, record_path: Path, seed: int) -> None:
    """Fly the potential-field baseline through a world and write a rerun recording."""
    import numpy as np

    from rmfcli.controllers import PotentialFieldController
    from rmfcli.flight import fly_episode
    from rmfcli.sim.env import RmfEnv
    from rmfcli.sim.mesh import world_mesh
    from rmfcli.sim.world_file import load_world
    from rmfcli.viz.rerun_log import RerunRecorder

    world_obj = load_world(world)
    env = RmfEnv(task="oa", world=world_obj)
    recorder = RerunRecorder(record_path, application="rmfcli-demo", features=env.config.features)
    ok = False
    try:
        recorder.log_world_mesh(*world_mesh(world_obj))
        recorder.log_waypoints(world_obj.waypoint_array())
        recorder.log_reference_path(np.vstack([world_obj.spawn, world_obj.waypoint_array()]))
        result = fly_episode(
            env, PotentialFieldController(env.config.features), seed=seed, recorder=recorder
        )
        ok = True
    finally:
        recorder.close(ok=ok)
        env.close()
    outcome = (
        "reached the goal" if result.success else ("collided" if result.collision else "timed out")
    )
    click.echo(
        f"potential field in {world}: {outcome}; waypoints {result.waypoints_reached}/"
        f"{result.waypoints_total}, {result.time_s:.1f} s, path {result.path_length_m:.1f} m, "
        f"min clearance {result.min_clearance_m:.2f} m"
    )
    click.echo(f"wrote {record_path} — open it with: rerun {record_path}")


@cli.command()
@click.option(
    "--out",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("docs/benchmarks.json"),
    show_default=True,
)
@click.option(
    "--markdown",
    "markdown_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("docs/benchmarks.md"),
    show_default=True,
)
@click.option("--quick", is_flag=True, help="Fewer repeats (for a smoke test).")
@user_errors
def bench(json_path: Path, markdown_path: Path, quick: bool) -> None:
    """Measure ray casting, features, environment and data speeds; write JSON and Markdown."""
    from rmfcli.bench import markdown, run_all, write

    result = run_all(quick=quick)
    write(result, json_path, markdown_path)
    click.echo(markdown(result))
