"""Side-by-side Markdown table of `rmfcli evaluate --json` reports (docs/results.md).

.venv/bin/python scripts/results_table.py results/eval-oa.json results/eval-pf.json ...
.venv/bin/python scripts/results_table.py --groups results/confined-*.json   # per kind/level
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def label(report: dict) -> str:
    name = Path(str(report["controller"])).name
    return name + (" (collision-free wp)" if report.get("waypoint_set") == "collision-free" else "")


def groups_table(reports: list[dict]) -> str:
    """Success / collisions per group of a suite (``--groups``), one column a report."""
    groups = list(reports[0]["groups"])
    lines = [
        "| group | " + " | ".join(label(r) for r in reports) + " |",
        "|---|" + "---|" * len(reports),
    ]
    for group in [*groups, "overall"]:
        cells = []
        for r in reports:
            w = r["overall"] if group == "overall" else r["groups"][group]
            cells.append(f"{w['successes']}/{w['episodes']} ✓, {w['collisions']} ✗")
        name = "**overall**" if group == "overall" else group
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    args = sys.argv[1:]
    if args and args[0] == "--groups":
        print(groups_table([json.loads(Path(p).read_text()) for p in args[1:]]))
        return
    reports = [json.loads(Path(p).read_text()) for p in args]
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
