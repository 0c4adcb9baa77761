"""Policy files are checked on load: metadata against the schema, shapes by a trial forward
pass; a bad file is one line (``rmfcli policy info`` included), never a traceback."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch
from click.testing import CliRunner
from policy_fixtures import oa_metadata
from torch import nn

from rmfcli.cli import cli
from rmfcli.errors import PolicyError
from rmfcli.features import FeatureParams
from rmfcli.rl.policy_file import METADATA_FILE, check_metadata, load_policy


def good_metadata(**changes: Any) -> dict[str, Any]:
    meta = oa_metadata(**changes)
    return meta


class Raises(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        raise RuntimeError("this forward always fails")


class Nan(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.full((x.shape[0], 3), float("nan"))


class NotATensor(nn.Module):
    def forward(self, x: torch.Tensor) -> list[int]:
        return [1, 2, 3]


def save(path: Path, module: nn.Module, metadata: Any = None, raw: str | None = None) -> Path:
    text = raw if raw is not None else json.dumps(good_metadata() if metadata is None else metadata)
    torch.jit.save(torch.jit.script(module), str(path), _extra_files={METADATA_FILE: text})
    return path


def actor(n_in: int = 30, n_out: int = 3) -> nn.Module:
    return nn.Sequential(nn.Linear(n_in, n_out), nn.Tanh())


BAD_FILES: dict[str, tuple[dict[str, Any], str]] = {
    "input size": ({"module": actor(20)}, "fails on an observation of 30 numbers"),
    "output size": ({"module": actor(30, 2)}, "not to (1, 3) actions"),
    "forward raises": ({"module": Raises()}, "this forward always fails"),
    "nan actions": ({"module": Nan()}, "non-finite actions"),
    "not a tensor": ({"module": NotATensor()}, "returns list"),
    "no metadata": ({"raw": ""}, "without rmfcli metadata"),
    "not json": ({"raw": "{nope"}, "not readable JSON"),
    "huge integer": ({"raw": '{"format": "rmfcli-policy/1", "seed": ' + "9" * 5000 + "}"}, "JSON"),
    "a list": ({"metadata": [1, 2]}, "not a mapping"),
    "missing key": ({"metadata": {k: v for k, v in good_metadata().items() if k != "task"}}, "lacks 'task'"),
    "wrong type": ({"metadata": good_metadata(steps="100")}, "steps must be a step count"),
    "bool for int": ({"metadata": good_metadata(decision_hz=True)}, "decision_hz must be"),
    "nan scale": ({"metadata": good_metadata(action_scale_mps2=float("nan"))}, "action_scale_mps2"),
    "unknown feature": (
        {"metadata": good_metadata(features={**FeatureParams().to_dict(), "colour": 3})},
        "unknown feature parameter colour",
    ),
    "missing feature": ({"metadata": good_metadata(features={"sectors": 8})}, "lack 'stacks'"),
    "feature type": (
        {"metadata": good_metadata(features={**FeatureParams().to_dict(), "sectors": 8.5})},
        "features.sectors must be an integer",
    ),
    "feature value": (
        {"metadata": good_metadata(features={**FeatureParams().to_dict(), "sectors": 0})},
        "sectors must be a whole number in [1 … 360], got 0",
    ),
    "size vs task": ({"metadata": good_metadata(observation_size=31)}, "not the oa task's 30"),
    "features not a dict": ({"metadata": good_metadata(features=[8, 3])}, "features must be"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_policy_file_is_one_line_in_policy_info_and_a_policy_error(
    case: str, tmp_path: Path
) -> None:
    kwargs, needle = BAD_FILES[case]
    path = save(
        tmp_path / "p.pt", kwargs.get("module", actor()), kwargs.get("metadata"), kwargs.get("raw")
    )
    with pytest.raises(PolicyError) as info:
        load_policy(path)
    assert needle in str(info.value) and "\n" not in str(info.value)
    res = CliRunner().invoke(cli, ["policy", "info", str(path)])
    assert res.exit_code == 2, res.output
    assert res.stderr.count("\n") == 1 and needle in res.stderr, res.stderr
    assert "Traceback" not in res.output


def test_a_good_file_loads_and_its_extra_keys_are_kept(tmp_path: Path) -> None:
    path = save(tmp_path / "p.pt", actor(), good_metadata(algo="td3", lidar_noise=None))
    policy = load_policy(path)
    assert policy.metadata["algo"] == "td3" and policy.features == FeatureParams()
    res = CliRunner().invoke(cli, ["policy", "info", str(path)])
    assert res.exit_code == 0 and "oa controller, 30 observations" in res.stdout


def test_check_metadata_accepts_the_shipped_policies_metadata() -> None:
    root = Path(__file__).parents[1] / "policies"
    for name in ("oa.pt", "tracking.pt"):
        if (root / name).is_file():
            assert check_metadata(load_policy(root / name).metadata) == FeatureParams()
