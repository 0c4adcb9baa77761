"""``make bench``'s closed-loop section: what replaying a long flight costs in memory, and how
fast a map is built from a recording and flown.

* memory: a synthetic 10-minute mine flight (6,000 puck-lite scans of 28,800 points) replayed
  with the recorded scans by ``rmfcli replay`` in a process of its own; its resident memory is
  sampled every 0.2 s, and the peak is the kernel's high-water mark (``VmHWM``). Per-scan growth is the
  slope of the resident memory over the scans the replay had used at each sample, over the
  second half of the flight (the first holds the imports and the first window of scans).
  The scans are replayed unfiltered (``--no-filter``): SOR of 6,000 scans is 5 minutes of
  this machine and its masks are cached in fixed-size chunks (``rmfcli.sor_cache``), not held.
* map: ``rmfcli map`` of the bundled 300-scan flight at 0.1 m voxels, and the fidelity of the
  map-simulated scans against the recorded ones;
* map-mode replay: ``rmfcli replay --sensor map`` of the bundled flight, × real time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

LONG_FLIGHT_S = 600.0
SAMPLE_S = 0.2


def _memory_mb(pid: int) -> tuple[float, float] | None:
    """(resident, peak resident) of a running process, MB; None once it is gone."""
    try:
        fields = dict(
            line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
        )
        return int(fields["VmRSS"].split()[0]) / 1024.0, int(fields["VmHWM"].split()[0]) / 1024.0
    except (OSError, KeyError, ValueError):
        return None


def bench_long_replay(duration_s: float = LONG_FLIGHT_S) -> dict[str, Any]:
    """Peak and per-scan growth of resident memory replaying a ``duration_s`` flight."""
    from rmfcli.dataset import MineConfig, generate_mine_bag

    with tempfile.TemporaryDirectory(prefix="rmfcli-bench-") as tmp:
        bag = Path(tmp) / "long.bag"
        t0 = time.perf_counter()
        generate_mine_bag(bag, MineConfig(seed=0, duration_s=duration_s))
        generate_s = time.perf_counter() - t0
        report = Path(tmp) / "replay.json"
        cmd = [sys.executable, "-m", "rmfcli", "replay", str(bag), "--no-filter",
               "--controller", "potential-field", "--json", str(report)]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        samples: list[tuple[float, float]] = []
        peak_mb = 0.0
        while proc.poll() is None:
            memory = _memory_mb(proc.pid)
            if memory is not None and memory[0] > 0:  # 0: the process is exiting
                samples.append((time.perf_counter() - t0, memory[0]))
                peak_mb = max(peak_mb, memory[1])
            time.sleep(SAMPLE_S)
        _, stderr = proc.communicate()
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"the long replay failed: {stderr.strip()[-500:]}")
        r = json.loads(report.read_text())
    # Samples are in wall time; the replay walks the scans at a steady pace after its start,
    # so the second half of the samples is the second half of the flight.
    half = samples[len(samples) // 2 :]
    scans = r["scans_used"]
    growth_mb = half[-1][1] - half[0][1] if len(half) > 1 else 0.0
    span = (half[-1][0] - half[0][0]) / max(samples[-1][0] - samples[0][0], 1e-9)
    return {
        "flight_s": duration_s,
        "scans": r["scans"],
        "scans_used": scans,
        "generate_s": round(generate_s, 1),
        "replay_wall_s": round(wall, 1),
        "flown_s": r["time_s"],
        "waypoints": f"{r['waypoints_reached']}/{r['waypoints_total']}",
        "peak_rss_mb": round(peak_mb, 1),
        "rss_first_sample_mb": round(samples[0][1], 1) if samples else None,
        "rss_second_half_mb": [round(half[0][1], 1), round(half[-1][1], 1)] if half else None,
        "growth_kb_per_scan": round(1024.0 * growth_mb / max(span * scans, 1.0), 2),
    }


def bench_map_and_fly() -> dict[str, Any]:
    """``rmfcli map`` of the bundled flight (seconds, voxels, triangles, fidelity) and a
    ``--sensor map`` replay of it (× real time), each as a user runs it."""
    from rmfcli.dataset import bundled_bag

    bag = bundled_bag()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="rmfcli-bench-") as tmp:
        summary = Path(tmp) / "map.json"
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "rmfcli", "map", str(bag), "-o", str(Path(tmp) / "map.yaml"),
             "--voxel", "0.1", "--json", str(summary)],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        out["map_command_s"] = round(time.perf_counter() - t0, 2)
        out["map"] = json.loads(summary.read_text())
        report = Path(tmp) / "replay.json"
        subprocess.run(
            [sys.executable, "-m", "rmfcli", "replay", str(bag), "--sensor", "map",
             "--json", str(report)],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        r = json.loads(report.read_text())
        out["map_replay"] = {
            k: r.get(k)
            for k in ("controller", "waypoints_reached", "waypoints_total", "collisions",
                      "min_clearance", "time_s", "wall_s", "speed_x_real_time", "fidelity", "map")
        }  # fmt: skip
    return out


def bench_closed_loop(quick: bool = False) -> dict[str, Any]:
    """Both parts; ``quick`` replays a 60 s flight instead of 10 minutes."""
    return {
        "long_replay": bench_long_replay(60.0 if quick else LONG_FLIGHT_S),
        **bench_map_and_fly(),
    }


def markdown_rows(cl: dict[str, Any]) -> list[str]:
    """The section's table rows and the sentences under them."""
    lr = cl["long_replay"]
    mp, fr = cl.get("map", {}), cl.get("map_replay", {})
    fid = (fr.get("fidelity") or mp.get("fidelity") or {}) if fr or mp else {}
    share = fid.get("share_within_voxel")
    rows = [
        "| what | measured | goal |",
        "|---|---|---|",
        f"| replay of a {lr['flight_s'] / 60:.0f}-minute flight ({lr['scans']:,} puck-lite scans, "
        f"scans mode): peak resident memory | {lr['peak_rss_mb']:,.0f} MB | < 1,500 MB |",
        f"| the same: growth over the second half of the flight | "
        f"{lr['growth_kb_per_scan']:.1f} kB a scan (a scan is 346 kB) | none |",
        f"| `rmfcli map` of the bundled flight (300 scans, 0.1 m voxels), whole command | "
        f"{cl.get('map_command_s', float('nan')):.1f} s | ≤ 30 s |",
        f"| replay with `--sensor map` of the bundled flight | "
        f"×{fr.get('speed_x_real_time') or float('nan'):.1f} real time "
        f"({fr.get('waypoints_reached')}/{fr.get('waypoints_total')} waypoints, "
        f"{fr.get('collisions')} collisions) | ≥ ×10 |",
    ]
    if share is not None:
        rows.append(
            f"| map fidelity: recorded points within one voxel of a map-simulated hit | "
            f"{100 * share:.1f} % | ≥ 95 % |"
        )
    return [
        *rows,
        "",
        f"The long replay flew {lr['flown_s']:.0f} s ({lr['waypoints']} waypoints) in "
        f"{lr['replay_wall_s']:.0f} s, using {lr['scans_used']:,} of the scans; generating the "
        f"flight took {lr['generate_s']:.0f} s.",
    ]
