"""``make bench``'s parallel-evaluation section: episodes/s of ``evaluate`` in this process,
on 2 local worker processes and on a local Ray cluster, measured in one run.

Each figure is the wall time of the whole ``evaluate`` call as a user runs it — worker start-up
(spawning, importing torch and PyBullet, loading the policy) and, for Ray, the cluster's own
start-up and shut-down included — over the same episodes; the Ray start-up is also timed on its
own. The configurations are run in turn, twice, and the better of each is kept: this machine's
second core is shared, and a burst of another job must not decide a ratio.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def bench_parallel(episodes: int = 30, rounds: int = 2) -> dict[str, Any]:
    """Episodes/s of the shipped policy through the ``straight`` world (its 3 waypoints, about
    100 s of flight an episode) for 1 worker, 2 workers and a local Ray cluster of 2 CPUs;
    the Ray cluster's start-up (``ray.init`` to the first task's result) and shut-down."""
    from rmfcli.evaluate import TASKS, ControllerSource, controller_spec, evaluate
    from rmfcli.policies import shipped_policy
    from rmfcli.sim.world_file import load_world

    world = load_world("straight")
    policy = shipped_policy("oa")
    if policy.is_file():
        spec, source = controller_spec(policy, None, TASKS), ControllerSource.of(policy, None)
        controller = "policies/oa.pt"
    else:  # an installation without the shipped policies: the baseline costs the same rays
        spec = controller_spec(None, "potential-field")
        source, controller = ControllerSource.of(None, "potential-field"), "potential-field"
    configurations: dict[str, dict[str, Any]] = {
        "1 worker (this process)": {"workers": 1},
        "2 local worker processes": {"workers": 2},
        "local Ray cluster, 2 CPUs": {"workers": 2, "ray_address": "auto"},
    }
    best: dict[str, float] = {}
    reports: dict[str, Any] = {}
    # The cores other jobs kept busy just before each configuration (this machine is shared:
    # a ratio measured beside another busy job says so).
    others: dict[str, list[float]] = {name: [] for name in configurations}
    for _ in range(rounds):
        for name, kwargs in configurations.items():
            others[name].append(busy_cores())
            t0 = time.perf_counter()
            reports[name] = evaluate(
                [world], spec, episodes=episodes, seed=0, source=source, **kwargs
            )
            wall = time.perf_counter() - t0
            best[name] = min(best.get(name, wall), wall)
    one = next(iter(best.values()))
    out: dict[str, Any] = {
        "world": world.name,
        "controller": controller,
        "episodes": episodes,
        "rounds": rounds,
        "cpus": os.cpu_count(),
        "configurations": {
            name: {
                "wall_s": wall,
                "episodes_per_s": episodes / wall,
                "speedup": one / wall,
                "successes": reports[name]["overall"]["successes"],
                "others_busy_cores": others[name],
            }
            for name, wall in best.items()
        },
        "ray_startup": bench_ray_startup(),
    }
    return out


def busy_cores(seconds: float = 2.0) -> float:
    """Cores busy over ``seconds`` (from /proc/stat; NaN elsewhere), while this process waits:
    what other jobs take from a measurement."""

    def sample() -> tuple[int, int]:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
        idle = fields[3] + fields[4]  # idle + iowait
        return sum(fields[:8]) - idle, sum(fields[:8])

    try:
        busy0, total0 = sample()
        time.sleep(seconds)
        busy1, total1 = sample()
    except (OSError, ValueError, IndexError):
        return float("nan")
    cpus = os.cpu_count() or 1
    return round(cpus * (busy1 - busy0) / max(total1 - total0, 1), 2)


def _noop(shared: None, item: int) -> int:
    return item


def _python_s(code: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    return time.perf_counter() - t0


def bench_ray_startup(rounds: int = 2) -> dict[str, float]:
    """Seconds: ``import ray`` (in a fresh interpreter, less the interpreter's own start); a
    local 2-CPU cluster from ``ray.init`` to the result of a first trivial task (a worker
    process started); ``ray.shutdown``. Best of ``rounds``."""
    import ray

    from rmfcli.parallel import connect_ray

    imports = min(_python_s("import ray") - _python_s("pass") for _ in range(rounds))
    out = {"import_s": imports, "start_s": float("inf"), "stop_s": float("inf")}
    for _ in range(rounds):
        t0 = time.perf_counter()
        with connect_ray("auto", num_cpus=2):
            ray.get(ray.remote(_noop).remote(None, 1))
            t1 = time.perf_counter()
        t2 = time.perf_counter()
        out["start_s"] = min(out["start_s"], t1 - t0)
        out["stop_s"] = min(out["stop_s"], t2 - t1)
    return out


def markdown_rows(pr: dict[str, Any]) -> list[str]:
    """The section's table rows and the sentence under them."""
    goals = {"2 local worker processes": "≥ ×1.5", "local Ray cluster, 2 CPUs": "≥ ×1.3"}
    rows = [
        f"| evaluate, {name} | {c['episodes_per_s']:.2f} episodes/s ({c['wall_s']:.1f} s for "
        f"{pr['episodes']}; {c['successes']}/{pr['episodes']} reached) | ×{c['speedup']:.2f} | "
        f"{goals.get(name, '')} |"
        for name, c in pr["configurations"].items()
    ]
    rs = pr["ray_startup"]
    seen = [x for c in pr["configurations"].values() for x in c.get("others_busy_cores", [])]
    busy = (
        f" Other jobs kept {min(seen):.1f}–{max(seen):.1f} of the {pr['cpus']} cores busy "
        "just before the configurations started (2 s samples). Where they do, the ratios "
        "measure the scheduler's shares, not the workers: Linux's autogroup scheduling gives "
        "each session one share of the cores, so this command's own worker processes share "
        "its one, while Ray's workers — started by Ray's daemon in a session of their own — "
        "get another beside it."
        if seen
        else ""
    )
    return [
        "| what | episodes/s | against 1 worker | goal |",
        "|---|---|---|---|",
        *rows,
        "",
        f"{pr['controller']} through `{pr['world']}`, {pr['episodes']} episodes, the whole "
        "`evaluate` call timed (worker start-up included; for Ray also the cluster's start-up "
        f"and shut-down), best of {pr.get('rounds', 2)} round(s). Ray's own cost: `import ray` "
        f"{rs['import_s']:.2f} s, a local 2-CPU cluster up to its first task's result "
        f"{rs['start_s']:.1f} s, its shut-down {rs['stop_s']:.1f} s.{busy}",
    ]


def merge_into(json_path: Path | None, section: str, value: Any) -> dict[str, Any]:
    """The report at ``json_path`` (a previous ``make bench``) with ``section`` replaced: what
    ``rmfcli bench --only`` writes back, so the other sections' figures stay as measured."""
    import json

    previous: dict[str, Any] = {}
    if json_path is not None and json_path.is_file():
        previous = json.loads(json_path.read_text())
    previous[section] = value
    return previous
