"""``rmfcli filter --workers``: the SOR on worker processes writes the same bytes as one worker,
a bad count is one line, and Ctrl-C or SIGTERM to the whole process group stops every process
of it with one line and no traceback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import bag_fixtures as fx
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli


def run(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return res.exit_code, res.stdout, res.stderr


@pytest.mark.parametrize("value", ["0", "-2", "two"])
def test_a_bad_worker_count_is_one_line_before_any_work(tmp_path: Path, value: str) -> None:
    bag = fx.write_ros1(tmp_path / "f.bag")
    code, _, err = run("filter", str(bag), "-o", str(tmp_path / "o.bag"), "--workers", value)
    assert code == 2 and err.count("\n") == 1 and "--workers" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bag"]


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".bag", ".npz"])
def test_two_workers_write_the_same_bytes_as_one(tmp_path: Path, suffix: str) -> None:
    # 12 clouds of 20,000 points: several chunks (rmfcli.filtering.CHUNK_POINTS), so the two
    # workers really run.
    bag = fx.write_slow_ros1(tmp_path / "in.bag", clouds=12)
    outputs = {}
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}{suffix}"
        summary = tmp_path / f"w{workers}.json"
        code, stdout, err = run(
            "filter", str(bag), "--sor-k", "20", "-o", str(out), "--json", str(summary),
            "--workers", workers,
        )  # fmt: skip
        assert code == 0, err
        assert f"{workers} at once" in stdout
        report = json.loads(summary.read_text())
        assert report["workers"] == int(workers)
        for scan in report["scans"]:
            scan.pop("ms")
        outputs[workers] = (out.read_bytes(), {k: v for k, v in report.items() if k[:2] != "ms"})
    assert outputs["1"][0] == outputs["2"][0]
    one, two = outputs["1"][1], outputs["2"][1]
    assert {**one, "output": "", "workers": 0} == {**two, "output": "", "workers": 0}


def _sor_workers_of(pid: int) -> int:
    """How many spawned worker processes ``pid`` has (its children running ``spawn_main``)."""
    count = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        count += ppid == pid and b"spawn_main" in cmdline
    return count


def _group_is_gone(pgid: int, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="finds the workers in /proc")
@pytest.mark.parametrize(
    ("sig", "after_s"),
    [(signal.SIGINT, 0.0), (signal.SIGINT, 3.0), (signal.SIGTERM, 3.0)],
    ids=["ctrl-c-while-workers-start", "ctrl-c-while-they-filter", "sigterm-while-they-filter"],
)
def test_a_signal_to_the_process_group_stops_every_worker_quietly(
    tmp_path: Path, sig: signal.Signals, after_s: float
) -> None:
    """As a terminal's Ctrl-C (SIGINT to the foreground group) or `timeout` (SIGTERM to its
    group) send them, ``after_s`` after the workers were started: the workers, filtering or
    still importing, print nothing and are gone."""
    bag = fx.write_slow_ros1(tmp_path / "in.bag", clouds=60)
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "rmfcli", "filter", str(bag), "--sor-k", "100", "--workers", "2",
         "-o", str(out / "m.bag"), "--json", str(out / "m.json")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while _sor_workers_of(proc.pid) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, f"filter ended before it could be stopped: {proc.communicate()}"
    assert _sor_workers_of(proc.pid) == 2
    time.sleep(after_s)
    os.killpg(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=60)
    code, line = (130, "interrupted") if sig == signal.SIGINT else (143, "terminated (SIGTERM)")
    assert proc.returncode == code, (stdout, stderr)
    assert stderr.strip().splitlines() == [f"rmfcli: error: {line}"], stderr
    assert _group_is_gone(proc.pid), "a worker process outlived the command"
    assert list(out.iterdir()) == []


def test_bench_only_sor_workers_replaces_its_section_and_keeps_the_others(tmp_path: Path) -> None:
    from rmfcli.bench import ONLY_SECTIONS, markdown
    from rmfcli.bench_parallel import merge_into
    from rmfcli.bench_sor import markdown_rows

    report = json.loads((Path(__file__).parents[1] / "docs" / "benchmarks.json").read_text())
    old = tmp_path / "benchmarks.json"
    old.write_text(json.dumps({**report, "sor-workers": {"old": True}}))
    config = {"wall_s": 30.0, "ms_per_scan": 100.0, "others_busy_cores": [0.1, 0.2]}
    section = {
        "bag": "mine.bag",
        "scans": 300,
        "points": 8_640_000,
        "sor": {"k": 40, "std_ratio": 0.01},
        "backend": "open3d",
        "rounds": 2,
        "cpus": 2,
        "configurations": {
            "1": {**config, "workers": 1, "speedup": 1.0},
            "2": {**config, "workers": 2, "wall_s": 17.0, "speedup": 30.0 / 17.0},
        },
        "identical_outputs": True,
        "goal_speedup": 1.5,
    }
    merged = merge_into(old, "sor-workers", section)
    assert merged["sor-workers"] == section and merged["raycasting"] == report["raycasting"]
    assert "sor-workers" in ONLY_SECTIONS
    rows = markdown_rows(section)
    assert "| `filter`, 2 worker processes | 17.0 s (100 ms a scan) | ×1.76 | ≥ ×1.5 |" in rows
    assert "were the same, byte for byte" in rows[-1]
    assert "\n".join(rows) in markdown(merged)
