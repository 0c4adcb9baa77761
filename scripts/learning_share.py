"""The learning's share: the policy against both fields on the same worlds and seeds, behind the
same layer and without it, with 95 % intervals.

    python scripts/learning_share.py REPORT.json [REPORT.json ...] [--markdown]

Each REPORT is an `rmfcli evaluate --json` report; reports flown on the same worlds with the
same --seed and --episodes are paired episode by episode (episode i of a world uses seed S + i
in every report). Per report: success and collisions with Wilson 95 % intervals; against the
first report: the paired difference in success, points, with a bootstrap 95 % interval over
the paired episodes (10,000 resamples, seed 0).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of k successes in n, as fractions."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def outcomes(report: dict[str, Any]) -> dict[tuple[str, int], str]:
    """(world, seed) → outcome of every episode of an evaluate report."""
    return {
        (world, run["seed"]): run["outcome"]
        for world, summary in report["worlds"].items()
        for run in summary["runs"]
    }


def paired_difference(a: dict[Any, str], b: dict[Any, str]) -> tuple[float, float, float, int]:
    """b − a in success, points: the estimate and a bootstrap 95 % interval, over the
    episodes both reports flew."""
    keys = sorted(set(a) & set(b))
    if not keys:
        raise SystemExit("the reports share no (world, seed) episode: not paired")
    diff = np.array([(b[k] == "success") - (a[k] == "success") for k in keys], dtype=float)
    rng = np.random.default_rng(0)
    boot = diff[rng.integers(0, len(diff), (10_000, len(diff)))].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return 100 * diff.mean(), 100 * lo, 100 * hi, len(keys)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("reports", nargs="+", type=Path)
    args = parser.parse_args()
    loaded = [(p, json.loads(p.read_text())) for p in args.reports]
    base = outcomes(loaded[0][1])
    print(
        "| report | controller | layer | success | 95 % (Wilson) | collisions | 95 % (Wilson) | vs first, paired (95 % bootstrap) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for path, report in loaded:
        o = report["overall"]
        n, k, c = o["episodes"], o["successes"], o["collisions"]
        s_lo, s_hi = wilson(k, n)
        c_lo, c_hi = wilson(c, n)
        # Reports before the layer was pinned name its settings as ``safety_filter``.
        behind = report.get("safety_layer", report.get("safety_filter"))
        layer = "off" if behind is None else "on"
        if path == loaded[0][0]:
            vs = "—"
        else:
            d, lo, hi, m = paired_difference(base, outcomes(report))
            vs = f"{d:+.1f} ({lo:+.1f} … {hi:+.1f}) over {m}"
        print(
            f"| `{path}` | {report['controller']} | {layer} | {k}/{n} = {100 * k / n:.1f} % | "
            f"{100 * s_lo:.1f} … {100 * s_hi:.1f} % | {c} | {100 * c_lo:.1f} … {100 * c_hi:.1f} % "
            f"| {vs} |"
        )


if __name__ == "__main__":
    main()
