"""The limits of the numbers a user gives, each written once, for every way it enters.

A number reaches rmfcli as an option (``rmfcli.commands.options`` builds the click types from
the limits here), as a ``--set KEY=V`` value of a training sweep, or in a configuration file (a
run's ``config.yaml``, read again by ``train --resume``); the last two go through the training
configuration's own checks (``rmfcli.rl.config``), which take their limits from here too. So
``--set algo.learning_rate=nan`` is refused as an option would be: before any work, in one line.

Every limit has both bounds, so infinity is always out, and NaN (which passes every comparison
in a plain ``lo <= x <= hi``) is refused by name. Pure Python: no click, no numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rmfcli.errors import ConfigError

# Seeds: numpy's legacy seeding (stable-baselines3, gymnasium's spaces) takes 0 … 2³² − 1; a
# run derives more seeds from its own by adding to it, so half that range is left to them.
SEED_MAX = 2**31 - 1
# More episodes than this per world is weeks of flying, not an evaluation.
MAX_EPISODES = 10_000
# 10⁸ RL steps: about a month at the 40–70 steps/s of a 2-core machine.
MAX_STEPS = 100_000_000
MAX_NUM_ENVS = 64
MAX_DEMO_STEPS = 10_000_000
# LiDAR corruption (--lidar-noise): a range error above 1 m or returns from beyond 100 m are
# no sensor's.
MAX_RANGE_NOISE_M = 1.0
MAX_MIST_RANGE_M = 100.0
# Learner sizes: more transitions than this in one batch, or in the replay buffer, is no
# machine's memory; a hidden layer wider than this, or more of them, is no policy of a 30-number
# observation.
MAX_BATCH = 1_000_000
MAX_BUFFER = 100_000_000
MAX_LAYER_WIDTH = 4096
MAX_LAYERS = 16
# Weights and scales of losses and rewards, and noise σ on actions in [−1, 1].
MAX_WEIGHT = 1e6
MAX_ACTION_NOISE = 10.0
MAX_UPDATES_PER_STEP = 1_000
# The distance features' layout (s_pc): 1° sectors, 1° stacks over ±45°; no LiDAR reaches
# farther than 1 km.
MAX_SECTORS = 360
MAX_STACKS = 90
MAX_FEATURE_RANGE_M = 1_000.0


@dataclass(frozen=True)
class Limit:
    """A number in [``lo``, ``hi``] (either end open on request), a whole one if ``integer``."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def __str__(self) -> str:
        """``[0 … 5]``, ``(0 … 1]``: the range as the docs write it."""

        def number(x: float) -> str:
            whole = isinstance(x, int) or (float(x).is_integer() and abs(x) >= 1000)
            return f"{int(x):,}" if whole else f"{x:,g}"

        lo = "(" if self.lo_open else "["
        hi = ")" if self.hi_open else "]"
        return f"{lo}{number(self.lo)} … {number(self.hi)}{hi}"

    def admits(self, value: Any) -> bool:
        """Whether ``value`` is a number of this kind within the range (never a bool, NaN or
        an infinity)."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if self.integer and not isinstance(value, int):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def check(self, name: str, value: Any) -> None:
        """Raises ``ConfigError`` (naming ``name``, the range and the value) unless
        ``admits(value)``."""
        if not self.admits(value):
            kind = "a whole number" if self.integer else "a finite number"
            shown = f"{value!r}"[:40]
            raise ConfigError(f"{name} must be {kind} in {self}, got {shown}")


def whole(lo: int, hi: int) -> Limit:
    """A whole number in [``lo``, ``hi``]."""
    return Limit(lo, hi, integer=True)


SEED = whole(0, SEED_MAX)
EPISODES = whole(1, MAX_EPISODES)
EVAL_EPISODES = whole(0, MAX_EPISODES)
STEPS = whole(1, MAX_STEPS)
NUM_ENVS = whole(1, MAX_NUM_ENVS)
DEMO_STEPS = whole(0, MAX_DEMO_STEPS)
UNIT = Limit(0.0, 1.0)  # a probability, a discount
WEIGHT = Limit(0.0, MAX_WEIGHT)

# LidarNoise's fields (``rmfcli.sim.lidar``; --lidar-noise KEY=VALUE names them in
# ``rmfcli.commands.options.NOISE_LIMITS``).
LIDAR_NOISE = {
    "range_std_m": Limit(0.0, MAX_RANGE_NOISE_M),
    "dropout_prob": UNIT,
    "spurious_prob": UNIT,
    "spurious_max_range_m": Limit(0.0, MAX_MIST_RANGE_M, lo_open=True),
}

# The training configuration's numbers (``rmfcli.rl.config``), by section and field.
TRAIN = {
    "steps": STEPS,
    "seed": SEED,
    "num_envs": NUM_ENVS,
    "eval_episodes": EVAL_EPISODES,
    "checkpoint_steps": STEPS,
}
ALGO = {
    "learning_rate": Limit(0.0, 1.0, lo_open=True),
    "batch_size": whole(1, MAX_BATCH),
    "gamma": UNIT,
    "tau": Limit(0.0, 1.0, lo_open=True),
    "buffer_size": whole(1, MAX_BUFFER),
    "learning_starts": whole(0, MAX_STEPS),
    "action_noise_std": Limit(0.0, MAX_ACTION_NOISE),
    "n_steps": whole(1, MAX_UPDATES_PER_STEP),
    "policy_delay": whole(1, MAX_UPDATES_PER_STEP),
    "target_policy_noise": Limit(0.0, MAX_ACTION_NOISE),
    "expert_weight": WEIGHT,
    "q_weight": WEIGHT,
}
LAYER_WIDTH = whole(1, MAX_LAYER_WIDTH)
EXPERT = {
    "demo_steps": DEMO_STEPS,
    "demo_noise_std": Limit(0.0, MAX_ACTION_NOISE),
    "bc_epochs": whole(0, MAX_STEPS // 2000),
    "critic_warmup_updates": whole(0, MAX_STEPS),
}
REWARD_SCALE = {"dense": WEIGHT, "goal": WEIGHT, "collision": WEIGHT}
ELEVATION_DEG = Limit(-90.0, 90.0)
# FeatureParams' fields (``rmfcli.features``, which checks them wherever a layout enters: the
# options --sectors, --stacks, --elevation, --max-range, train's --feature-elevation, --set
# features.*, a run's config.yaml, a policy file's metadata).
FEATURES = {
    "sectors": whole(1, MAX_SECTORS),
    "stacks": whole(1, MAX_STACKS),
    "elevation_min_deg": ELEVATION_DEG,
    "elevation_max_deg": ELEVATION_DEG,
    "max_range_m": Limit(0.0, MAX_FEATURE_RANGE_M, lo_open=True),
}


def check_fields(section: str, obj: Any, limits: dict[str, Limit]) -> None:
    """Each field of ``obj`` that ``limits`` names within its limit (a None left out: a field
    that is off); the error names it ``section.field``.

    Raises:
        ConfigError: the first field out of its limit.
    """
    for name, limit in limits.items():
        value = getattr(obj, name)
        if value is not None:
            limit.check(f"{section}{name}", value)


def config_limits_markdown() -> str:
    """The table of the training configuration's limits (docs/cli.md): the keys of
    ``--print-config``, as ``--set`` and a run's ``config.yaml`` name them."""
    rows = [("steps_per_stage.N", STEPS), ("algo.net_arch (each width)", LAYER_WIDTH)]
    for section, table in (("", TRAIN), ("algo.", ALGO), ("expert.", EXPERT),
                           ("reward_scale.", REWARD_SCALE), ("lidar_noise.", LIDAR_NOISE),
                           ("features.", FEATURES)):  # fmt: skip
        rows += [(f"{section}{name}", limit) for name, limit in table.items()]
    rows.append(("confined.q_weight", WEIGHT))
    lines = ["| key | range | kind |", "|---|---|---|"]
    kinds = {True: "whole number", False: "number"}
    lines += [f"| `{key}` | {limit} | {kinds[limit.integer]} |" for key, limit in rows]
    return "\n".join(lines)


__all__ = ["Limit", "check_fields", "config_limits_markdown", "whole"]
