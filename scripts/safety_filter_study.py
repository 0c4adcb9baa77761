"""Fly a policy behind the LiDAR safety filter with chosen settings on confined-suite worlds.

    python scripts/safety_filter_study.py POLICY OUT.json WORLDS|all '{"stop_distance_m": 0.4}'

WORLDS is a comma-separated list of confined-suite world names (``tunnel-1000004-d0.5``) or
``all``; the settings are ``rmfcli.layer.filter.SafetyParams`` fields as JSON (``{}``: the defaults).
EPISODES and SEED in the environment set the episodes per world (default 1) and the first
seed (default 7). This is how results/safety-filter-study.json was measured (docs/training.md).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from rmfcli.evaluate import ControllerSpec, evaluate
from rmfcli.layer.filter import SafetyParams
from rmfcli.layer.pilot import FilteredController
from rmfcli.layer.settings import LayerSettings
from rmfcli.rl.policy_file import load_policy
from rmfcli.suites import suite_worlds


def main(policy_path: str, out: str, subset: str, settings: str) -> None:
    worlds = suite_worlds("confined")
    if subset != "all":
        wanted = set(subset.split(","))
        worlds = [w for w in worlds if w.world.name in wanted]
    policy = load_policy(policy_path)
    layer = LayerSettings(filter=SafetyParams.from_dict(json.loads(settings)))
    spec = ControllerSpec(
        name=f"{policy_path} behind the safety filter",
        make=lambda: FilteredController(policy, policy.features, layer),
        features=policy.features,
    )
    t0 = time.perf_counter()
    report = evaluate(
        [w.world for w in worlds],
        spec,
        episodes=int(os.environ.get("EPISODES", "1")),
        seed=int(os.environ.get("SEED", "7")),
        groups=[w.group for w in worlds],
    )
    report["wall_s"] = time.perf_counter() - t0
    report["filter"] = layer.filter.to_dict()
    Path(out).write_text(json.dumps(report, indent=1))
    o = report["overall"]
    print(f"{out}: {o['successes']}/{o['episodes']} reached, {o['collisions']} collisions")


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(*sys.argv[1:])
