"""Parallel evaluation: local worker processes and a real local Ray cluster give the report the
sequential loop gives; a worker killed mid-episode is an error episode, counted, and the others
finish; bad --workers / --ray values are one line and exit code 2; nothing imports Ray unless
it is used."""

from __future__ import annotations

import functools
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.evaluate import ControllerSource, ControllerSpec, controller_spec, evaluate
from rmfcli.parallel import Failure, run_tasks
from rmfcli.sim.world import Box, World

# A short flight (two waypoints 2–3 m apart) past a box the LiDAR sees.
NEAR = World(
    "near",
    obstacles=(Box(center=(2.0, 1.5, 1.0), size=(0.6, 0.6, 2.0)),),
    floor_size=(12.0, 12.0),
    spawn=(0.0, 0.0, 1.5),
    waypoints=((2.0, 0.0, 1.5), (2.0, 3.0, 1.8)),
)
FIELD = ControllerSource("potential-field", baseline="potential-field")


def _timeless(report: dict[str, Any]) -> dict[str, Any]:
    """The report without its timings (a decision's wall time differs run to run)."""

    def strip(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "decision_ms"}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    return strip(json.loads(json.dumps(report, default=str)))


@pytest.fixture(scope="module")
def sequential() -> dict[str, Any]:
    spec = controller_spec(None, "potential-field")
    return evaluate([NEAR], spec, episodes=4, seed=3)


@pytest.fixture(scope="module")
def ray_cluster() -> Iterator[Any]:
    """A real local Ray cluster of 2 CPUs, stopped afterwards."""
    import ray

    ray.init(
        num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING
    )
    try:
        yield ray
    finally:
        ray.shutdown()


def test_episodes_differ_so_that_identical_reports_mean_something(
    sequential: dict[str, Any],
) -> None:
    runs = sequential["worlds"]["near"]["runs"]
    assert [r["seed"] for r in runs] == [3, 4, 5, 6]
    assert len({r["path_length_m"] for r in runs}) == 4
    assert sequential["overall"]["episodes"] == 4


def test_local_workers_give_the_sequential_report(sequential: dict[str, Any]) -> None:
    spec = controller_spec(None, "potential-field")
    done: list[int] = []
    report = evaluate(
        [NEAR],
        spec,
        episodes=4,
        seed=3,
        workers=2,
        source=FIELD,
        progress=lambda world, n, total: done.append(n),
    )
    assert _timeless(report) == _timeless(sequential)
    assert done == [0, 1, 2, 3, 4]  # one count over the whole evaluation, to the end


def test_a_local_ray_cluster_gives_the_sequential_report(
    sequential: dict[str, Any], ray_cluster: Any
) -> None:
    spec = controller_spec(None, "potential-field")
    report = evaluate([NEAR], spec, episodes=4, seed=3, ray_address="auto", source=FIELD)
    assert _timeless(report) == _timeless(sequential)
    assert ray_cluster.is_initialized()  # a cluster it joined is left running


class _DiesOnce:
    """A controller whose process is killed (SIGKILL, as the OOM killer does) on its 5th
    decision — once in the whole test: the first to create ``marker`` dies."""

    def __init__(self, inner: Any, marker: str) -> None:
        self.inner, self.marker, self.calls = inner, marker, 0

    def reset(self) -> None:
        self.calls = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        if self.calls == 5:
            try:
                os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                pass
            else:
                os.kill(os.getpid(), signal.SIGKILL)
        return np.asarray(self.inner(obs))


def _dying_spec(marker: str) -> ControllerSpec:
    spec = controller_spec(None, "potential-field")
    return replace(spec, make=functools.partial(_DiesOnce, spec.make(), marker))


def _check_one_killed(report: dict[str, Any], sequential: dict[str, Any]) -> None:
    runs = report["worlds"]["near"]["runs"]
    killed = [r for r in runs if r["outcome"] == "error"]
    assert report["overall"]["episodes"] == 4 and report["overall"]["errors"] == 1
    assert len(killed) == 1 and "died" in killed[0]["error"]
    assert killed[0]["seed"] in (3, 4, 5, 6)
    # The other three flew to the end, as they do sequentially.
    others = [r for r in runs if r is not killed[0]]
    expected = {r["seed"]: r["outcome"] for r in sequential["worlds"]["near"]["runs"]}
    assert [r["outcome"] for r in others] == [expected[r["seed"]] for r in others]


def test_a_killed_local_worker_is_an_error_episode_and_the_rest_finish(
    tmp_path: Path, sequential: dict[str, Any]
) -> None:
    marker = str(tmp_path / "killed")
    source = ControllerSource("dies", factory=functools.partial(_dying_spec, marker))
    spec = controller_spec(None, "potential-field")
    report = evaluate([NEAR], spec, episodes=4, seed=3, workers=2, source=source)
    assert Path(marker).exists()
    assert "SIGKILL" in next(r["error"] for r in report["worlds"]["near"]["runs"] if r["error"])
    _check_one_killed(report, sequential)


def test_a_killed_ray_worker_is_an_error_episode_and_the_rest_finish(
    tmp_path: Path, sequential: dict[str, Any], ray_cluster: Any
) -> None:
    # Ray's workers do not have tests/ on their path: this module travels by value.
    ray_cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    marker = str(tmp_path / "killed")
    source = ControllerSource("dies", factory=functools.partial(_dying_spec, marker))
    spec = controller_spec(None, "potential-field")
    report = evaluate([NEAR], spec, episodes=4, seed=3, ray_address="auto", source=source)
    assert Path(marker).exists()
    _check_one_killed(report, sequential)


def _square_or_raise(offset: int, x: int) -> int:
    if x == 2:
        raise ValueError("two is refused\nfor a reason")
    return x * x + offset


def test_run_tasks_keeps_order_and_reports_a_raising_task() -> None:
    for workers in (1, 2):
        out = run_tasks(_square_or_raise, 10, [0, 1, 2, 3], workers=workers)
        assert out[:2] == [10, 11] and out[3] == 19
        assert out[2] == Failure("ValueError: for a reason")


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--workers", "0"], "--workers"),
        (["--ray", "nowhere"], "HOST:PORT"),
        (["--ray", f"127.0.0.1:{_closed_port()}"], "no Ray cluster reachable"),
    ],
)
def test_bad_workers_or_ray_address_is_one_line(args: list[str], expected: str) -> None:
    t0 = time.perf_counter()
    res = CliRunner().invoke(
        cli, ["evaluate", "--controller", "potential-field", "--world", "straight", *args]
    )
    assert time.perf_counter() - t0 < 30
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in res.output


def test_nothing_imports_ray_unless_it_is_used() -> None:
    code = (
        "import sys\n"
        "from click.testing import CliRunner\n"
        "from rmfcli.cli import cli\n"
        "import rmfcli.evaluate, rmfcli.parallel, rmfcli.sweep\n"
        "for args in (['--help'], ['evaluate', '--help'], ['train', '--help']):\n"
        "    assert CliRunner().invoke(cli, args).exit_code == 0\n"
        "print('ray' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "False"


def test_bench_only_parallel_replaces_its_section_and_keeps_the_others(tmp_path: Path) -> None:
    from rmfcli.bench_parallel import markdown_rows, merge_into

    old = tmp_path / "benchmarks.json"
    old.write_text(json.dumps({"raycasting": {"x": 1}, "parallel": {"old": True}}))
    section = {
        "world": "straight",
        "controller": "potential-field",
        "episodes": 4,
        "rounds": 1,
        "configurations": {
            "1 worker (this process)": {"wall_s": 8.0, "episodes_per_s": 0.5, "speedup": 1.0, "successes": 4},
            "2 local worker processes": {"wall_s": 5.0, "episodes_per_s": 0.8, "speedup": 1.6, "successes": 4},
        },
        "ray_startup": {"import_s": 0.3, "start_s": 2.5, "stop_s": 1.2},
    }  # fmt: skip
    merged = merge_into(old, "parallel", section)
    assert merged["raycasting"] == {"x": 1} and merged["parallel"] is section
    rows = "\n".join(markdown_rows(section))
    assert "0.80 episodes/s (5.0 s for 4; 4/4 reached) | ×1.60 | ≥ ×1.5 |" in rows
    assert "up to its first task's result 2.5 s" in rows


def test_ray_auto_joins_only_the_cluster_ray_start_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Not Ray's own ``auto``, which joined whatever cluster ran here — another program's
    throwaway ``ray.init()`` — and lost its tasks when that program ended (NodeDiedError)."""
    import ray._private.utils as ray_utils

    from rmfcli.parallel import _started_cluster

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(ray_utils, "read_ray_address", lambda *a: None)
    assert _started_cluster() is None  # no `ray start` here: a local cluster of its own
    monkeypatch.setattr(ray_utils, "read_ray_address", lambda *a: f"127.0.0.1:{_closed_port()}")
    assert _started_cluster() is None  # one that stopped without `ray stop`: the same
    with socket.socket() as head:
        head.bind(("127.0.0.1", 0))
        head.listen()
        address = f"127.0.0.1:{head.getsockname()[1]}"
        monkeypatch.setattr(ray_utils, "read_ray_address", lambda *a: address)
        assert _started_cluster() == address
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.5:6379")
    assert _started_cluster() == "10.0.0.5:6379"  # as for Ray itself
