"""Top view of a replay: the recorded cloud (SOR-kept points, every 10th scan, by height), the
reference path, the waypoints and the flown trajectories of one or more `rmfcli replay --json`
reports (docs/results.md, README).

    .venv/bin/python scripts/replay_figure.py results/replay-oa.json results/replay-oa-nosor.json \
        results/replay-pf.json --labels "oa.pt, SOR" "oa.pt, no SOR" \
        "potential field (classic), SOR" --out docs/img/replay-mine.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("reports", type=Path, nargs="+")
    parser.add_argument("--labels", nargs="*", default=None)
    parser.add_argument("--out", type=Path, default=Path("docs/img/replay-mine.png"))
    parser.add_argument("--every", type=int, default=10, help="use every n-th scan for the cloud")
    args = parser.parse_args()
    reports = [json.loads(p.read_text()) for p in args.reports]
    labels = args.labels or [Path(str(r["controller"])).name for r in reports]

    from rmfcli.replay import SorMasks, load_recording, reference_and_waypoints

    recording = load_recording(reports[0]["source"])
    sor = None
    settings = reports[0]["settings"]
    if settings.get("sor"):
        from rmfcli.filtering import SorParams

        sor = SorParams(**settings["sor"])
    masks = SorMasks.of(recording, sor)
    pts = []
    for i in range(0, len(recording.clouds), args.every):
        T = recording.T_world_sensor[i]
        p = recording.clouds[i][masks(i)]
        pts.append(p @ T[:3, :3].T + T[:3, 3])
    cloud = np.concatenate(pts)
    reference, waypoints, _ = reference_and_waypoints(recording, settings["waypoint_spacing_m"])

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 6.5))
    order = np.argsort(cloud[:, 2])
    sc = ax.scatter(
        cloud[order, 0], cloud[order, 1], c=cloud[order, 2], s=0.2, cmap="Greys", alpha=0.5
    )
    fig.colorbar(sc, ax=ax, label="point height [m]", fraction=0.04)
    ax.plot(
        reference[:, 0],
        reference[:, 1],
        color="tab:green",
        lw=1.5,
        label="reference (planner path)",
    )
    ax.scatter(
        waypoints[:, 0], waypoints[:, 1], color="tab:green", s=18, zorder=3, label="waypoints"
    )
    # Green is the reference's; the flights take the other colours of the cycle.
    colours = ["tab:blue", "tab:orange", "tab:red", "tab:purple", "tab:brown", "tab:pink"]
    for i, (report, label) in enumerate(zip(reports, labels, strict=True)):
        traj = np.asarray(report["trajectory"])
        ax.plot(
            traj[:, 0],
            traj[:, 1],
            color=colours[i % len(colours)],
            lw=1.6,
            label=(
                f"{label}: {report['waypoints_reached']}/{report['waypoints_total']} wp, "
                f"dev. {report['mean_path_deviation']:.2f}/{report['max_path_deviation']:.2f} m, "
                f"clear. {report['min_clearance']:.2f} m"
            ),
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    note = (
        "SYNTHETIC mine dataset"
        if "SYNTHETIC" in str(reports[0].get("note"))
        else Path(reports[0]["source"]).name
    )
    ax.set_title(f"replay against recorded LiDAR — {note}")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
