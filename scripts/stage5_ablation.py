"""What each ingredient of the confined stage adds (docs/training.md): stage 5 trained from the
shipped stage-4 policy at one budget, each variant leaving one ingredient out, every variant
evaluated on the same held-out episodes.

    .venv/bin/python scripts/stage5_ablation.py --variant no-privileged-expert --steps 40000 \
        --out runs/ablation

Variants:
- ``full``: the default preset's stage 5 (privileged expert, LiDAR noise, randomisation);
- ``no-privileged-expert``: the vortex field as the expert, as in stages 1–4;
- ``no-randomisation``: clean LiDAR, no disturbance, latency or mounting offsets;
- ``no-stage-5``: the stage-4 policy itself, not trained further (evaluation only).

Each run folder gets ``heldout.json``: the same held-out legs of the full stage 5 for every
variant, each flown behind the same safety filter and detour (the trainer's own ``stage-5/eval.json`` is flown in the variant's environment);
``--suite-subset`` also flies one
seed per kind and difficulty of the confined suite (9 worlds, 2 episodes each) into
``suite.json``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

VARIANTS = ("full", "no-privileged-expert", "no-randomisation", "no-stage-5")


def suite_subset() -> tuple[list, list[str]]:  # type: ignore[type-arg]
    from rmfcli.sim.generate import generate_world
    from rmfcli.suites import CONFINED_SEED_BASE, confined_entries

    picked = [e for e in confined_entries() if e[1] == CONFINED_SEED_BASE]
    return [generate_world(k, s, d) for k, s, d, _ in picked], [g for *_, g in picked]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--variant", choices=VARIANTS, required=True)
    ap.add_argument("--steps", type=int, default=40_000)
    ap.add_argument("--demo-steps", type=int, default=20_000)
    ap.add_argument("--init", type=Path, default=Path("policies/oa.pt"))
    ap.add_argument("--out", type=Path, default=Path("runs/ablation"))
    ap.add_argument("--suite-subset", action="store_true")
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--num-envs", type=int, default=1)
    args = ap.parse_args()

    from rmfcli.evaluate import controller_spec, evaluate
    from rmfcli.rl.config import ConfinedConfig, preset_config
    from rmfcli.rl.train import train

    out = args.out / args.variant
    cfg = preset_config(
        "default",
        "oa",
        (5,),
        steps=args.steps,
        num_envs=args.num_envs,
        eval_episodes=args.eval_episodes,
    )
    cfg = replace(cfg, expert=replace(cfg.expert, demo_steps=args.demo_steps))
    if args.variant == "no-privileged-expert":
        cfg = replace(cfg, confined=replace(cfg.confined, privileged_expert=False))
    elif args.variant == "no-randomisation":
        cfg = replace(cfg, confined=ConfinedConfig(privileged_expert=True))
    if args.variant == "no-stage-5":
        out.mkdir(parents=True, exist_ok=True)
        policy = args.init
    else:
        train(cfg, out, init_policy=args.init, show_progress=False)
        policy = out / "policy.pt"
    # Every variant on the same held-out legs of the full stage 5 (noise and randomisation on),
    # whatever it was trained with: ``stage-5/eval.json`` is each variant's own environment.
    from rmfcli.layer.pilot import FilteredController
    from rmfcli.layer.settings import LayerSettings
    from rmfcli.outputs import write_json
    from rmfcli.rl.evaluation import evaluate as stage_evaluate
    from rmfcli.rl.factory import env_config
    from rmfcli.rl.policy_file import load_policy

    # Every variant flies behind the same filter and detour (today's defaults), as the shipped
    # policy does: the variants differ in their training only.
    actor = load_policy(policy)
    flown = FilteredController(actor, actor.features, LayerSettings())
    full = preset_config("default", "oa", (5,))
    heldout = stage_evaluate(flown, env_config(full, 5), args.eval_episodes)
    write_json(out / "heldout.json", heldout)
    print(args.variant, "held-out legs", heldout["success_rate"], heldout["collision_rate"])
    if args.suite_subset:
        worlds, groups = suite_subset()
        spec = controller_spec(policy, None, safety_filter="on")
        report = evaluate(worlds, spec, episodes=2, seed=7, groups=groups)
        (out / "suite.json").write_text(json.dumps(report["overall"], indent=2) + "\n")
        print(args.variant, report["overall"])


if __name__ == "__main__":
    main()
