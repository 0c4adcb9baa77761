"""Training sweeps: independent runs over seeds and a small grid of configuration values.

``rmfcli train --seeds 0-4 --set algo.learning_rate=1e-3,3e-4`` plans one run per seed and
grid point (``plan``), trains each in its own worker process or Ray task
(``rmfcli.parallel.run_tasks``) and writes the sweep folder::

    <out>/seed-S/                      one run per seed (no --set), the layout of rmfcli.rl.train
    <out>/KEY=V[,KEY=V]/seed-S/        one per grid point and seed (with --set)
    <out>/sweep.json                   per grid point and stage: success and collision rate
                                       (mean ± std, min over seeds), wall time; failed runs
    <out>/sweep.md                     the same as tables
    <out>/curves.png                   learning curves, mean and spread over seeds

A run writes its folder where its worker runs; on a Ray cluster without a shared disk that is
the worker's machine, so each task also sends back its small files (configuration, epochs,
evaluations, policies, curves), which are written into the sweep folder here when the run's
folder is not (``_land``). The summary is made from what the tasks sent back, so it is whole
either way. A run that failed (its worker died, or training raised) is listed with its seed and
why; the summary's means are over the runs that finished, and it says how many did.
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import math
import socket
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from rmfcli.errors import ConfigError
from rmfcli.parallel import Done, Failure, cpu_count, run_tasks
from rmfcli.rl.config import TrainConfig, config_from_dict

# --set keys with an option of their own: a sweep over them would fight that option.
OWN_OPTIONS = {"seed": "--seeds", "stages": "--stage", "controller": "--task", "preset": "--preset"}
# Runs of one sweep (seeds × grid points): each is a whole training run. (``--seeds`` alone is
# held to the same number by its option type, ``commands.options.MAX_SWEEP_RUNS``.)
MAX_RUNS = 256
# What a task sends back besides its evaluations: the run's small files (no checkpoint, no logs).
RETURNED_FILES = ("config.yaml", "epochs.csv", "policy.pt", "curves.png", "train.log")
# What a sweep writes into its folder besides the runs (``write_summary``).
SUMMARY_FILES = ("sweep.json", "sweep.md", "curves.png")


@dataclass(frozen=True)
class SweepRun:
    """One training run of a sweep.

    Attributes:
        name: its folder inside the sweep folder (``seed-3``, ``algo.gamma=0.95/seed-3``).
        point: the grid point, ``KEY=V`` joined by commas; ``""`` without ``--set``.
        seed: its seed.
        config: its whole configuration (the seed and the grid point's values set).
    """

    name: str
    point: str
    seed: int
    config: TrainConfig


def _split_values(text: str) -> list[str]:
    """``1e-3,3e-4`` → two values; commas inside brackets stay (``[64,64],[128,128]``)."""
    values, depth, current = [], 0, ""
    for ch in text:
        depth += ch in "[{("
        depth -= ch in "]})"
        if ch == "," and depth == 0:
            values.append(current)
            current = ""
        else:
            current += ch
    values.append(current)
    return [v.strip() for v in values]


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``--set KEY=V1,V2`` items → ``{KEY: [V1, V2]}``, each value read as YAML (``1e-3`` a
    number, ``true`` a flag, ``[64, 64]`` a list). Whether the keys exist is ``apply``'s.

    Raises:
        ConfigError: an item without ``=`` or a value, a key given twice, a key with its own
            option.
    """
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise ConfigError(f"--set {item!r}: give KEY=V1,V2,… e.g. algo.learning_rate=1e-3,3e-4")
        if key in OWN_OPTIONS:
            raise ConfigError(f"--set {key}: use {OWN_OPTIONS[key]} for it")
        if key in grid:
            raise ConfigError(f"--set {key} is given twice; give its values once, comma-separated")
        values = []
        for raw in _split_values(text):
            try:
                # YAML 1.1 reads 1e-3 as a string (it wants 1.0e-3); a float that parses wins.
                values.append(float(raw) if _is_float(raw) else yaml.safe_load(raw))
            except yaml.YAMLError:
                raise ConfigError(f"--set {key}: {raw!r} is not a value") from None
        grid[key] = list(dict.fromkeys(values)) if all(_hashable(v) for v in values) else values
    return grid


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return not text.strip().lstrip("+-").isdigit()  # whole numbers stay ints


def _hashable(value: Any) -> bool:
    try:
        hash(value)
    except TypeError:
        return False
    return True


def _type_name(value: Any) -> str:
    return "a list" if isinstance(value, list | tuple) else f"{type(value).__name__}"


def apply(cfg: TrainConfig, values: dict[str, Any]) -> TrainConfig:
    """``cfg`` with dotted keys set (``algo.learning_rate``, ``expert.demo_steps``,
    ``steps_per_stage.1``), checked as a configuration file is (``config_from_dict``: unknown
    keys refused, nested ones too; the config's own checks) and against each key's type.

    Raises:
        ConfigError: an unknown key, a value of the wrong type, a value the config refuses.
    """
    data = cfg.to_dict()
    for key, value in values.items():
        parts = key.split(".")
        node: Any = data
        for depth, part in enumerate(parts):
            if not isinstance(node, dict):
                raise ConfigError(f"--set {key}: {'.'.join(parts[:depth])} has no keys")
            name: Any = part
            if name not in node and part.isdigit() and int(part) in node:
                name = int(part)  # steps_per_stage's keys are stage numbers
            last = depth == len(parts) - 1
            if name not in node:
                if last and isinstance(node, dict) and depth > 0 and _open_dict(parts[:depth]):
                    break  # a free-form mapping (features, lidar_noise): the config checks it
                known = ", ".join(sorted(map(str, node)))
                where = f"section {'.'.join(parts[:depth])}" if depth else "the config"
                raise ConfigError(f"--set {key}: unknown key {part!r} in {where}; known: {known}")
            if not last:
                node = node[name]
        old = node.get(name)
        if old is not None and not _same_kind(old, value):
            raise ConfigError(
                f"--set {key}={value!r}: expected {_type_name(old)}, like its default {old!r}"
            )
        node[name] = list(value) if isinstance(value, tuple) else value
    try:
        return config_from_dict(data)
    except (TypeError, ValueError) as err:
        message = str(err)
        if message.startswith(tuple(values)):  # it names the key itself
            raise ConfigError(f"--set {message}") from None
        raise ConfigError(f"--set {', '.join(values)}: {message}") from None


def _open_dict(path: list[str]) -> bool:
    """The config's mappings whose keys are another module's fields, not the config's own."""
    return path in (["features"], ["lidar_noise"], ["confined", "lidar_noise"], ["confined", "randomisation"], ["steps_per_stage"])  # fmt: skip


def _same_kind(old: Any, new: Any) -> bool:
    if isinstance(old, bool) or isinstance(new, bool):
        return isinstance(old, bool) and isinstance(new, bool)
    if isinstance(old, float):
        return isinstance(new, int | float)
    if isinstance(old, int):
        return isinstance(new, int)
    if isinstance(old, list | tuple):
        return isinstance(new, list | tuple)
    return isinstance(new, type(old))


def _point_name(values: dict[str, Any]) -> str:
    def text(v: Any) -> str:
        return ",".join(map(str, v)) if isinstance(v, list | tuple) else str(v)

    return ",".join(f"{k}={text(v)}".replace("/", "_").replace(" ", "") for k, v in values.items())


def plan(cfg: TrainConfig, seeds: Sequence[int], grid: dict[str, list[Any]]) -> list[SweepRun]:
    """Every run of the sweep, grid point by grid point, seed by seed; every configuration is
    built (and so checked) here, before anything trains.

    Raises:
        ConfigError: a bad ``--set`` key or value; more runs than ``MAX_SWEEP_RUNS``.
    """
    points = [dict(zip(grid, combo, strict=True)) for combo in itertools.product(*grid.values())]
    if len(points) * len(seeds) > MAX_RUNS:
        raise ConfigError(
            f"{len(points)} grid points × {len(seeds)} seeds = {len(points) * len(seeds)} runs; "
            f"a sweep takes at most {MAX_RUNS}"
        )
    runs = []
    for values in points:
        point_cfg = apply(cfg, values)
        point = _point_name(values)
        for seed in seeds:
            name = f"{point}/seed-{seed}" if point else f"seed-{seed}"
            runs.append(SweepRun(name, point, seed, replace(point_cfg, seed=seed)))
    return runs


@dataclass(frozen=True)
class SweepJob:
    """What every run's task reads: the sweep folder (as this machine names it)."""

    out: Path


def train_task(job: SweepJob, run: SweepRun) -> dict[str, Any]:
    """Train one run into ``job.out / run.name`` (in a worker); what the summary needs back.

    Returns:
        ``{"name", "point", "seed", "host", "wall_s", "stages": [{"stage", "steps", "wall_s",
        "evaluation"}], "files": {relative path: bytes}}``.
    """
    from rmfcli.rl.train import train

    folder = job.out / run.name
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with (folder / "train.log").open("a") as log:

        def write(line: str) -> None:
            log.write(line + "\n")
            log.flush()

        results = train(run.config, folder, log=write, show_progress=False)
    stages = [
        {"stage": r.stage, "steps": r.steps, "wall_s": r.wall_s, "evaluation": r.evaluation}
        for r in results
    ]
    return _outcome(run, folder, stages, time.perf_counter() - t0)


def _outcome(
    run: SweepRun, folder: Path, stages: list[dict[str, Any]], wall_s: float
) -> dict[str, Any]:
    names = [*RETURNED_FILES]
    names += [f"stage-{st['stage']}/{n}" for st in stages for n in ("policy.pt", "eval.json")]
    files = {name: (folder / name).read_bytes() for name in names if (folder / name).is_file()}
    return {
        "name": run.name,
        "point": run.point,
        "seed": run.seed,
        "host": socket.gethostname(),
        "wall_s": wall_s,
        "stages": stages,
        "files": files,
    }


def read_run(run: SweepRun, folder: Path) -> dict[str, Any] | Failure:
    """What ``train_task`` returns, read back from a run folder's files (the stages it has
    finished: ``stage-N/eval.json``): to summarise runs trained apart, or a sweep that was
    stopped. A folder without a finished stage is a ``Failure``."""
    import json

    stages = []
    for path in sorted(folder.glob("stage-*/eval.json"), key=lambda p: int(p.parent.name[6:])):
        ev = json.loads(path.read_text())
        stages.append(
            {"stage": ev["stage"], "steps": ev["steps"], "wall_s": ev["wall_s"], "evaluation": ev}
        )
    if not stages:
        return Failure(f"{folder}: no finished stage")
    return _outcome(run, folder, stages, sum(st["wall_s"] for st in stages))


def _land(out: Path, result: dict[str, Any]) -> None:
    """Write a run's returned files into the sweep folder here, where its worker wrote them
    on another machine's disk (its folder is missing here)."""
    from rmfcli.outputs import write_bytes

    folder = out / result["name"]
    if (folder / "config.yaml").is_file():
        return  # the same disk: the worker wrote them
    for name, data in result["files"].items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        write_bytes(folder / name, data)


def check_runs(runs: Sequence[SweepRun], out: Path) -> None:
    """Refuse a sweep folder that already holds one of these runs (before anything trains).

    Raises:
        ConfigError: a run folder with a checkpoint, or a finished sweep there.
    """
    if (out / "sweep.json").exists():
        raise ConfigError(f"{out} already holds a sweep (sweep.json); choose another --out")
    for run in runs:
        if (out / run.name / "checkpoint" / "state.json").exists():
            raise ConfigError(
                f"{out / run.name} already holds a run; choose another --out "
                f"(or continue that run alone: rmfcli train --resume {out / run.name})"
            )


def run_sweep(
    runs: Sequence[SweepRun],
    out: Path,
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    on_done: Callable[[SweepRun, dict[str, Any] | Failure], None] | None = None,
    task: Callable[[SweepJob, SweepRun], dict[str, Any]] = train_task,
) -> dict[str, Any]:
    """Train every run (``workers`` processes at once, default every core; or Ray tasks) and
    write the summary files; the summary (``sweep.json``'s content).

    ``task`` is what a worker calls for a run (``train_task``; a test passes its own).
    """
    check_runs(runs, out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    cpus = max(1.0, float(runs[0].config.num_envs)) if runs else 1.0
    if ray_address is None:
        # Each run steps num_envs environments (subprocesses when > 1) beside its learner.
        workers = workers or max(1, min(len(runs), int(cpu_count() // cpus) or 1))
    t0 = time.perf_counter()

    def finished(d: Done[dict[str, Any]]) -> None:
        if not isinstance(d.outcome, Failure):
            _land(out, d.outcome)
        if on_done is not None:
            on_done(runs[d.index], d.outcome)

    try:
        outcomes = run_tasks(
            task,
            SweepJob(out.resolve()),
            list(runs),
            workers=workers or 0,
            ray_address=ray_address,
            isolate=True,
            cpus_per_task=cpus,
            on_done=finished,
        )
        summary = summarise(runs, outcomes, time.perf_counter() - t0)
        write_summary(out, summary, outcomes)
    except BaseException:
        tidy_stopped(runs, out, created)
        raise
    return summary


def tidy_stopped(runs: Sequence[SweepRun], out: Path, created: bool) -> None:
    """What a stopped sweep leaves: each run that has a checkpoint (it resumes with ``rmfcli
    train --resume OUT/RUN``), less the leftovers of checkpoints cut short; nothing of a run
    without one, nor half a summary; ``out`` itself only if it held something before.

    The runs' workers are gone by now (``run_tasks`` ends them before it returns or raises:
    a local worker is joined, a Ray task waited for after its cancellation), so nothing
    writes into a folder while it goes. A run stopped by a signal in a worker tidies itself
    (``rmfcli.rl.train``); one killed there — a Ray task is cancelled with force — cannot.
    """
    import shutil

    for name in SUMMARY_FILES:
        (out / name).unlink(missing_ok=True)
    for run in runs:
        folder = out / run.name
        checkpoint = folder / "checkpoint"
        if not (checkpoint / "state.json").is_file():
            shutil.rmtree(folder, ignore_errors=True)
        else:
            current = checkpoint.resolve()
            for part in folder.glob(".checkpoint.*"):
                if part.resolve() != current:
                    if part.is_dir() and not part.is_symlink():
                        shutil.rmtree(part, ignore_errors=True)
                    else:
                        part.unlink(missing_ok=True)
        for parent in [folder.parent, *folder.parent.parents]:  # a grid point's folder
            if parent == out or out not in parent.parents:
                break
            with contextlib.suppress(OSError):
                parent.rmdir()  # only when empty
    if created:
        with contextlib.suppress(OSError):
            out.rmdir()


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "std": None, "min": None, "max": None}
    return {
        "mean": statistics.fmean(values),
        # The sample std (n − 1): the spread the seeds say about another seed; 0 for one seed.
        "std": statistics.stdev(values) if len(values) > 1 else 0.0,
        "min": min(values),
        "max": max(values),
    }


def summarise(
    runs: Sequence[SweepRun], outcomes: Sequence[dict[str, Any] | Failure], wall_s: float
) -> dict[str, Any]:
    """Per grid point and stage, over the runs that finished: success and collision rate
    (mean, sample std, min, max), the stage's wall time, seconds; the runs that failed."""
    points: dict[str, Any] = {}
    for run, outcome in zip(runs, outcomes, strict=True):
        p = points.setdefault(run.point, {"seeds": [], "failed": [], "stages": {}, "runs": {}})
        p["seeds"].append(run.seed)
        if isinstance(outcome, Failure):
            p["failed"].append({"seed": run.seed, "run": run.name, "error": outcome.message})
            continue
        p["runs"][run.seed] = {
            "name": run.name,
            "host": outcome["host"],
            "wall_s": outcome["wall_s"],
        }
        for st in outcome["stages"]:
            ev = st["evaluation"]
            s = p["stages"].setdefault(str(st["stage"]), {"_rows": []})
            s["_rows"].append((run.seed, ev, st["wall_s"], st["steps"]))
    for p in points.values():
        for s in p["stages"].values():
            rows = s.pop("_rows")
            evaluated = [r for r in rows if "success_rate" in r[1]]
            s["seeds"] = [r[0] for r in rows]
            s["steps"] = rows[0][3]
            s["episodes"] = evaluated[0][1]["episodes"] if evaluated else 0
            for key in ("success_rate", "collision_rate"):
                s[key] = _stats([float(r[1][key]) for r in evaluated])
                s[f"{key}_by_seed"] = {str(r[0]): r[1][key] for r in evaluated}
            s["wall_s"] = _stats([float(r[2]) for r in rows])
        p["finished"] = len(p["runs"])
    return {"runs": len(runs), "failed": sum(isinstance(o, Failure) for o in outcomes), "wall_s": wall_s, "points": points}  # fmt: skip


def _pct(stats: dict[str, float | None]) -> str:
    if stats["mean"] is None:
        return "—"
    return f"{100 * stats['mean']:.1f} ± {100 * (stats['std'] or 0.0):.1f} % (min {100 * (stats['min'] or 0.0):.0f} %)"


def markdown(summary: dict[str, Any]) -> str:
    """``sweep.md``: a table per grid point, a row per stage."""
    lines = [
        "# Sweep",
        "",
        f"{summary['runs']} runs, {summary['failed']} failed, {summary['wall_s'] / 60:.1f} min "
        "in all. Per stage over the seeds that finished: success and collision rate in the "
        "stage's evaluation, mean ± sample std (min); the stage's wall time (demonstrations, "
        "cloning, learning; its evaluation excluded).",
        "",
    ]
    for point, p in summary["points"].items():
        lines += [
            f"## {point or 'the configuration as given'}: seeds {', '.join(map(str, p['seeds']))}",
            "",
        ]
        lines += ["| stage | steps | success | collisions | wall time |", "|---|---|---|---|---|"]
        for stage, s in p["stages"].items():
            wall = s["wall_s"]
            lines.append(
                f"| {stage} | {s['steps']:,} | {_pct(s['success_rate'])} | "
                f"{_pct(s['collision_rate'])} | {(wall['mean'] or 0) / 60:.1f} ± "
                f"{(wall['std'] or 0) / 60:.1f} min |"
            )
        for f in p["failed"]:
            lines.append(f"\nfailed: seed {f['seed']} ({f['run']}): {f['error']}")
        lines.append("")
    return "\n".join(lines)


def write_summary(
    out: Path, summary: dict[str, Any], outcomes: Sequence[dict[str, Any] | Failure]
) -> None:
    """``sweep.json``, ``sweep.md`` and ``curves.png`` into ``out``, each atomically."""
    from rmfcli.outputs import write_json, write_text

    curves = {
        o["name"]: o["files"]["epochs.csv"].decode()
        for o in outcomes
        if not isinstance(o, Failure) and "epochs.csv" in o["files"]
    }
    json_name, md_name, curves_name = SUMMARY_FILES
    write_json(out / json_name, summary)
    write_text(out / md_name, markdown(summary))
    plot_sweep_curves(summary, curves, out / curves_name)


def _epochs(text: str) -> list[dict[str, float]]:
    rows = []
    for row in csv.DictReader(io.StringIO(text)):
        rows.append({k: float(v) if v not in ("", "nan") else math.nan for k, v in row.items()})
    return rows


@dataclass
class _Band:
    steps: list[float] = field(default_factory=list)
    mean: list[float] = field(default_factory=list)
    lo: list[float] = field(default_factory=list)
    hi: list[float] = field(default_factory=list)


def _band(runs: list[list[dict[str, float]]], key: str) -> _Band:
    """Mean and min–max over runs at each step (epochs end at the same steps in every run)."""
    by_step: dict[float, list[float]] = {}
    for rows in runs:
        for r in rows:
            if math.isfinite(r.get(key, math.nan)):
                by_step.setdefault(r["step"], []).append(r[key])
    band = _Band()
    for step in sorted(by_step):
        v = by_step[step]
        band.steps.append(step / 1000)
        band.mean.append(statistics.fmean(v))
        band.lo.append(min(v))
        band.hi.append(max(v))
    return band


def plot_sweep_curves(
    summary: dict[str, Any], curves: dict[str, str], out_png: Path
) -> Path | None:
    """One figure: per grid point, the training episodes' success and collision rate and mean
    reward per epoch against steps — the mean over seeds, the band from the lowest to the
    highest seed. None when no run logged an epoch."""
    parsed = {name: _epochs(text) for name, text in curves.items()}
    if not any(parsed.values()):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rmfcli.outputs import atomic_path

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), sharex=True)
    panels = (("success_rate", "success rate"), ("collision_rate", "collision rate"), ("mean_reward", "mean episode reward"))  # fmt: skip
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (point, p) in enumerate(summary["points"].items()):
        runs = [parsed[r["name"]] for r in p["runs"].values() if r["name"] in parsed]
        colour = colours[i % len(colours)]
        label = f"{point}, {len(runs)} seeds" if point else f"{len(runs)} seeds"
        for ax, (key, _) in zip(axes, panels, strict=True):
            b = _band(runs, key)
            ax.plot(b.steps, b.mean, color=colour, lw=1.5, label=label)
            ax.fill_between(b.steps, b.lo, b.hi, color=colour, alpha=0.2, lw=0)
    first = next((rows for rows in parsed.values() if rows), [])
    for j in range(1, len(first)):  # stage boundaries (the same in every run)
        if first[j]["stage"] != first[j - 1]["stage"]:
            for ax in axes:
                ax.axvline(first[j - 1]["step"] / 1000, color="grey", ls="--", lw=0.8)
    for ax, (key, label) in zip(axes, panels, strict=True):
        ax.set_ylabel(label)
        ax.set_xlabel("training steps (thousands)")
        ax.grid(alpha=0.3)
        if key != "mean_reward":
            ax.set_ylim(-0.02, 1.02)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle("training episodes per epoch: mean over seeds, band from min to max")
    fig.tight_layout()
    try:
        with atomic_path(out_png) as tmp:
            fig.savefig(tmp, dpi=90)
    finally:
        plt.close(fig)
    return out_png


__all__ = [
    "SweepRun",
    "apply",
    "check_runs",
    "parse_grid",
    "plan",
    "read_run",
    "run_sweep",
    "summarise",
    "train_task",
]
