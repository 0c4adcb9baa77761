"""``train --init`` refuses a policy whose module is no rmfcli actor, or whose network does not
fit the preset, with one line and before the run folder is made; a run's config.yaml is
written atomically."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from policy_fixtures import save_oa_policy
from torch import nn

from rmfcli.cli import cli
from rmfcli.rl.networks import ExportedActor


def _save(path: Path, module: nn.Module) -> Path:
    return save_oa_policy(path, module)


def mlp(*sizes: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1], nn.Tanh())


class Scale(nn.Module):
    def __init__(self, n: int) -> None:
        super().__init__()
        self.register_buffer("inv_scale", torch.ones(n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # A class annotation of the buffer would be a string here (postponed annotations),
        # which TorchScript cannot resolve; mypy sees the buffer as Tensor | Module.
        return x * self.inv_scale  # type: ignore[operator]


@pytest.mark.parametrize(
    ("module", "needle"),
    [
        (mlp(30, 3), "not an actor exported by `rmfcli train`"),
        (ExportedActor(nn.Identity(), mlp(30, 3)), "not an actor exported by `rmfcli train`"),
        (ExportedActor(Scale(30), mlp(30, 64, 64, 3)), "(30 → 64 → 64 → 3) does not fit"),
    ],
    ids=["plain module", "no normaliser", "other network"],
)
def test_an_init_that_is_no_fitting_rmfcli_actor_is_one_line_and_leaves_no_run_folder(
    module: nn.Module, needle: str, tmp_path: Path
) -> None:
    policy = _save(tmp_path / "foreign.pt", module)
    out = tmp_path / "run"
    res = CliRunner().invoke(
        cli, ["train", "--init", str(policy), "--out", str(out), "--steps", "10", "--no-progress"]
    )
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert "(30 → 128 → 128 → 3)" in lines[0] or "not an actor" in lines[0]
    assert "Traceback" not in res.output and not out.exists()


def test_config_yaml_is_written_through_the_atomic_writer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import rmfcli.outputs
    import rmfcli.rl.train as train_module
    from rmfcli.rl.config import preset_config

    written: list[Path] = []
    real = rmfcli.outputs.write_text

    def spy(path: Path, text: str) -> None:
        written.append(Path(path))
        real(path, text)
        raise KeyboardInterrupt  # stop the run right after config.yaml

    monkeypatch.setattr(rmfcli.outputs, "write_text", spy)
    cfg = preset_config("default", "oa", (1,), steps=10)
    with pytest.raises(KeyboardInterrupt):
        train_module.train(cfg, tmp_path / "run", log=lambda _: None, show_progress=False)
    assert written == [tmp_path / "run" / "config.yaml"]
    assert "resolved" in (tmp_path / "run" / "config.yaml").read_text()
    assert not list((tmp_path / "run").glob(".*"))  # no temporary left beside it


def test_training_and_bench_write_through_rmfcli_outputs() -> None:
    root = Path(__file__).parents[1] / "rmfcli"
    for name in ("rl/train.py", "bench.py"):
        text = (root / name).read_text()
        assert "rmfcli.bags.output" not in text and "from rmfcli.outputs import" in text, name
