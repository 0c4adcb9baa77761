"""Which LiDAR and feature layout sees a confined world's nearest rock? (docs/training.md)

For free poses along the routes of generated tunnels, mines and shafts, compares the nearest
solid (the exact clearance, ``world_distance``) with what each layout's 24 or 40 distance
features report (their minimum): the excess is how much farther the features put the nearest
rock than it is — rock the sensor's band or the bins miss (a roof or a floor close above or
below, a column between two rays). Poses with a roof within 1.5 m overhead are summed apart.

    .venv/bin/python scripts/feature_layout_study.py --out results/feature-layouts.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rmfcli.features import FeatureParams, RangeImageFeatures
from rmfcli.sim.clearance import world_distance
from rmfcli.sim.generate import KINDS, generate_world
from rmfcli.sim.lidar import Lidar
from rmfcli.sim.mesh import world_mesh
from rmfcli.sim.raycast import MeshRaycaster

LAYOUTS = {
    "thesis: os1-64, 8 × 3 over ±22.5°": ("os1-64", FeatureParams()),
    "os0-64, 8 × 3 over ±45°": (
        "os0-64",
        FeatureParams(elevation_min_deg=-45, elevation_max_deg=45),
    ),
    "os0-64, 8 × 5 over ±45°": (
        "os0-64",
        FeatureParams(stacks=5, elevation_min_deg=-45, elevation_max_deg=45),
    ),
    "puck-lite, 8 × 3 over ±22.5° (the recordings)": ("puck-lite", FeatureParams()),
}


def poses(world, rng: np.random.Generator, n: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Free points near the route, metres, {w}: where a mission flies."""
    route = np.vstack([np.asarray(world.spawn), world.waypoint_array()])
    seg = rng.integers(len(route) - 1, size=4 * n)
    u = rng.random(4 * n)[:, None]
    p = route[seg] * (1 - u) + route[seg + 1] * u + rng.normal(0.0, 0.4, (4 * n, 3))
    p = p[world_distance(p, world) > 0.3]
    return p[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--poses", type=int, default=150)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows: dict[str, dict[str, list[float]]] = {k: {"excess": [], "under_roof": []} for k in LAYOUTS}
    for kind in KINDS:
        for seed in range(args.seeds):
            world = generate_world(kind, 2_000_000 + seed, 0.5)
            pts = poses(world, rng, args.poses)
            nearest = world_distance(pts, world)
            up = MeshRaycaster(*world_mesh(world)).cast(
                pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))
            )
            for name, (profile, params) in LAYOUTS.items():
                lidar = Lidar(profile)
                lidar.set_world(world)
                features = RangeImageFeatures(lidar.directions_body, params)
                for p, d, h in zip(pts, nearest, up, strict=True):
                    f = features(lidar.scan(p, np.eye(3)))
                    excess = float(min(f.min(), 20.0) - d)
                    rows[name]["excess"].append(excess)
                    if np.isfinite(h) and h < 1.5:  # a roof within 1.5 m overhead
                        rows[name]["under_roof"].append(excess)
                lidar.close()
    summary = {}
    for name, r in rows.items():
        ex, roof = np.asarray(r["excess"]), np.asarray(r["under_roof"])
        summary[name] = {
            "poses": len(ex),
            "excess_median_m": round(float(np.median(ex)), 3),
            "excess_p90_m": round(float(np.percentile(ex, 90)), 3),
            "within_0.1_m": round(float(np.mean(ex <= 0.1)), 3),
            "under_roof_poses": len(roof),
            "under_roof_excess_p90_m": round(float(np.percentile(roof, 90)), 3)
            if len(roof)
            else None,
            "under_roof_within_0.1_m": round(float(np.mean(roof <= 0.1)), 3) if len(roof) else None,
        }
        print(f"{name:48s} {summary[name]}")
    if args.out is not None:
        args.out.write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
