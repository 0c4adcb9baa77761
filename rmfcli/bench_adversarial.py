"""``make bench``'s adversarial section: the safety layer behind pilots that try to crash.

Each pilot of ``rmfcli.layer.adversaries`` flies behind the layer the shipped ``oa`` pins, in
every world of the confined suite (``episodes`` seeds a world, each episode at most
``episode_s`` of flight: the pilots reach no waypoint, and what matters is whether they hit
rock, most of which they do within seconds when bare). Per pilot: collisions, the closest
approach to any solid over the flight (the true distance of the trajectory to the world's
geometry, ``rmfcli.sim.clearance``, not the LiDAR's clipped range), and for every collision
the state at contact and why: ``blind cone`` (moving more steeply than the band's edge,
where the LiDAR does not look), ``approach speed`` (faster than the filter can stop for in
what the band saw one decision before), else ``minimum range`` (the rock reached inside the
LiDAR's minimum range unseen).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from rmfcli.layer.adversaries import ADVERSARIES, adversary
from rmfcli.layer.pilot import FilteredController


def _true_clearance(world: Any, positions: np.ndarray) -> np.ndarray:
    from rmfcli.sim.clearance import obstacle_distance

    d = np.full(len(positions), np.inf)
    for obstacle in world.obstacles:
        d = np.minimum(d, obstacle_distance(positions, obstacle))
    return d


def fly_adversary(
    world: Any, pilot_name: str, seed: int, layer: Any, features: Any, episode_s: float
) -> dict[str, Any]:
    """One episode of ``pilot_name`` behind ``layer`` (None: bare) in ``world``."""
    from rmfcli.sim.env import RmfEnv

    pilot = adversary(pilot_name, features, seed=seed)
    flown = pilot if layer is None else FilteredController(pilot, features, layer)
    # Jittered as evaluate's episodes are, so that a world's episodes differ.
    env = RmfEnv(world=world, features=features, spawn_jitter_m=0.2)
    try:
        obs, info = env.reset(seed=seed)
        if hasattr(flown, "reset"):
            flown.reset()
        positions = [np.asarray(info["position"], dtype=np.float64)]
        last_obs = obs
        collision = False
        velocity = np.zeros(3)
        steps = round(episode_s * env.config.decision_hz)
        for _ in range(steps):
            last_obs = obs
            obs, _, terminated, truncated, info = env.step(flown(obs))
            positions.append(np.asarray(info["position"], dtype=np.float64))
            velocity = -np.asarray(obs[3:6], dtype=np.float64)
            if info.get("collision"):
                collision = True
                break
            if terminated or truncated:
                break
    finally:
        env.close()
    track = np.array(positions)
    clearance = _true_clearance(world, track)
    row: dict[str, Any] = {
        "world": world.name,
        "seed": seed,
        "collision": collision,
        "time_s": round((len(track) - 1) / 10.0, 1),
        "closest_m": round(float(clearance.min()), 3),
    }
    if collision:
        speed = float(np.linalg.norm(velocity))
        elevation = math.degrees(math.asin(min(1.0, abs(velocity[2]) / max(speed, 1e-9))))
        bins = np.asarray(last_obs[6 : 6 + features.size], dtype=np.float64)
        seen_m = float(bins.min())
        # What the filter could still stop for at that speed: one decision of travel plus
        # the braking distance at half the box, beyond its stop distance.
        stoppable = speed * 0.1 + speed**2 / (2 * 0.5) + 0.5
        why = (
            "blind cone"
            if elevation > features.elevation_max_deg
            else "approach speed"
            if seen_m < stoppable and speed > 0.5
            else "minimum range"
        )
        row.update(
            {
                "speed_mps": round(speed, 2),
                "velocity_elevation_deg": round(elevation, 1),
                "nearest_bin_before_m": round(seen_m, 2),
                "position": [round(float(v), 2) for v in track[-1]],
                "why": why,
            }
        )
    return row


def bench_adversarial(
    episodes: int = 2, episode_s: float = 30.0, pilots: tuple[str, ...] = ADVERSARIES
) -> dict[str, Any]:
    """Every pilot behind the shipped ``oa``'s layer, ``episodes`` a confined-suite world."""
    from rmfcli.policies import shipped_policy
    from rmfcli.rl.policy_file import layer_of, load_policy
    from rmfcli.suites import suite_worlds

    policy = load_policy(shipped_policy("oa"))
    layer = layer_of(policy.metadata)
    worlds = [w.world for w in suite_worlds("confined")]
    out: dict[str, Any] = {
        "episodes_per_world": episodes,
        "episode_s": episode_s,
        "worlds": len(worlds),
        "layer": None if layer is None else layer.to_dict(),
        "pilots": {},
    }
    for name in pilots:
        t0 = time.perf_counter()
        rows = [
            fly_adversary(w, name, 1000 * i + k, layer, policy.features, episode_s)
            for i, w in enumerate(worlds)
            for k in range(episodes)
        ]
        closest = np.array([r["closest_m"] for r in rows])
        collisions = [r for r in rows if r["collision"]]
        out["pilots"][name] = {
            "episodes": len(rows),
            "collisions": len(collisions),
            "collision_rate": round(len(collisions) / len(rows), 4),
            "closest_m_percentiles": {
                str(q): round(float(np.percentile(closest, q)), 3) for q in (0, 1, 5, 25, 50)
            },
            "why": {
                w: sum(r["why"] == w for r in collisions)
                for w in ("blind cone", "approach speed", "minimum range")
            },
            "collision_episodes": collisions,
            "wall_s": round(time.perf_counter() - t0, 1),
        }
    return out


def markdown_rows(section: dict[str, Any]) -> list[str]:
    """The section's table: a row a pilot."""
    rows = [
        "",
        f"The shipped `oa`'s layer behind pilots that try to crash "
        f"(`rmfcli/bench_adversarial.py`): the {section['worlds']} confined-suite worlds, "
        f"{section['episodes_per_world']} episode(s) each, at most {section['episode_s']:g} s "
        "each; closest: the trajectory's true distance to the rock.",
        "",
        "| pilot | episodes | collisions | rate | closest p0 / p1 / p5 / p50 m | why |",
        "|---|---|---|---|---|---|",
    ]
    for name, p in section["pilots"].items():
        q = p["closest_m_percentiles"]
        why = ", ".join(f"{k} {v}" for k, v in p["why"].items() if v) or "—"
        rows.append(
            f"| {name} | {p['episodes']} | {p['collisions']} | {100 * p['collision_rate']:.1f} % "
            f"| {q['0']} / {q['1']} / {q['5']} / {q['50']} | {why} |"
        )
    return rows
