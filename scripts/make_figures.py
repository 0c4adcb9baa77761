"""Regenerate the README's flight picture: a controller flown through a bundled world, from above.

    .venv/bin/python scripts/make_figures.py [--world straight] [--policy policies/oa.pt]

Without --policy it flies the potential-field baseline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rmfcli.controllers import PotentialFieldController
from rmfcli.flight import fly_episode
from rmfcli.sim.env import RmfEnv
from rmfcli.sim.world_file import load_world
from rmfcli.sim.world_plot import plot_world


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--world", default="straight")
    parser.add_argument("--policy", type=Path, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    world = load_world(args.world)
    env = RmfEnv(world=world)
    if args.policy is not None:
        from rmfcli.rl.policy_file import load_policy

        controller = load_policy(args.policy)
        label = args.policy.name
    else:
        controller = PotentialFieldController(env.config.features)
        label = "potential field"
    result = fly_episode(env, controller, seed=args.seed)
    env.close()
    outcome = "success" if result.success else ("collision" if result.collision else "timeout")
    title = (
        f"{world.name}: {label}, {outcome}, {result.waypoints_reached}/{result.waypoints_total} "
        f"waypoints, {result.time_s:.0f} s, {result.path_length_m:.0f} m"
    )
    out = args.out or Path("docs/img") / f"flight-{world.name}.png"
    plot_world(world, out, trajectories=[result.trajectory], labels=[label], title=title)
    print(f"{title} → {out}")


if __name__ == "__main__":
    main()
