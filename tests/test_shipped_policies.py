"""Shipped policies: package data, addressable by name from any folder, one copy in a checkout;
``bench`` writes where it is told and nowhere else."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.policies import SHIPPED, resolve_policy, shipped_policy
from rmfcli.provenance import sha256_of
from rmfcli.rl.policy_file import load_policy

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_policy_is_package_data_and_the_checkout_path_is_the_same_file(
    name: str,
) -> None:
    packaged = shipped_policy(name)
    assert packaged.is_file() and packaged.parent == ROOT / "rmfcli" / "policies"
    assert load_policy(packaged).task == ("tracking" if name == "tracking" else "oa")
    package_data = (ROOT / "pyproject.toml").read_text().split("[tool.setuptools.package-data]")[1]
    assert '"policies/*.pt"' in package_data.split("[")[1]
    checkout = ROOT / "policies" / f"{name}.pt"
    # One copy: policies/NAME.pt links to the packaged file. If this fails, the link was
    # replaced by a file (mv, git mv, an atomic writer): copy it back with
    # `cp policies/NAME.pt rmfcli/policies/NAME.pt` and restore the link (policies/README.md).
    assert checkout.is_symlink() and os.path.samefile(checkout, packaged)
    assert os.readlink(checkout) == f"../rmfcli/policies/{name}.pt"


def test_a_name_means_the_shipped_policy_unless_a_file_has_that_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert resolve_policy("oa") == shipped_policy("oa")
    assert resolve_policy("tracking") == shipped_policy("tracking")
    assert resolve_policy("mine.pt") == Path("mine.pt")  # the loader says it is missing
    Path("oa").write_bytes(b"")
    assert resolve_policy("oa") == Path("oa")
    with pytest.raises(KeyError, match="shipped: oa, tracking"):
        shipped_policy("nope")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["policy", "info", "oa"], "oa controller, 30 observations"),
        (["policy", "info", "tracking"], "tracking controller, 7 observations"),
    ],
)
def test_policy_info_by_name_from_any_folder(
    args: list[str], needle: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0 and needle in res.stdout, res.output


def test_evaluate_and_train_init_take_a_shipped_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    Path("sky.yaml").write_text("name: sky\nspawn: [0, 0, 1.5]\nwaypoints: [[1, 0, 1.5]]\n")
    res = CliRunner().invoke(
        cli, ["evaluate", "--policy", "oa", "--world", "sky.yaml", "--episodes", "1",
              "--json", "ev.json"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert json.loads(Path("ev.json").read_text())["controller"] == str(shipped_policy("oa"))
    # --init resolves the name too: the tracking policy is refused for oa training by its
    # task, before any run folder is made (not as a missing file).
    res = CliRunner().invoke(cli, ["train", "--init", "tracking", "--out", "r", "--steps", "10"])
    assert res.exit_code == 2 and "task tracking (policy) vs oa" in res.stderr, res.output
    assert not Path("r").exists()


def test_replay_outside_the_checkout_flies_the_shipped_policy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import bag_fixtures as fx
    import numpy as np

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(tmp_path / "cache"))
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-8, 8, (400, 3)).astype(np.float32)
    fx.write_clouds_ros1(Path("b.bag"), [cloud + np.array([0, 0, 9], dtype=np.float32)])
    Path("wp.txt").write_text("1 0 0\n")
    res = CliRunner().invoke(cli, ["replay", "b.bag", "--waypoints", "wp.txt", "--json", "r.json"])
    assert res.exit_code == 0, res.output
    report = json.loads(Path("r.json").read_text())
    assert report["controller"].startswith(str(shipped_policy("oa")))
    assert report["provenance"]["policy_sha256"] == sha256_of(shipped_policy("oa"))
    assert "potential-field" not in res.output


def test_bench_writes_where_it_is_told_and_nowhere_else(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import rmfcli.bench

    calls: list[bool] = []

    def run_all(quick: bool = False) -> dict[str, Any]:
        calls.append(quick)
        return {"figure": 1}

    monkeypatch.setattr(rmfcli.bench, "run_all", run_all)
    monkeypatch.setattr(rmfcli.bench, "markdown", lambda result: "# the report")
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(cli, ["bench", "--quick"])
    assert res.exit_code == 0 and "# the report" in res.stdout, res.output
    assert list(tmp_path.iterdir()) == []  # no docs/ in the current folder
    Path("out").mkdir()
    res = CliRunner().invoke(
        cli, ["bench", "--out", "out/b.json", "--markdown", "out/b.md", "--quick"]
    )
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["b.json", "b.md", "out"]
    assert json.loads(Path("out/b.json").read_text()) == {"figure": 1}
    res = CliRunner().invoke(cli, ["bench", "--out", "nowhere/b.json"])
    assert res.exit_code == 2 and "does not exist" in res.stderr
    assert len(calls) == 2  # refused before measuring
