"""Honest outcomes: out of bounds is its own outcome, a controller that fails ends its episode
as an error (never flown on), and a replay says when its scans are empty or too small for SOR."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import bag_fixtures as fx
import numpy as np
import pytest
import torch
from click.testing import CliRunner
from policy_fixtures import save_oa_policy
from torch import nn

from rmfcli.cli import cli
from rmfcli.flight import OUTCOMES, fly_episode

# No floor, no solid: nothing to hit, only the world's extent (spawn and goal, + 5 m) to leave.
SKY_WORLD = """name: sky
spawn: [0, 0, 1.5]
waypoints: [[2, 0, 1.5]]
"""


class Climb(nn.Module):
    """Full thrust up, whatever it sees: out of the world's extent in about 3 s."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.zeros(x.shape[0], 3) + torch.tensor([0.0, 0.0, 1.0])


class NanInFlight(nn.Module):
    """Finite on the load check's zero observation, NaN on any real one."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.zeros(x.shape[0], 3)
        if bool((x != 0).any()):
            out = out + float("nan")
        return out


class RaisesInFlight(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if bool((x != 0).any()):
            raise RuntimeError("boom in flight")
        return torch.zeros(x.shape[0], 3)


def policy_file(path: Path, module: nn.Module) -> Path:
    return save_oa_policy(path, module)


def evaluate_sky(tmp_path: Path, module: nn.Module, episodes: int = 1) -> tuple[Any, dict]:
    world, out = tmp_path / "sky.yaml", tmp_path / "ev.json"
    world.write_text(SKY_WORLD)
    policy = policy_file(tmp_path / "p.pt", module)
    res = CliRunner().invoke(
        cli,
        ["evaluate", "--policy", str(policy), "--world", str(world),
         "--episodes", str(episodes), "--json", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return res, json.loads(out.read_text())


def test_leaving_the_world_is_out_of_bounds_not_a_timeout(tmp_path: Path) -> None:
    res, report = evaluate_sky(tmp_path, Climb())
    w = report["worlds"]["sky"]
    assert [r["outcome"] for r in w["runs"]] == ["out_of_bounds"]
    assert (w["out_of_bounds"], w["timeouts"], w["collisions"], w["successes"]) == (1, 0, 0, 0)
    assert report["overall"]["out_of_bounds"] == 1
    assert w["time_s"] < 10  # ended when it left, not at the time limit
    assert "out" in res.stdout  # the table's column


@pytest.mark.parametrize(
    ("module", "needle"),
    [(NanInFlight(), "non-finite action"), (RaisesInFlight(), "boom in flight")],
)
def test_a_policy_that_fails_in_flight_ends_each_episode_as_an_error(
    tmp_path: Path, module: nn.Module, needle: str
) -> None:
    res, report = evaluate_sky(tmp_path, module, episodes=2)
    w = report["worlds"]["sky"]
    assert [r["outcome"] for r in w["runs"]] == ["error", "error"]
    assert all(needle in r["error"] and "step 1" in r["error"] for r in w["runs"])
    assert (w["errors"], w["successes"], w["timeouts"]) == (2, 0, 0)
    assert w["time_s"] == 0.0  # nothing was flown on the failed action
    warning = [ln for ln in res.stderr.splitlines() if "warning" in ln]
    assert len(warning) == 1 and "2 episode(s)" in warning[0] and needle in warning[0]


class _StubEnv:
    """The interface fly_episode needs; it counts the actions it is asked to fly."""

    waypoints = np.zeros((1, 3))
    features = np.zeros(24, dtype=np.float32)
    features_ms = 0.0

    def __init__(self) -> None:
        self.flown: list[np.ndarray] = []

    def lidar_points_body(self) -> np.ndarray:
        return np.zeros((0, 3), dtype=np.float32)

    def _info(self) -> dict[str, Any]:
        zero = np.zeros(3)
        return {"position": zero, "velocity": zero, "quaternion_xyzw": np.array([0, 0, 0, 1.0]),
                "min_distance": 1.0, "reached": False, "collision": False,
                "waypoints_reached": 0, "time_s": 0.1 * len(self.flown)}  # fmt: skip

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        return np.ones(30, dtype=np.float32), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.flown.append(np.asarray(action))
        return np.ones(30, dtype=np.float32), 0.0, False, len(self.flown) >= 5, self._info()


@pytest.mark.parametrize(
    ("action", "needle"),
    [
        (lambda k: [0.0, 0.0] if k == 2 else [0.1, 0.0, 0.0], "shape (2,)"),
        (lambda k: [np.inf, 0, 0] if k == 2 else [0.1, 0.0, 0.0], "non-finite"),
        (lambda k: 1 / 0 if k == 2 else [0.1, 0.0, 0.0], "ZeroDivisionError"),
    ],
)
def test_fly_episode_never_flies_a_bad_action(action: Any, needle: str) -> None:
    calls = iter(range(100))
    env = _StubEnv()
    result = fly_episode(env, lambda obs: action(next(calls)), seed=0)
    assert result.outcome == "error" and result.error is not None
    assert needle in result.error and "step 3" in result.error
    assert len(env.flown) == 2 and all(np.isfinite(a).all() for a in env.flown)
    assert not result.success and len(result.trajectory) == 3
    ok = fly_episode(_StubEnv(), lambda obs: np.array([0.1, 0.0, 0.0]), seed=0)
    assert ok.outcome == "timeout" and ok.error is None and set(OUTCOMES) >= {ok.outcome}


# -- replay: empty, invalid and small scans ---------------------------------------------------


def replay(tmp_path: Path, clouds: list[np.ndarray], *args: str) -> tuple[Any, dict[str, Any]]:
    here = Path(tempfile.mkdtemp(dir=tmp_path))
    bag = fx.write_clouds_ros1(here / "scans.bag", clouds)
    wp, out = here / "wp.txt", here / "r.json"
    wp.write_text("1 0 0\n")
    res = CliRunner().invoke(
        cli,
        ["replay", str(bag), "--waypoints", str(wp), "--json", str(out), "--no-cache", *args],
    )
    assert res.exit_code == 0, res.output
    return res, json.loads(out.read_text())


@pytest.fixture(autouse=True)
def _private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(tmp_path / "cache"))


def test_a_replay_of_only_empty_or_invalid_scans_says_it_flew_blind(tmp_path: Path) -> None:
    nan = np.full((100, 3), np.nan, dtype=np.float32)
    zeros = np.zeros((100, 3), dtype=np.float32)
    empty = np.zeros((0, 3), dtype=np.float32)
    res, r = replay(tmp_path, [nan, zeros, empty], "--controller", "potential-field")
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("rmfcli: warning:")]
    assert any("none of the 3 scans holds a valid point (1 empty, 2 with only NaN" in w
               for w in warnings), res.stderr  # fmt: skip
    assert any("saw no recorded point on any step" in w for w in warnings), res.stderr
    assert r["empty_scans"] == 3 and r["blind_decisions"] > 0
    assert r["min_clearance"] is None  # not an infinite clearance
    assert "infinity" not in res.stdout.lower() and " inf " not in res.stdout
    assert "no point seen" in res.stdout
    if r["success"]:
        assert "reached the goal, seeing no recorded point" in res.stdout


def test_a_replay_counts_scans_too_small_for_sor(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    big = rng.uniform(-8, 8, (400, 3)).astype(np.float32) + np.array([0, 0, 5], dtype=np.float32)
    small = big[:10]
    res, r = replay(tmp_path, [big, small, small], "--controller", "potential-field")
    assert r["sor_skipped_scans"] == 2 and r["empty_scans"] == 0
    assert "SOR skipped on 2 of 3 scans" in res.stderr and "fewer than 40 points" in res.stderr
    _, unfiltered = replay(tmp_path, [big, small], "--controller", "potential-field", "--no-filter")
    assert unfiltered["sor_skipped_scans"] == 0


def test_a_replayed_policy_that_returns_nan_stops_the_replay_as_an_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-8, 8, (400, 3)).astype(np.float32) + np.array([0, 0, 5], dtype=np.float32)
    policy = policy_file(tmp_path / "nan.pt", NanInFlight())
    res, r = replay(tmp_path, [cloud], "--policy", str(policy))
    assert r["outcome"] == "error" and "non-finite action" in r["error"]
    assert not r["success"] and r["time_s"] == 0.0
    assert "the controller failed" in res.stdout
    assert any("replay ended early" in ln for ln in res.stderr.splitlines())
