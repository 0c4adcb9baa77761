"""The deterministic evaluation a training run writes after each stage."""

from __future__ import annotations

from typing import Any

import numpy as np

from rmfcli.flight import fly_episode
from rmfcli.sim.env import EnvConfig, RmfEnv

# Evaluation episodes use seeds far from any a training run draws, so layouts are held out.
EVAL_SEED_BASE = 1_000_000


def evaluate(controller: Any, env_cfg: EnvConfig, episodes: int, seed: int = 0) -> dict[str, Any]:
    """Fly ``episodes`` episodes with fixed seeds; success, collision and timeout rates."""
    env = RmfEnv(config=env_cfg)
    try:
        results = [
            fly_episode(env, controller, seed=EVAL_SEED_BASE + 1000 * seed + i)
            for i in range(episodes)
        ]
    finally:
        env.close()
    n = max(len(results), 1)
    success = sum(r.success for r in results)
    collisions = sum(r.collision for r in results)
    return {
        "episodes": len(results),
        "success_rate": success / n,
        "collision_rate": collisions / n,
        "timeout_rate": (len(results) - success - collisions) / n,
        "mean_time_s": float(np.mean([r.time_s for r in results])) if results else float("nan"),
        "mean_reward": float(np.mean([r.reward for r in results])) if results else float("nan"),
        "decision_ms": float(np.mean([r.decision_ms for r in results]))
        if results
        else float("nan"),
        "seed_base": EVAL_SEED_BASE + 1000 * seed,
    }
