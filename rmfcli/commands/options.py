"""The option types every command uses. Numbers: a value without physical sense is refused by
click before any work — one line on stderr, exit code 2 — never passed on to hang a run or to
end it in a traceback. Policies: ``POLICY`` takes a file or a shipped policy's name.

Each number has both bounds, so infinity is always out of range, and ``Real`` refuses NaN
(which every comparison lets through: ``click.FloatRange`` alone accepts ``nan``). The limits
are in ``LIMITS`` (what ``scripts/make_cli_doc.py`` writes into docs/cli.md) and in each
option's ``--help``, where click shows the range.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click

from rmfcli import limits
from rmfcli.limits import (  # noqa: F401  (re-exported: options.MAX_STEPS and the like)
    MAX_DEMO_STEPS,
    MAX_EPISODES,
    MAX_FEATURE_RANGE_M,
    MAX_MIST_RANGE_M,
    MAX_NUM_ENVS,
    MAX_RANGE_NOISE_M,
    MAX_SECTORS,
    MAX_STACKS,
    MAX_STEPS,
    SEED_MAX,
)
from rmfcli.policies import SHIPPED

# The limits that a configuration file and --set share with the options (seeds, episodes,
# steps, environments, demonstrations, LiDAR noise, the features' layout) are rmfcli.limits':
# written once, there.
MAX_EPOCHS = MAX_STEPS // 2000
# Worker processes of one machine (evaluate, train --seeds): more than any machine's cores.
MAX_WORKERS = 1024
# Seeds of one sweep: rmfcli.sweep.MAX_RUNS, the most runs a sweep takes (a test keeps them equal).
MAX_SWEEP_RUNS = 256
# The evaluation worlds span 10–40 m: a start jittered by more than this leaves the world.
MAX_SPAWN_JITTER_M = 5.0
# A collision-free leg needs a passage twice this wide; no world has a wider one.
MAX_WAYPOINT_CLEARANCE_M = 5.0
# Waypoints along a path: below 0.1 m they are closer than the RMF's own size (0.3 m) and
# thousands of them along a recording; above 1 km there is only the goal.
MIN_WAYPOINT_SPACING_M = 0.1
MAX_WAYPOINT_SPACING_M = 1_000.0
MAX_CLOUD_EVERY = 10_000
MAX_SOR_K = 1_000
MAX_SOR_N = 100.0
# The synthetic mine's route is a lap of about 146 s; a longer flight flies it again.
MAX_DURATION_S = 3_600.0
# Map voxels (rmfcli.mapping.MIN_VOXEL_M / MAX_VOXEL_M, kept light: a test keeps them equal):
# finer than 1 cm is below any LiDAR's noise, coarser than 10 m says nothing an RMF could use.
MIN_VOXEL_M = 0.01
MAX_VOXEL_M = 10.0
MAX_FIDELITY_EVERY = 10_000


class Real(click.FloatRange):
    """A finite float in [``lo``, ``hi``] (either end open on request): NaN and ±inf refused."""

    name = "number"

    def __init__(
        self, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False
    ) -> None:
        super().__init__(lo, hi, min_open=lo_open, max_open=hi_open)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):  # NaN: every range comparison is False, so it got here
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


# The shipped policies' names, as help texts list them (``rmfcli.policies.SHIPPED``).
SHIPPED_POLICIES = ", ".join(SHIPPED)


class PolicyPath(click.ParamType):
    """A policy file, or the name of a shipped one (``rmfcli.policies.SHIPPED``) → its
    ``Path``. An existing file of that name wins (a folder does not:
    ``rmfcli.policies.resolve_policy``); whether the file exists and is a policy is the
    loader's to say (``rmfcli.rl.policy_file.load_policy``)."""

    name = "policy"

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "|".join(["FILE", *SHIPPED])

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        from rmfcli.policies import alias_note, resolve_policy

        note = alias_note(str(value)) if not Path(str(value)).is_file() else None
        if note is not None:
            click.echo(note, err=True)
        return resolve_policy(value)


POLICY = PolicyPath()


class SeedList(click.ParamType):
    """``--seeds``: ``0-4`` (a range, both ends in), ``0,3,7``, or both (``0-2,10``) → the
    seeds in order, each once, each a valid ``--seed``."""

    name = "seeds"

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "A-B|A,B,…"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, tuple):
            return value
        seeds: list[int] = []
        for part in str(value).split(","):
            lo, dash, hi = part.strip().partition("-")
            if not (lo.strip().isdigit() and (not dash or hi.strip().isdigit())):
                self.fail(f"{value!r}: give seeds as A-B or A,B,… (e.g. 0-4)", param, ctx)
            a, b = int(lo), int(hi) if dash else int(lo)
            if b < a or b > SEED_MAX or b - a >= MAX_SWEEP_RUNS:
                self.fail(
                    f"{value!r}: {part.strip()} is not a range of at most {MAX_SWEEP_RUNS} "
                    f"seeds in 0 … {SEED_MAX:,}",
                    param,
                    ctx,
                )
            seeds += range(a, b + 1)
        unique = tuple(dict.fromkeys(seeds))
        if len(unique) > MAX_SWEEP_RUNS:
            self.fail(f"{value!r}: more than {MAX_SWEEP_RUNS} seeds", param, ctx)
        return unique


class RayAddress(click.ParamType):
    """``--ray``: ``auto`` or ``HOST:PORT`` (whether a cluster answers there is checked when it
    is joined, ``rmfcli.parallel.connect_ray``)."""

    name = "address"

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "auto|HOST:PORT"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        text = str(value).strip()
        host, sep, port = text.rpartition(":")
        if text != "auto" and not (
            sep and host and port.isdigit() and 0 < int(port) < 65536 and "/" not in text
        ):
            self.fail(f"{value!r}: give auto or HOST:PORT, e.g. 10.0.0.5:6379", param, ctx)
        return text


SEEDS = SeedList()
RAY_ADDRESS = RayAddress()


def count(lo: int, hi: int) -> click.IntRange:
    """A whole number in [``lo``, ``hi``]."""
    return click.IntRange(lo, hi)


def whole_of(limit: limits.Limit) -> click.IntRange:
    """The option type of a whole-number limit of ``rmfcli.limits``."""
    lo, hi = int(limit.lo), int(limit.hi)
    return click.IntRange(lo, hi, min_open=limit.lo_open, max_open=limit.hi_open)


def real_of(limit: limits.Limit) -> Real:
    """The option type of a real-number limit of ``rmfcli.limits``."""
    return Real(limit.lo, limit.hi, lo_open=limit.lo_open, hi_open=limit.hi_open)


SEED = whole_of(limits.SEED)
EPISODES = whole_of(limits.EPISODES)
EVAL_EPISODES = whole_of(limits.EVAL_EPISODES)
STEPS = whole_of(limits.STEPS)
EPOCHS = count(1, MAX_EPOCHS)
NUM_ENVS = whole_of(limits.NUM_ENVS)
DEMO_STEPS = whole_of(limits.DEMO_STEPS)
WORKERS = count(1, MAX_WORKERS)
CLOUD_EVERY = count(1, MAX_CLOUD_EVERY)
SOR_K = count(1, MAX_SOR_K)
SOR_N = Real(0.0, MAX_SOR_N)
SECTORS = whole_of(limits.FEATURES["sectors"])
STACKS = whole_of(limits.FEATURES["stacks"])
ELEVATION_DEG = real_of(limits.ELEVATION_DEG)
FEATURE_RANGE_M = real_of(limits.FEATURES["max_range_m"])
SPAWN_JITTER_M = Real(0.0, MAX_SPAWN_JITTER_M)
WAYPOINT_CLEARANCE_M = Real(0.0, MAX_WAYPOINT_CLEARANCE_M, lo_open=True)
WAYPOINT_SPACING_M = Real(MIN_WAYPOINT_SPACING_M, MAX_WAYPOINT_SPACING_M)
DURATION_S = Real(0.0, MAX_DURATION_S, lo_open=True)
DIFFICULTY = Real(0.0, 1.0)
VOXEL_M = Real(MIN_VOXEL_M, MAX_VOXEL_M)
FIDELITY_EVERY = count(1, MAX_FIDELITY_EVERY)

# --lidar-noise KEY=VALUE: the key's LidarNoise field and its limits (checked in
# ``fly_commands.parse_lidar_noise``, where the text is taken apart).
NOISE_LIMITS: dict[str, tuple[str, Real]] = {
    key: (name, real_of(limits.LIDAR_NOISE[name]))
    for key, name in (
        ("range", "range_std_m"),
        ("dropout", "dropout_prob"),
        ("mist", "spurious_prob"),
        ("mist-range", "spurious_max_range_m"),
    )
}


def _range(kind: click.IntRange | click.FloatRange) -> str:
    """``[0 … 5]``, ``(0 … 1,000]``: click's range as the docs write it."""
    lo = "(" if kind.min_open else "["
    hi = ")" if kind.max_open else "]"
    return f"{lo}{_number(kind.min)} … {_number(kind.max)}{hi}"


def _number(x: float | None) -> str:
    return f"{x:,}" if isinstance(x, int) else f"{x:,g}"


# What docs/cli.md states: (options, unit, type, why).
LIMITS: list[tuple[str, str, click.IntRange | click.FloatRange, str]] = [
    ("--seed (evaluate, train, dataset mine, worlds generate)", "", SEED, "numpy seeds are 32-bit"),
    ("--difficulty (worlds generate)", "", DIFFICULTY, "0 clean … 1 hard"),
    ("--episodes (evaluate)", "per world", EPISODES, "more is weeks of flying"),
    ("--eval-episodes (train)", "per stage", EVAL_EPISODES, "as --episodes; 0: none"),
    ("--steps, --checkpoint-steps (train)", "steps", STEPS, "a month of a 2-core machine"),
    ("--epochs (train)", "2,000 steps", EPOCHS, "as --steps"),
    ("--num-envs (train)", "processes", NUM_ENVS, "one process each"),
    ("--demo-steps (train)", "transitions", DEMO_STEPS, "0: no demonstrations"),
    ("--workers (evaluate, train --seeds, filter)", "processes", WORKERS, "default: every core"),
    ("--voxel (map, replay --sensor map)", "m", VOXEL_M, "finer than any LiDAR's noise"),
    ("--fidelity-every (map)", "poses", FIDELITY_EVERY, ""),
    ("--spawn-jitter (evaluate)", "m", SPAWN_JITTER_M, "the worlds span 10–40 m"),
    ("--waypoint-clearance (evaluate)", "m", WAYPOINT_CLEARANCE_M, "no passage is wider"),
    ("--waypoint-spacing (replay)", "m", WAYPOINT_SPACING_M, "below: closer than the RMF's size"),
    ("--cloud-every (evaluate, replay)", "frames", CLOUD_EVERY, ""),
    ("--sor-k (filter, features, replay)", "points", SOR_K, "the neighbourhood of one point"),
    ("--sor-n (filter, features, replay)", "σ", SOR_N, "a few σ already keep almost every point"),
    ("--sectors (features, replay)", "", SECTORS, "1° sectors"),
    ("--stacks (features, replay)", "", STACKS, "1° stacks over ±45°"),
    ("--elevation (features, replay)", "°", ELEVATION_DEG, "MIN < MAX"),
    ("--max-range (features, replay)", "m", FEATURE_RANGE_M, "no LiDAR reaches farther"),
    ("--duration (dataset mine)", "s", DURATION_S, "a lap is ~146 s; longer flies more laps"),
    ("--lidar-noise range= (evaluate, train)", "m", NOISE_LIMITS["range"][1], "std. dev."),
    ("--lidar-noise dropout=, mist=", "", NOISE_LIMITS["dropout"][1], "probabilities"),
    ("--lidar-noise mist-range=", "m", NOISE_LIMITS["mist-range"][1], ""),
]


def limits_markdown() -> str:
    """The table of ``LIMITS`` (docs/cli.md)."""
    lines = ["| option | range | unit | why |", "|---|---|---|---|"]
    lines += [f"| `{opt}` | {_range(kind)} | {unit} | {why} |" for opt, unit, kind, why in LIMITS]
    return "\n".join(lines)


__all__ = [
    "LIMITS",
    "NOISE_LIMITS",
    "POLICY",
    "RAY_ADDRESS",
    "SEED",
    "SEEDS",
    "SEED_MAX",
    "SHIPPED_POLICIES",
    "PolicyPath",
    "Real",
    "count",
    "limits_markdown",
]
