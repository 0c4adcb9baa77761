"""Plot stage-1 learning curves of two runs against environment steps (docs/results.md).

    .venv/bin/python scripts/compare_presets.py runs/oa-thesis-stage1 runs/oa-default-v2 \
        --out docs/img/presets-stage1.png

The default preset's expert demonstrations are environment steps too: its curve is shifted
right by them, so both curves count every step flown.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import yaml


def stage1(run: Path) -> tuple[list[float], list[float], list[float], int, str]:
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    demo = int(cfg["expert"]["demo_steps"]) if cfg["expert"]["demo_steps"] else 0
    with (run / "epochs.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["stage"] == "1"]
    steps = [(float(r["step"]) + demo) / 1000 for r in rows]
    success = [float(r["success_rate"]) for r in rows]
    collision = [float(r["collision_rate"]) for r in rows]
    return steps, success, collision, demo, str(cfg["preset"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=Path("docs/img/presets-stage1.png"))
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    for run in args.runs:
        steps, success, collision, demo, preset = stage1(run)
        label = f"{preset} preset" + (f" (after {demo // 1000}k expert steps)" if demo else "")
        (line,) = ax.plot(steps, success, marker="o", ms=3, label=f"{label}: success")
        ax.plot(steps, collision, ls="--", color=line.get_color(), label=f"{preset}: collisions")
    ax.set_xlabel("environment steps (thousands), stage 1")
    ax.set_ylabel("rate per 2,000-step epoch (training episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
