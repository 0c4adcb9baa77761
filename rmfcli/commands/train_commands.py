"""``rmfcli train`` and ``rmfcli policy info``."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from rmfcli.commands import options as opt
from rmfcli.commands.base import cli, fail, output_file, output_folder, user_errors

if TYPE_CHECKING:
    from rmfcli.parallel import Failure
    from rmfcli.rl.config import TrainConfig
    from rmfcli.sweep import SweepRun


@cli.command()
@click.option(
    "--stage",
    default="1",
    show_default=True,
    metavar="N|A-B|all",
    help="Obstacle-avoidance stage 1–5 (5: confined space), a range such as 1-4 (the thesis' "
    "curriculum), or all (1-5); weights carry over from stage to stage.",
)
@click.option(
    "--task",
    default=None,
    type=click.Choice(["oa", "tracking"]),
    help="oa: obstacle avoidance (30 observations); tracking: the tracking controller (7). "
    "[default: oa]",
)
@click.option(
    "--controller",
    "old_task",
    default=None,
    hidden=True,
    type=click.Choice(["oa", "tracking"]),
    help="The old name of --task (kept for one release).",
)
@click.option(
    "--session",
    default=None,
    type=click.Choice(["1", "2", "all"]),
    help="Tracking session (with --task tracking); default all.",
)
@click.option(
    "--preset", default="default", show_default=True, type=click.Choice(["default", "thesis"])
)
@click.option("--steps", type=opt.STEPS, default=None, help="RL steps per stage.")
@click.option("--epochs", type=opt.EPOCHS, default=None, help="Epochs of 2,000 steps per stage.")
@click.option("--seed", type=opt.SEED, default=0, show_default=True)
@click.option(
    "--num-envs",
    type=opt.NUM_ENVS,
    default=None,
    help="Parallel environments (subprocesses).",
)
@click.option(
    "--demo-steps",
    type=opt.DEMO_STEPS,
    default=None,
    help="Expert transitions per stage (default preset).",
)
@click.option(
    "--eval-episodes",
    type=opt.EVAL_EPISODES,
    default=None,
    help="Evaluation episodes after each stage (default 100).",
)
@click.option(
    "--lidar-noise",
    default=None,
    help="Train with corrupted scans, e.g. range=0.02,dropout=0.05,mist=0.0002 (as evaluate).",
)
@click.option(
    "--lidar-profile",
    type=click.Choice(["os1-64", "os0-64", "puck-lite"]),
    default=None,
    help="Simulated LiDAR [default: os1-64]; os0-64 is the ±45° dome that sees a roof.",
)
@click.option(
    "--feature-elevation",
    default=None,
    metavar="MIN,MAX",
    help="Elevation band of the distance features, degrees [default: -22.5,22.5, the thesis']; "
    "-45,45 covers the os0-64 dome (docs/training.md).",
)
@click.option(
    "--checkpoint-steps",
    type=opt.STEPS,
    default=None,
    help="A resumable checkpoint every this many steps (default 10,000).",
)
@click.option(
    "--keep-buffer/--no-keep-buffer", default=None, help="Carry the replay buffer across stages."
)
@click.option(
    "--init",
    "init_policy",
    type=opt.POLICY,
    default=None,
    help=f"Start from this policy file's actor (or a shipped one's by name: {opt.SHIPPED_POLICIES}).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    callback=output_folder,
    help="Run folder (default runs/<task>-<preset>-<time>).",
)
@click.option(
    "--resume",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Continue a killed run from its last checkpoint.",
)
@click.option(
    "--print-config", is_flag=True, help="Print the fully resolved configuration as YAML and exit."
)
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option(
    "--seeds",
    type=opt.SEEDS,
    default=None,
    help="Train one independent run per seed (0-4, or 0,3,7), each in its own folder under "
    "--out, which also gets a summary over the seeds (sweep.json, sweep.md, curves.png).",
)
@click.option(
    "--set",
    "grid",
    multiple=True,
    metavar="KEY=V1,V2",
    help="With or without --seeds: cross these configuration values (dotted keys as in "
    "--print-config, e.g. algo.learning_rate=1e-3,3e-4); repeat for several keys.",
)
@click.option(
    "--workers",
    type=opt.WORKERS,
    default=None,
    help="Runs of a sweep trained at once on this machine [default: every core / --num-envs]; "
    "with --ray, the most at once.",
)
@click.option(
    "--ray",
    "ray_address",
    type=opt.RAY_ADDRESS,
    default=None,
    help="Train a sweep's runs as Ray tasks: auto (the cluster `ray start` runs here, else a "
    "local one) or HOST:PORT of a head node (docs/training.md).",
)
@user_errors
def train(
    stage: str,
    task: str | None,
    old_task: str | None,
    session: str | None,
    preset: str,
    steps: int | None,
    epochs: int | None,
    seed: int,
    num_envs: int | None,
    demo_steps: int | None,
    eval_episodes: int | None,
    lidar_noise: str | None,
    lidar_profile: str | None,
    feature_elevation: str | None,
    checkpoint_steps: int | None,
    keep_buffer: bool | None,
    init_policy: Path | None,
    out: Path | None,
    resume: Path | None,
    print_config: bool,
    no_progress: bool,
    seeds: tuple[int, ...] | None,
    grid: tuple[str, ...],
    workers: int | None,
    ray_address: str | None,
) -> None:
    """Train a controller in the simulator through the curriculum (SPEC §5–6).

    --task says what it learns: obstacle avoidance (oa, through --stage) or the tracking
    controller (tracking, through --session). (--controller, its old name, still works for
    now; in `evaluate` and `replay` --controller names a non-learned baseline.)
    """
    import yaml

    from rmfcli.errors import ConfigError
    from rmfcli.outputs import check_distinct
    from rmfcli.rl.train import resolved_config
    from rmfcli.rl.train import train as run_training

    task = _task(task, old_task)
    # --init is read, the run folder's policy.pt and config.yaml written: never one file.
    check_distinct(
        {"--init": init_policy},
        {}
        if out is None
        else {"--out's policy": out / "policy.pt", "--out's config": out / "config.yaml"},
    )
    sweep = seeds is not None or bool(grid)
    if not sweep and (workers is not None or ray_address is not None):
        raise ConfigError("--workers and --ray train a sweep: give --seeds or --set too")
    if sweep and (resume is not None or init_policy is not None):
        which = "--resume" if resume is not None else "--init"
        raise ConfigError(
            f"{which} is for one run; a sweep's runs resume one by one (rmfcli train --resume "
            "OUT/seed-S)"
        )

    if resume is not None:
        results = run_training(
            None, resume, resume=True, log=click.echo, show_progress=not no_progress
        )
        _summary(results, resume)
        return
    if steps is not None and epochs is not None:
        raise ConfigError("give --steps or --epochs, not both")
    if task == "oa":
        if session is not None:
            raise ConfigError(
                "--session is for --task tracking; use --stage for obstacle avoidance"
            )
        stages = _stages(stage)
    else:
        stages = (1, 2) if session in (None, "all") else (int(session),)
    from dataclasses import replace

    from rmfcli.rl.config import preset_config

    cfg = preset_config(
        preset,
        "oa" if task == "oa" else "tracking",
        stages,
        steps=epochs * 2000 if epochs is not None else steps,
        seed=seed,
        num_envs=num_envs,
        eval_episodes=eval_episodes,
        checkpoint_steps=checkpoint_steps,
        lidar_noise=_noise_dict(lidar_noise),
        keep_buffer=keep_buffer,
        lidar_profile=lidar_profile,
        features=_elevation_band(feature_elevation),
    )
    if demo_steps is not None:
        cfg = replace(cfg, expert=replace(cfg.expert, demo_steps=demo_steps))
    if sweep:
        _sweep(cfg, seeds or (seed,), grid, out, workers, ray_address, print_config, preset)
        return
    if print_config:
        click.echo(yaml.safe_dump(resolved_config(cfg), sort_keys=False), nl=False)
        return
    out = out or Path("runs") / f"{task}-{preset}-{time.strftime('%Y%m%d-%H%M%S')}"
    click.echo(f"training into {out} (resume with: rmfcli train --resume {out})")
    results = run_training(
        cfg, out, init_policy=init_policy, log=click.echo, show_progress=not no_progress
    )
    _summary(results, out)


def _sweep(
    cfg: TrainConfig,
    seeds: tuple[int, ...],
    grid: tuple[str, ...],
    out: Path | None,
    workers: int | None,
    ray_address: str | None,
    print_config: bool,
    preset: str,
) -> None:
    """``--seeds`` / ``--set``: plan every run (each configuration checked before any
    trains), train them (``rmfcli.sweep``), print the summary."""
    import yaml

    from rmfcli.parallel import Failure
    from rmfcli.rl.train import resolved_config
    from rmfcli.sweep import parse_grid, plan, run_sweep

    runs = plan(cfg, seeds, parse_grid(grid))
    if ray_address is not None and not print_config:
        from rmfcli.parallel import check_ray_address

        check_ray_address(ray_address)  # before any work: an unreachable cluster fails fast
    if print_config:
        for run in runs:
            click.echo(f"# {run.name}")
            click.echo(yaml.safe_dump(resolved_config(run.config), sort_keys=False), nl=False)
        return
    out = out or Path("runs") / f"{cfg.controller}-{preset}-sweep-{time.strftime('%Y%m%d-%H%M%S')}"
    where = f"Ray at {ray_address}" if ray_address else "worker processes on this machine"
    click.echo(f"training {len(runs)} run(s) into {out}/ on {where}")

    def finished(run: SweepRun, outcome: dict[str, Any] | Failure) -> None:
        if isinstance(outcome, Failure):
            click.echo(f"{run.name}: FAILED — {outcome.message}", err=True)
            return
        stages = ", ".join(
            f"stage {st['stage']} {st['evaluation']['success_rate']:.0%} success"
            for st in outcome["stages"]
            if "success_rate" in st["evaluation"]
        )
        click.echo(
            f"{run.name}: done in {outcome['wall_s'] / 60:.1f} min ({stages or 'no evaluation'})"
        )

    summary = run_sweep(runs, out, workers=workers, ray_address=ray_address, on_done=finished)
    for point, p in summary["points"].items():
        for stage, st in p["stages"].items():
            sr, cr = st["success_rate"], st["collision_rate"]
            if sr["mean"] is None:
                continue
            click.echo(
                f"{point + ': ' if point else ''}stage {stage} over {len(st['seeds'])} seed(s): "
                f"success {sr['mean']:.1%} ± {sr['std']:.1%} (min {sr['min']:.0%}), collisions "
                f"{cr['mean']:.1%} ± {cr['std']:.1%}"
            )
    curves = out / "curves.png"
    click.echo(
        f"summary: {out / 'sweep.md'}, {out / 'sweep.json'}"
        + (f"; curves: {curves}" if curves.is_file() else "; no learning curves (no epoch logged)")
    )
    if summary["failed"]:
        # Not a usage error (2): the summary of the others is written; exit 1 says "not all".
        fail(f"{summary['failed']} of {summary['runs']} runs failed (see above)", code=1)


def _stages(text: str) -> tuple[int, ...]:
    """``--stage`` as the stages to run in order: ``3``, ``1-4`` or ``all`` (1 to 5)."""
    from rmfcli.errors import ConfigError
    from rmfcli.sim.stages import STAGES

    first, last = min(STAGES), max(STAGES)
    lo, _, hi = (f"{first}-{last}" if text == "all" else text).partition("-")
    try:
        a, b = int(lo), int(hi or lo)
    except ValueError:
        a = b = 0
    if not first <= a <= b <= last:
        raise ConfigError(
            f"--stage {text!r}: give a stage {first}–{last}, a range such as 1-4, or all"
        )
    return tuple(range(a, b + 1))


def _elevation_band(text: str | None) -> dict[str, float] | None:
    """``--feature-elevation MIN,MAX`` as ``FeatureParams`` fields (checked there)."""
    from rmfcli.errors import ConfigError

    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(
            f"--feature-elevation {text!r}: give two numbers of degrees, e.g. -45,45"
        ) from None
    from rmfcli.features import FeatureParams

    try:
        FeatureParams(elevation_min_deg=lo, elevation_max_deg=hi)
    except ConfigError as err:
        raise ConfigError(f"--feature-elevation {text!r}: {err}") from None
    return {"elevation_min_deg": lo, "elevation_max_deg": hi}


def _task(task: str | None, old_task: str | None) -> str:
    """``--task``, or its old name ``--controller`` with a note on stderr; ``oa`` by default."""
    from rmfcli.errors import ConfigError

    if old_task is None:
        return task or "oa"
    click.echo(
        f"rmfcli: note: `train --controller {old_task}` is now `train --task {old_task}`; "
        "--controller will go in a later release (it names a baseline in evaluate and replay)",
        err=True,
    )
    if task is not None and task != old_task:
        raise ConfigError(f"--task {task} and --controller {old_task} disagree; give --task only")
    return old_task


def _noise_dict(text: str | None) -> dict[str, float] | None:
    if text is None:
        return None
    from dataclasses import asdict

    from rmfcli.commands.fly_commands import parse_lidar_noise

    return asdict(parse_lidar_noise(text))


def _summary(results: list, out: Path) -> None:
    for r in results:
        ev = r.evaluation
        word = "session" if r.controller == "tracking" else "stage"
        if "success_rate" in ev:
            click.echo(
                f"{word} {r.stage}: success {ev['success_rate']:.0%}, collisions {ev['collision_rate']:.0%} "
                f"over {ev['episodes']} episodes → {r.policy_path}"
            )
    curves = out / "curves.png"
    click.echo(
        f"policy: {out / 'policy.pt'}"
        + (
            f"; learning curves: {curves}"
            if curves.is_file()
            else "; no learning curves (no epoch logged)"
        )
    )


@cli.group()
def policy() -> None:
    """Inspect policy files."""


@policy.command(
    "extract",
    help="Write one variant of a policy bundle (`policy info` lists them) as a policy file of "
    "its own: to train from it (`train --init`) or fly it alone.\n\n"
    f"PATH is a policy file, or a shipped policy's name: {opt.SHIPPED_POLICIES}.",
)
@click.argument("path", type=opt.POLICY)
@click.option("--variant", "variant", required=True, help="The variant's name.")
@click.option(
    "-o",
    "--out",
    "out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    callback=output_file(".pt"),
    help="The policy file to write.",
)
@user_errors
def policy_extract(path: Path, variant: str, out: Path) -> None:
    from rmfcli.outputs import check_distinct
    from rmfcli.rl.policy_file import extract_variant

    check_distinct({"PATH": path}, {"--out": out})
    extract_variant(path, variant, out)
    click.echo(f"wrote {out} (variant {variant} of {path})")


@policy.command(
    "info",
    help="Print a policy file's metadata: observation layout, features, LiDAR, training.\n\n"
    f"PATH is a policy file, or a shipped policy's name: {opt.SHIPPED_POLICIES}.",
)
@click.argument("path", type=opt.POLICY)
@click.option("--json", "as_json", is_flag=True, help="Print the metadata as JSON.")
@user_errors
def policy_info(path: Path, as_json: bool) -> None:
    from rmfcli.outputs import check_inputs
    from rmfcli.rl.policy_file import load_policy

    check_inputs({"PATH": path})
    pol = load_policy(path)
    meta = pol.metadata
    if as_json:
        click.echo(json.dumps(meta, indent=2))
        return
    f = meta["features"]
    click.echo(f"{path}: {meta['task']} controller, {meta['observation_size']} observations")
    click.echo(f"  observation  {' + '.join(meta['observation_layout'])}")
    click.echo(
        f"  features     {f['sectors']} sectors × {f['stacks']} stacks, elevation "
        f"{f['elevation_min_deg']}…{f['elevation_max_deg']}°, max range {f['max_range_m']} m"
    )
    click.echo(f"  LiDAR        {meta['lidar_profile']}, decisions at {meta['decision_hz']} Hz")
    click.echo(f"  action       [-1, 1]³ × {meta['action_scale_mps2']} m/s², world frame")
    from rmfcli.provenance import sha256_of
    from rmfcli.rl.policy_file import layer_of

    click.echo(f"  sha256       {sha256_of(path)}")
    layer = layer_of(meta, str(path))
    pinned = (
        "pinned in the file"
        if meta.get("safety_layer") is not None
        else ("an older file's settings over today's defaults")
    )
    if layer is None:
        click.echo("  safety layer none: flies bare (--safety-filter on adds today's defaults)")
    else:
        click.echo(
            f"  safety layer ({pinned}, at {meta['decision_hz']} Hz and ±{meta['action_scale_mps2']:g} m/s²)"
        )
        for group, settings in layer.to_dict().items():
            click.echo(
                f"    {group:<7} "
                + (
                    "off"
                    if settings is None
                    else ", ".join(
                        f"{k} {str(v).lower() if isinstance(v, bool) else format(v, 'g')}"
                        for k, v in settings.items()
                    )
                )
            )
    for entry in meta.get("variants") or []:
        click.echo(
            f"  variant      {entry.get('name')} (stage {entry.get('stage')}) flies a sensor whose "
            f"field ends below {entry.get('sensor_elevation_below_deg')}°; "
            f"{meta.get('variant', 'the main actor')} flies the rest"
        )
    click.echo(
        f"  training     preset {meta['preset']}, stage {meta['stage']}, {meta['steps']} steps, seed {meta['seed']}"
    )
    click.echo("  versions     " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()))
