"""The non-learned baselines on the training stages' held-out evaluation episodes.

The same 100 deterministic episodes per stage that ``rmfcli train`` evaluates its policy on
(``rmfcli.rl.evaluation``, seeds 1,000,000 + i, default preset environments), so the numbers
sit beside a run's ``stage-N-eval.json`` (docs/training.md).

    .venv/bin/python scripts/baseline_stages.py potential-field vortex-field > results/baseline-stages.json
"""

from __future__ import annotations

import json
import sys

from rmfcli.controllers import BASELINES, PotentialFieldController, baseline_gains
from rmfcli.rl.config import preset_config
from rmfcli.rl.evaluation import evaluate
from rmfcli.rl.factory import env_config


def main() -> None:
    names = sys.argv[1:] or list(BASELINES)
    cfg = preset_config("default", "oa", (1, 2, 3, 4))
    out: dict[str, dict[str, object]] = {}
    for name in names:
        out[name] = {}
        for stage in (1, 2, 3, 4):
            env_cfg = env_config(cfg, stage)
            field = PotentialFieldController(env_cfg.features, baseline_gains(name))
            result = evaluate(field, env_cfg, episodes=100, seed=0)
            out[name][str(stage)] = result
            print(name, stage, result["success_rate"], result["collision_rate"], file=sys.stderr)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
