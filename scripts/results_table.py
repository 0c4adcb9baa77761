"""Side-by-side Markdown table of `rmfcli evaluate --json` reports (docs/results.md).

.venv/bin/python scripts/results_table.py results/eval-oa.json results/eval-pf.json ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def label(report: dict) -> str:
    name = Path(str(report["controller"])).name
    return name + (" (collision-free wp)" if report.get("waypoint_set") == "collision-free" else "")


def main() -> None:
    reports = [json.loads(Path(p).read_text()) for p in sys.argv[1:]]
    worlds = list(reports[0]["worlds"])
    head = "| world | " + " | ".join(label(r) for r in reports) + " |"
    lines = [head, "|---|" + "---|" * len(reports)]
    for world in [*worlds, "overall"]:
        cells = []
        for r in reports:
            w = r["overall"] if world == "overall" else r["worlds"][world]
            cells.append(
                f"{w['successes']}/{w['episodes']} ✓, {w['collisions']} ✗, "
                f"clear. {w['min_clearance']:.2f} m, dev. {w['mean_path_deviation']:.2f} m, "
                f"{w['time_s']:.0f} s, {w['decision_ms']:.2f} ms"
            )
        lines.append(
            f"| {'**overall**' if world == 'overall' else world} | " + " | ".join(cells) + " |"
        )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
