"""``make bench``'s SOR-on-workers section: ``filter`` of the bundled mine flight with 1 worker
and with 2, measured in one run (``rmfcli bench --only sor-workers`` measures it alone).

Each figure is the wall time of the whole ``filter_bag`` call, as ``rmfcli filter`` makes it:
reading and decoding the bag, the SOR, writing the output bag — and, for 2 workers, their
start-up (a fresh interpreter each, importing numpy and Open3D). Every worker is one thread on
one core (``rmfcli.filtering.sor_results``), the one in this process included, so the ratio is
what a second core buys. The configurations run in turn, ``rounds`` times, and the better time
of each is kept: this machine's second core is shared, and a burst of another job must not
decide a ratio. The outputs of every run are compared, byte for byte.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from pathlib import Path
from typing import Any

GOAL_SPEEDUP = 1.5


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def bench_sor_workers(rounds: int = 3, workers: tuple[int, ...] = (1, 2)) -> dict[str, Any]:
    """Wall seconds of ``filter`` (SOR k 40, n 0.01) of the bundled flight for each number of
    ``workers``, best of ``rounds``; the speed-up of each over the first; whether every
    output was the same."""
    from rmfcli.bags import open_bag
    from rmfcli.bags.pipelines import filter_bag
    from rmfcli.bench_parallel import busy_cores
    from rmfcli.dataset import bundled_bag
    from rmfcli.filtering import SorParams

    bag = bundled_bag()
    params = SorParams()
    best: dict[int, float] = {}
    others: dict[int, list[float]] = {w: [] for w in workers}
    digests: set[str] = set()
    summary: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="rmfcli-bench-sor-") as tmp:
        for _ in range(rounds):
            for n in workers:
                out = Path(tmp) / f"filtered{bag.suffix}"
                others[n].append(busy_cores())
                t0 = time.perf_counter()
                with open_bag(bag) as b:
                    summary = filter_bag(b, params, out, workers=n)
                wall = time.perf_counter() - t0
                best[n] = min(best.get(n, wall), wall)
                digests.add(_sha256(out))
                out.unlink()
    scans = len(summary["scans"])
    first = best[workers[0]]
    return {
        "bag": bag.name,
        "scans": scans,
        "points": summary["points_in"],
        "sor": params.to_dict(),
        "backend": summary["backend"],
        "rounds": rounds,
        "cpus": os.cpu_count(),
        "configurations": {
            str(n): {
                "workers": n,
                "wall_s": wall,
                "ms_per_scan": 1e3 * wall / max(scans, 1),
                "speedup": first / wall,
                "others_busy_cores": others[n],
            }
            for n, wall in best.items()
        },
        "identical_outputs": len(digests) == 1,
        "goal_speedup": GOAL_SPEEDUP,
    }


def markdown_rows(sw: dict[str, Any]) -> list[str]:
    """The section's table and the sentences under it."""
    rows = []
    for c in sw["configurations"].values():
        n = c["workers"]
        what = "1 worker (this process, one core)" if n == 1 else f"{n} worker processes"
        goal = f"≥ ×{sw['goal_speedup']:.1f}" if n == 2 else ""
        rows.append(
            f"| `filter`, {what} | {c['wall_s']:.1f} s ({c['ms_per_scan']:.0f} ms a scan) | "
            f"×{c['speedup']:.2f} | {goal} |"
        )
    seen = [x for c in sw["configurations"].values() for x in c.get("others_busy_cores", [])]
    busy = (
        f" Other jobs kept {min(seen):.1f}–{max(seen):.1f} of the {sw['cpus']} cores busy just "
        "before the runs started (2 s samples)."
        if seen
        else ""
    )
    same = "the same" if sw["identical_outputs"] else "NOT the same"
    return [
        "| what | wall time | against 1 worker | goal |",
        "|---|---|---|---|",
        *rows,
        "",
        f"The bundled mine flight ({sw['scans']} scans, {sw['points']:,} points), SOR k "
        f"{sw['sor']['k']}, n {sw['sor']['std_ratio']} ({sw['backend']}), to a bag: the whole "
        "`filter` timed (reading, decoding, SOR, writing; the workers' start-up included), one "
        f"thread a worker, best of {sw['rounds']} round(s). The output bags were {same}, byte "
        f"for byte.{busy}",
    ]
