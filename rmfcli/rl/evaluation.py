"""The deterministic evaluation a training run writes after each stage."""

from __future__ import annotations

from typing import Any

import numpy as np

from rmfcli.flight import fly_episode
from rmfcli.sim.env import EnvConfig, RmfEnv

# Evaluation episodes use seeds far from any a training run draws, so layouts are held out.
EVAL_SEED_BASE = 1_000_000


def evaluate(controller: Any, env_cfg: EnvConfig, episodes: int, seed: int = 0) -> dict[str, Any]:
    """Fly ``episodes`` episodes with fixed seeds; the rate of each outcome
    (``rmfcli.flight.OUTCOMES``: success, collision, out of bounds, controller error, timeout)."""
    env = RmfEnv(config=env_cfg)
    try:
        results = [
            fly_episode(env, controller, seed=EVAL_SEED_BASE + 1000 * seed + i)
            for i in range(episodes)
        ]
    finally:
        env.close()
    n = max(len(results), 1)
    outcomes = [r.outcome for r in results]
    return {
        "episodes": len(results),
        "success_rate": outcomes.count("success") / n,
        "collision_rate": sum(r.collision for r in results) / n,
        "out_of_bounds_rate": outcomes.count("out_of_bounds") / n,
        "error_rate": outcomes.count("error") / n,
        "timeout_rate": outcomes.count("timeout") / n,
        "mean_time_s": float(np.mean([r.time_s for r in results])) if results else float("nan"),
        "mean_reward": float(np.mean([r.reward for r in results])) if results else float("nan"),
        "decision_ms": float(np.mean([r.decision_ms for r in results]))
        if results
        else float("nan"),
        "seed_base": EVAL_SEED_BASE + 1000 * seed,
    }
