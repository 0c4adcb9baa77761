"""Benchmark suites: fixed lists of worlds that ``rmfcli evaluate --suite NAME`` flies.

* ``thesis`` — the seven evaluation worlds of the thesis (§7.2), the bundled world files.
* ``confined`` — generated confined worlds (``rmfcli.sim.generate``): every kind, three
  difficulty levels, seven seeds each (63 worlds). Their seeds lie above every seed training
  draws (``stages.TRAINING_WORLD_SEEDS``), so no policy has flown them.

A suite's worlds belong to groups (``tunnel/hard`` …) over which the report is also summed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from rmfcli.errors import ConfigError

if TYPE_CHECKING:  # the CLI imports SUITES for its options: no numpy at `rmfcli --help`
    from rmfcli.sim.world import World

SUITES = ("thesis", "confined")
# Difficulty levels of the confined suite: clutter grows with the number (generate.py).
CONFINED_LEVELS: dict[str, float] = {"easy": 0.2, "medium": 0.5, "hard": 0.85}
CONFINED_SEEDS_PER_LEVEL = 7
CONFINED_SEED_BASE = 1_000_001


@dataclass(frozen=True)
class SuiteWorld:
    """One world of a suite and the group it is reported in."""

    world: World
    group: str


def confined_entries() -> list[tuple[str, int, float, str]]:
    """(kind, seed, difficulty, group) of every world of the confined suite, in order."""
    from rmfcli.sim.generate import KINDS
    from rmfcli.sim.stages import TRAINING_WORLD_SEEDS

    assert CONFINED_SEED_BASE >= TRAINING_WORLD_SEEDS  # held out from training
    out = []
    for kind in KINDS:
        for level, difficulty in CONFINED_LEVELS.items():
            for i in range(CONFINED_SEEDS_PER_LEVEL):
                out.append((kind, CONFINED_SEED_BASE + i, difficulty, f"{kind}/{level}"))
    return out


def suite_worlds(name: str) -> list[SuiteWorld]:
    """The worlds of suite ``name``, generated or loaded.

    Raises:
        ConfigError: for an unknown suite (naming the known ones).
    """
    if name == "thesis":
        from rmfcli.sim.world_file import bundled_worlds, load_world

        return [SuiteWorld(load_world(n), "thesis") for n in bundled_worlds()]
    if name == "confined":
        from rmfcli.sim.generate import generate_world

        return [
            SuiteWorld(generate_world(kind, seed, difficulty), group)
            for kind, seed, difficulty, group in confined_entries()
        ]
    raise ConfigError(f"unknown suite {name!r}; suites are {', '.join(SUITES)}")
