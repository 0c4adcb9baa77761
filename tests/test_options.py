"""Numeric options are refused at the boundary: NaN, infinity and values without physical sense
are one line on stderr and exit code 2 before any work (rmfcli.commands.options)."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.commands.options import LIMITS, SEED_MAX, Real, limits_markdown
from rmfcli.errors import ConfigError
from rmfcli.replay import MAX_WAYPOINTS, read_waypoint_file, waypoints_along

BAD = [
    (["replay", "--waypoint-spacing", "0.000001"], "--waypoint-spacing"),
    (["replay", "--waypoint-spacing", "inf"], "--waypoint-spacing"),
    (["replay", "--waypoint-spacing", "nan"], "not a finite number"),
    (["replay", "--sor-n", "inf"], "--sor-n"),
    (["replay", "--sor-k", "1000000000"], "--sor-k"),
    (["replay", "--max-range", "nan"], "--max-range"),
    (["replay", "--elevation", "nan", "10"], "--elevation"),
    (["replay", "--sectors", "0"], "--sectors"),
    (["replay", "--cloud-every", "0"], "--cloud-every"),
    (["evaluate", "--spawn-jitter", "inf"], "--spawn-jitter"),
    (["evaluate", "--spawn-jitter", "nan"], "not a finite number"),
    (["evaluate", "--spawn-jitter", "-1"], "--spawn-jitter"),
    (["evaluate", "--waypoint-clearance", "nan"], "--waypoint-clearance"),
    (["evaluate", "--waypoint-clearance", "0"], "--waypoint-clearance"),
    (["evaluate", "--seed", "-1"], "--seed"),
    (["evaluate", "--seed", str(2**40)], "--seed"),
    (["evaluate", "--episodes", str(10**9)], "--episodes"),
    (["evaluate", "--lidar-noise", "range=inf"], "range=inf"),
    (["evaluate", "--lidar-noise", "dropout=nan"], "not a finite number"),
    (["evaluate", "--lidar-noise", "mist=2"], "mist=2"),
    (["train", "--seed", "-1"], "--seed"),
    (["train", "--steps", str(10**12)], "--steps"),
    (["train", "--epochs", "0"], "--epochs"),
    (["train", "--num-envs", "100000"], "--num-envs"),
    (["train", "--demo-steps", "-5"], "--demo-steps"),
    (["train", "--eval-episodes", str(10**9)], "--eval-episodes"),
    (["train", "--checkpoint-steps", "0"], "--checkpoint-steps"),
    (["train", "--lidar-noise", "range=inf", "--print-config"], "range=inf"),
    (["train", "--feature-elevation", "nan,10", "--print-config"], "elevation"),
    (["dataset", "mine", "--seed", "-1"], "--seed"),
    (["dataset", "mine", "--duration", "inf"], "--duration"),
    (["dataset", "mine", "--duration", "nan"], "not a finite number"),
    (["dataset", "mine", "--duration", "0"], "--duration"),
    (["features", "--max-range", "inf", "-o", "x.csv"], "--max-range"),
    (["features", "--stacks", "1000", "-o", "x.csv"], "--stacks"),
    (["filter", "--sor-n", "nan"], "not a finite number"),
    (["filter", "--sor-k", "0"], "--sor-k"),
]


@pytest.mark.parametrize(("args", "needle"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_senseless_number_is_one_line_and_exit_2_before_any_work(
    args: list[str], needle: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(tmp_path / "cache"))
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert lines[0].startswith("rmfcli: error:") and "Traceback" not in res.output
    assert not list(tmp_path.iterdir())  # nothing written, not even the bundled dataset


def test_real_refuses_nan_and_infinity_and_keeps_its_bounds() -> None:
    kind = Real(0.0, 5.0)
    assert kind.convert("2.5", None, None) == 2.5
    for text in ("nan", "inf", "-inf", "5.0001", "-1e-9"):
        with pytest.raises(Exception, match=r"finite|range"):
            kind.convert(text, None, None)
    assert SEED_MAX < 2**32


def test_every_limit_is_in_the_cli_reference() -> None:
    table = limits_markdown()
    assert len(table.splitlines()) == len(LIMITS) + 2 and "nan" not in table.lower()
    doc = (Path(__file__).parents[1] / "docs" / "cli.md").read_text()
    assert table in doc, "docs/cli.md is stale: run .venv/bin/python scripts/make_cli_doc.py"


def test_waypoint_files_and_spacings_have_count_and_extent_limits(tmp_path: Path) -> None:
    f = tmp_path / "wp.txt"
    f.write_text("1 2 3\n1e9 0 0\n")
    with pytest.raises(ConfigError, match=r"wp.txt:2: .* beyond 1000 m"):
        read_waypoint_file(f)
    f.write_text("".join(f"{i % 100} 0 1\n" for i in range(MAX_WAYPOINTS + 1)))
    with pytest.raises(ConfigError, match=f"wp.txt:{MAX_WAYPOINTS + 1}: more than 10,000"):
        read_waypoint_file(f)
    f.write_text("".join(f"{i % 100} 0 1\n" for i in range(MAX_WAYPOINTS)))
    assert len(read_waypoint_file(f)) == MAX_WAYPOINTS
    line = np.array([[0.0, 0, 0], [5000.0, 0, 0]])
    with pytest.raises(ConfigError, match="gives 50,000 waypoints"):
        waypoints_along(line, 0.1)
    for spacing in (float("inf"), float("nan"), 0.0):
        with pytest.raises(ConfigError, match="--waypoint-spacing"):
            waypoints_along(line, spacing)


def test_bench_only_offers_every_section_it_can_measure() -> None:
    from rmfcli.bench import ONLY_SECTIONS
    from rmfcli.commands.sim_commands import bench

    only = next(p for p in bench.params if p.name == "only")
    assert isinstance(only.type, click.Choice) and tuple(only.type.choices) == ONLY_SECTIONS
