"""What the scipy SOR backend costs on one core, and what did not make it faster.

Pins itself to one core, takes two 28,800-point puck-lite scans of the synthetic mine (as
``make bench`` does), and times the k = 40 cKDTree query — the part that dominates — under the
settings tried: leaf size, balanced or sliding-midpoint tree, query order, and a distance bound
with an exact re-query of the points it cuts off. Run: ``.venv/bin/python scripts/scipy_sor_study.py``.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from rmfcli.bench import _median_time_s
from rmfcli.bench_data import _scans

K = 40


def _ms(fn: Callable[[], Any], repeats: int = 5) -> float:
    return 1e3 * _median_time_s(fn, repeats, warmup=1)


def _bounded(tree: Any, q: np.ndarray, bound: float) -> None:
    d, _ = tree.query(q, k=K, workers=1, distance_upper_bound=bound)
    cut = ~np.isfinite(d[:, -1])
    if cut.any():  # exact again for the points whose k-th neighbour lies beyond the bound
        tree.query(q[cut], k=K, workers=1)


def main() -> None:
    os.sched_setaffinity(0, {0})
    for n, pts32 in enumerate(_scans(2)):
        pts = pts32.astype(np.float64)
        print(f"scan {n}: {len(pts)} points, one core, k = {K}")
        for leaf in (8, 16, 32, 64):
            for balanced in (False, True):
                tree = cKDTree(pts, leafsize=leaf, balanced_tree=balanced, compact_nodes=balanced)
                build = _ms(functools.partial(cKDTree, pts, leafsize=leaf, balanced_tree=balanced))
                raw = _ms(functools.partial(tree.query, pts, k=K, workers=1))
                ordered = pts[tree.indices]
                in_order = _ms(functools.partial(tree.query, ordered, k=K, workers=1))
                print(
                    f"  leafsize {leaf:2d} balanced {balanced!s:5}: build {build:5.1f} ms, "
                    f"query {raw:6.1f} ms, query in tree order {in_order:6.1f} ms"
                )
        tree = cKDTree(pts, leafsize=32, balanced_tree=False, compact_nodes=False)
        ordered = pts[tree.indices]
        kth = tree.query(ordered, k=K, workers=1)[0][:, -1]
        for pct in (50, 90, 99):
            bound = float(np.percentile(kth, pct))
            print(
                f"  bound at the {pct}th percentile of the k-th distance ({bound:.2f} m) + "
                f"exact re-query: {_ms(functools.partial(_bounded, tree, ordered, bound)):6.1f} ms"
            )


if __name__ == "__main__":
    main()
