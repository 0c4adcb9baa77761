"""The learning-curve figure of a run (as the thesis' Figs. 7.1, 7.2)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from rmfcli.outputs import atomic_path


def plot_curves(epochs_csv: Path, out_png: Path, title: str = "") -> Path | None:
    """Mean reward per epoch, actor and critic loss, success and collision rate; stage
    boundaries dashed. None when there is no epoch yet."""
    if not epochs_csv.exists():
        return None
    with epochs_csv.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def col(name: str) -> list[float]:
        return [float(r[name]) if r[name] not in ("", "nan") else math.nan for r in rows]

    steps = [s / 1000 for s in col("step")]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    panels = [
        (axes[0, 0], "mean_reward", "mean episode reward"),
        (axes[0, 1], "success_rate", "success / collision rate"),
        (axes[1, 0], "actor_loss", "actor loss"),
        (axes[1, 1], "critic_loss", "critic loss"),
    ]
    for ax, key, label in panels:
        ax.plot(steps, col(key), lw=1.4, label=key.replace("_", " "))
        if key == "success_rate":
            ax.plot(steps, col("collision_rate"), lw=1.2, color="tab:red", label="collision rate")
            ax.set_ylim(-0.02, 1.02)
            ax.legend(loc="best", fontsize=8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    stages = [int(float(r["stage"])) for r in rows]
    for i in range(1, len(rows)):
        if stages[i] != stages[i - 1]:
            for ax, *_ in panels:
                ax.axvline(steps[i - 1], color="grey", ls="--", lw=0.8)
    for ax in axes[1]:
        ax.set_xlabel("training steps (thousands)")
    fig.suptitle(title or "learning curves")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(out_png) as tmp:
            fig.savefig(tmp, dpi=90)
    finally:
        plt.close(fig)
    return out_png
