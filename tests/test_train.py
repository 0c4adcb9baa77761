"""``rmfcli train``: short runs that save, reload and act; resume; policy files; bad input."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
import torch
import yaml
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.errors import PolicyError
from rmfcli.features import FeatureParams
from rmfcli.rl.config import TrainConfig, preset_config
from rmfcli.rl.policy_file import load_policy
from rmfcli.rl.train import train

pytestmark = pytest.mark.slow


def tiny(controller: Literal["oa", "tracking"], stages: tuple[int, ...], **kw: Any) -> TrainConfig:
    cfg = preset_config(
        "default", controller, stages, steps=300, eval_episodes=2, checkpoint_steps=150
    )
    cfg = replace(
        cfg, expert=replace(cfg.expert, demo_steps=300, bc_epochs=3, critic_warmup_updates=50)
    )
    return replace(cfg, algo=replace(cfg.algo, learning_starts=0, buffer_size=5000), **kw)


@pytest.fixture(scope="module")
def oa_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("oa")
    train(tiny("oa", (1,)), out, log=lambda _: None, show_progress=False)
    return out


@pytest.fixture(scope="module")
def tracking_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tracking")
    train(tiny("tracking", (1,)), out, log=lambda _: None, show_progress=False)
    return out


@pytest.mark.parametrize(("run", "size"), [("oa_run", 30), ("tracking_run", 7)])
def test_a_short_run_saves_a_policy_that_reloads_and_acts(
    run: str, size: int, request: pytest.FixtureRequest
) -> None:
    out: Path = request.getfixturevalue(run)
    for name in (
        "config.yaml",
        "policy.pt",
        "stage-1/policy.pt",
        "stage-1/eval.json",
        "checkpoint/model.zip",
    ):
        assert (out / name).is_file(), name
    policy = load_policy(out / "policy.pt")
    assert policy.metadata["observation_size"] == size
    assert policy.metadata["steps"] >= 300 and policy.metadata["preset"] == "default"
    obs = np.random.default_rng(0).normal(size=(size,)).astype(np.float32)
    action = policy(obs)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1)
    evaluation = json.loads((out / "stage-1" / "eval.json").read_text())
    assert evaluation["episodes"] == 2 and 0 <= evaluation["success_rate"] <= 1
    # Provenance: the bytes of the exported policy the evaluation flew.
    exported = (out / "stage-1" / "policy.pt").read_bytes()
    assert evaluation["provenance"]["policy_sha256"] == hashlib.sha256(exported).hexdigest()
    assert list(out.glob("logs/events.out.tfevents.*")), "TensorBoard log missing"


def test_torchscript_actor_matches_the_stable_baselines3_actor(oa_run: Path) -> None:
    from rmfcli.rl.factory import env_config, load_model, make_expert, make_vec_env

    cfg = tiny("oa", (1,))
    env_cfg = env_config(cfg, 1)
    venv = make_vec_env(env_cfg, 1, seed=0)
    model = load_model(
        cfg, str(oa_run / "checkpoint" / "model.zip"), venv, make_expert(cfg, env_cfg)
    )
    policy = load_policy(oa_run / "policy.pt")
    rng = np.random.default_rng(1)
    batch = np.concatenate(
        [rng.normal(0, 3, (64, 6)), rng.uniform(0.3, 20, (64, 24))], axis=1
    ).astype(np.float32)
    scripted = policy(batch)
    with torch.no_grad():
        reference = model.actor(torch.as_tensor(batch)).numpy()
    venv.close()
    assert scripted.shape == (64, 3) and np.all(np.abs(scripted) <= 1)
    np.testing.assert_allclose(scripted, reference, atol=1e-6)


def test_a_policy_refuses_other_features(oa_run: Path) -> None:
    policy = load_policy(oa_run / "policy.pt")
    policy.check_compatible("oa", FeatureParams())
    with pytest.raises(PolicyError, match=r"sectors 8 \(policy\) vs 4"):
        policy.check_compatible("oa", FeatureParams(sectors=4), source="replay")
    with pytest.raises(PolicyError, match="task oa"):
        policy.check_compatible("tracking")


def test_init_of_a_tracking_policy_into_obstacle_avoidance_is_refused(
    tracking_run: Path, tmp_path: Path
) -> None:
    result = CliRunner().invoke(
        cli,
        [
            "train",
            "--stage",
            "1",
            "--steps",
            "10",
            "--init",
            str(tracking_run / "policy.pt"),
            "--out",
            str(tmp_path / "r"),
        ],
    )
    assert result.exit_code == 2
    lines = (
        result.stderr.strip().splitlines() if result.stderr else result.output.strip().splitlines()
    )
    assert len(lines) == 1 and "task tracking (policy) vs oa" in lines[0]
    assert not (tmp_path / "r").exists()  # refused before the run folder was made


def test_thesis_preset_print_config() -> None:
    result = CliRunner().invoke(
        cli, ["train", "--preset", "thesis", "--stage", "2", "--print-config"]
    )
    assert result.exit_code == 0, result.output
    import yaml

    doc = yaml.safe_load(result.output)
    algo, stage = doc["algo"], doc["resolved"]["stage 2"]
    assert (
        algo["name"],
        algo["learning_rate"],
        algo["batch_size"],
        algo["gamma"],
        algo["tau"],
    ) == ("ddpg", 1e-5, 32, 0.99, 0.001)
    assert algo["action_noise_std"] == 0.1 and algo["net_arch"] == [64, 64]
    assert stage["epochs"] == 500 and stage["steps"] == 1_000_000 and stage["delta_max_m"] == 5.0
    reward = stage["reward"]
    assert reward["r_goal"] == 20 and reward["r_collision"] == 20
    assert reward["sigma_stack"] == [0.16, 0.21, 0.16] and reward["delta_r_m"] == 0.30


def test_task_names_what_train_learns_and_the_old_controller_spelling_still_works() -> None:
    new = CliRunner().invoke(cli, ["train", "--task", "tracking", "--print-config"])
    assert new.exit_code == 0 and new.stderr == ""
    old = CliRunner().invoke(cli, ["train", "--controller", "tracking", "--print-config"])
    assert old.exit_code == 0 and old.stdout == new.stdout
    assert "`train --controller tracking` is now `train --task tracking`" in old.stderr
    both = CliRunner().invoke(cli, ["train", "--task", "oa", "--controller", "tracking"])
    assert both.exit_code == 2 and "disagree" in both.stderr
    session = CliRunner().invoke(cli, ["train", "--session", "1"])
    assert session.exit_code == 2 and "--session is for --task tracking" in session.stderr
    helptext = CliRunner().invoke(cli, ["train", "--help"]).stdout
    assert "--task [oa|tracking]" in helptext and "--controller [" not in helptext


@pytest.mark.parametrize(
    ("text", "stages"), [("3", [3]), ("1-4", [1, 2, 3, 4]), ("all", [1, 2, 3, 4, 5])]
)
def test_stage_takes_a_stage_a_range_or_all(text: str, stages: list[int]) -> None:
    result = CliRunner().invoke(cli, ["train", "--stage", text, "--print-config"])
    assert result.exit_code == 0, result.output
    assert yaml.safe_load(result.stdout)["stages"] == stages


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--stage", "6"], "--stage"),
        (["--stage", "4-2"], "--stage"),
        (["--stage", "one"], "--stage"),
        (["--steps", "0"], "--steps"),
        (["--steps", "-3"], "--steps"),
        (["--resume", "/nonexistent/run"], "not a training run"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], needle: str) -> None:
    result = CliRunner().invoke(cli, ["train", *args])
    assert result.exit_code == 2
    err = result.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in result.output


def test_resume_after_a_kill_continues_the_step_count(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "rmfcli",
        "train",
        "--stage",
        "1",
        "--steps",
        "1200",
        "--demo-steps",
        "200",
        "--eval-episodes",
        "1",
        "--checkpoint-steps",
        "200",
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    state = out / "checkpoint" / "state.json"
    deadline = time.time() + 240
    while not state.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert state.exists(), "no checkpoint written"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = json.loads(state.read_text())["num_timesteps"]
    assert 0 < killed_at < 1200
    assert not (out / "policy.pt").exists()
    result = CliRunner().invoke(cli, ["train", "--resume", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert f"resuming {out} at step {killed_at}" in result.output
    assert json.loads((out / "stage-1" / "eval.json").read_text())["global_step"] == 1200
    assert load_policy(out / "policy.pt").metadata["steps"] == 1200


def test_stage_5_learns_behind_the_safety_filter_and_its_policy_flies_behind_it(
    tmp_path: Path,
) -> None:
    """The default stage 5 trains behind the filter; the policy file says so, and evaluate
    then flies it behind the same filter (auto), or bare on request."""
    from rmfcli.evaluate import controller_spec
    from rmfcli.layer.pilot import FilteredController
    from rmfcli.layer.settings import LayerSettings
    from rmfcli.rl.config import DEFAULT_CONFINED

    cfg = tiny("oa", (1, 5), eval_episodes=0)
    cfg = replace(cfg, confined=replace(DEFAULT_CONFINED, safety_filter={"stop_distance_m": 0.45}))
    cfg = replace(cfg, steps_per_stage={1: 150, 5: 150}, steps=None)
    cfg = replace(cfg, expert=replace(cfg.expert, demo_steps=100))
    train(cfg, tmp_path, log=lambda _: None, show_progress=False)
    assert load_policy(tmp_path / "stage-1" / "policy.pt").metadata["safety_layer"] is None
    path = tmp_path / "stage-5" / "policy.pt"
    pinned = load_policy(path).metadata["safety_layer"]
    # Pinned: every setting stored, the one asked for among them, the detour's too.
    assert pinned["filter"]["stop_distance_m"] == 0.45
    assert set(pinned["filter"]) == set(LayerSettings().to_dict()["filter"])
    assert pinned["detour"] == LayerSettings().to_dict()["detour"]
    spec = controller_spec(path, None)
    controller = spec.make()
    assert isinstance(controller, FilteredController)
    assert controller.safety.params.stop_distance_m == 0.45
    assert not isinstance(
        controller_spec(path, None, safety_filter="off").make(), FilteredController
    )
