"""``demo`` (a replay of the bundled flight, written to rerun) and ``bench``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from rmfcli.commands import options as opt
from rmfcli.commands.base import cli, output_file, user_errors


@cli.command()
@click.option(
    "--policy",
    "policy_path",
    type=opt.POLICY,
    default=None,
    help=f"Policy to fly: a file, or a shipped one by name ({opt.SHIPPED_POLICIES}) "
    "[default: oa, the shipped obstacle-avoidance policy].",
)
@click.option(
    "--record",
    "record_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("demo.rrd"),
    show_default=True,
    callback=output_file(".rrd"),
    help="The rerun recording to write.",
)
@user_errors
def demo(policy_path: Path | None, record_path: Path) -> None:
    """Replay the bundled (synthetic) mine flight with a policy and write a rerun recording.

    The same as `rmfcli replay --record demo.rrd`: the RMF flies its own dynamics against the
    recorded LiDAR scans, SOR-filtered (k 40, n 0.01), along the recorded planner path.
    """
    from rmfcli.commands.fly_commands import (
        _print_replay,
        default_controller,
        flown_name,
        fly_replay,
    )
    from rmfcli.dataset import bundled_bag_path
    from rmfcli.evaluate import controller_spec
    from rmfcli.filtering import SorParams
    from rmfcli.outputs import check_distinct
    from rmfcli.replay import ReplaySettings

    policy_path, controller = default_controller(policy_path, None)
    check_distinct(
        {"the bundled flight": bundled_bag_path(), "--policy": policy_path},
        {"--record": record_path},
    )
    spec = controller_spec(policy_path, controller)
    click.echo(
        "replaying the bundled mine flight (the first run filters every scan: about a minute)",
        err=True,
    )
    settings = ReplaySettings(sor=SorParams(), features=spec.features, decision_hz=spec.decision_hz)

    def choose(elevation: float | None) -> tuple[Any, str, dict[str, Any]]:
        flown = controller_spec(policy_path, controller, sensor_elevation_max_deg=elevation)
        return flown.make(), flown_name(flown), flown.provenance(None, None)

    result = fly_replay(
        None, None, flown_name(spec), settings, record_path=record_path, choose_controller=choose
    )
    _print_replay(result)
    click.echo(f"wrote {record_path} — open it with: rerun {record_path}")


@cli.command()
@click.option(
    "--out",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    callback=output_file(),
    help="Write every figure as JSON here (`make bench`: docs/benchmarks.json).",
)
@click.option(
    "--markdown",
    "markdown_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    callback=output_file(),
    help="Write the Markdown report here (`make bench`: docs/benchmarks.md).",
)
@click.option("--quick", is_flag=True, help="Fewer repeats (for a smoke test).")
@click.option(
    "--only",
    type=click.Choice(["parallel", "sor-workers", "closed-loop", "sources", "adversarial"]),
    default=None,
    help="Measure this section alone; its figures replace that section of the --out JSON "
    "(the others stay as they were measured) and the Markdown is written from the result.",
)
@user_errors
def bench(
    json_path: Path | None, markdown_path: Path | None, quick: bool, only: str | None
) -> None:
    """Measure ray casting, features, environment and data speeds; print the Markdown report.

    It writes files only where --out and --markdown say (their folders must exist), and
    nothing else beside the dataset cache.
    """
    from rmfcli.bench import markdown, run_all, write
    from rmfcli.outputs import check_distinct

    check_distinct({}, {"--out": json_path, "--markdown": markdown_path})
    if only is not None:
        from rmfcli.bench import measure_section
        from rmfcli.bench_parallel import merge_into

        section, rows = measure_section(only, quick)
        result = merge_into(json_path, only, section)
        if "raycasting" not in result:  # no whole report to merge into: this section alone
            write(result, json_path, None)
            click.echo("\n".join(rows))
            return
    else:
        result = run_all(quick=quick)
    write(result, json_path, markdown_path)
    click.echo(markdown(result))
