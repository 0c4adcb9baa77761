"""Training sweeps: a real 2-seed stage-1 sweep writes two run folders and a summary; a run
whose worker is killed is reported with its seed while the other finishes; --seeds and --set
are parsed and checked like the configuration itself, bad ones one line and exit code 2."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.commands.options import MAX_SWEEP_RUNS
from rmfcli.errors import ConfigError
from rmfcli.rl.config import preset_config
from rmfcli.sweep import MAX_RUNS, SweepJob, SweepRun, apply, parse_grid, plan, run_sweep

# A few thousand steps: one 2,000-step epoch after 200 expert transitions (and, in the sweep,
# few gradient updates on small batches: they are most of a training step's time).
TINY = [
    "--stage", "1", "--steps", "2000", "--demo-steps", "200", "--eval-episodes", "2",
    "--checkpoint-steps", "2000", "--no-progress",
]  # fmt: skip


def test_a_two_seed_stage_1_sweep_writes_two_runs_and_a_summary(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    res = CliRunner().invoke(
        cli,
        ["train", *TINY, "--seeds", "0-1", "--workers", "2", "--out", str(out),
         "--set", "algo.batch_size=32", "--set", "algo.learning_starts=1500",
         "--set", "expert.critic_warmup_updates=10"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    point = out / "algo.batch_size=32,algo.learning_starts=1500,expert.critic_warmup_updates=10"
    for seed in (0, 1):
        run = point / f"seed-{seed}"
        assert (run / "stage-1" / "policy.pt").is_file() and (run / "epochs.csv").is_file()
        assert json.loads((run / "stage-1" / "eval.json").read_text())["episodes"] == 2
        config = (run / "config.yaml").read_text()
        assert f"seed: {seed}\n" in config and "batch_size: 32\n" in config
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["runs"] == 2 and summary["failed"] == 0
    stage = summary["points"][point.name]["stages"]["1"]
    assert stage["seeds"] == [0, 1] and stage["steps"] == 2000
    rates = list(stage["success_rate_by_seed"].values())
    assert stage["success_rate"]["min"] == min(rates)
    assert stage["success_rate"]["mean"] == pytest.approx(sum(rates) / 2)
    assert stage["wall_s"]["mean"] > 0
    assert (out / "curves.png").stat().st_size > 10_000
    assert "| 1 | 2,000 |" in (out / "sweep.md").read_text()
    assert "stage 1 over 2 seed(s)" in res.stdout


def _dies_for_seed_1(job: SweepJob, run: SweepRun) -> dict[str, Any]:
    """A worker's task: killed (SIGKILL) for seed 1; for others what ``train_task`` returns,
    without the training (its own test above trains for real). Seed 2 writes nothing here, as
    a worker on another machine without a shared disk: its files come back with the result."""
    if run.seed == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    if run.seed != 2:
        (job.out / run.name).mkdir(parents=True)
        (job.out / run.name / "config.yaml").write_text("seed: 0\n")
    evaluation = {"episodes": 4, "success_rate": 0.75, "collision_rate": 0.25}
    return {
        "name": run.name,
        "point": run.point,
        "seed": run.seed,
        "host": "here",
        "wall_s": 1.0,
        "stages": [{"stage": 1, "steps": 2000, "wall_s": 1.0, "evaluation": evaluation}],
        "files": {"config.yaml": f"seed: {run.seed}\n".encode(), "stage-1/eval.json": b"{}"},
    }


def test_a_killed_run_is_reported_with_its_seed_and_the_rest_finish(tmp_path: Path) -> None:
    runs = plan(preset_config("default", "oa", (1,)), [0, 1, 2], {})
    told: list[str] = []
    summary = run_sweep(
        runs,
        tmp_path,
        workers=2,
        task=_dies_for_seed_1,
        on_done=lambda run, outcome: told.append(f"{run.seed}:{type(outcome).__name__}"),
    )
    assert sorted(told) == ["0:dict", "1:Failure", "2:dict"]
    point = summary["points"][""]
    assert summary["failed"] == 1 and point["finished"] == 2
    assert point["failed"][0]["seed"] == 1 and "SIGKILL" in point["failed"][0]["error"]
    assert point["stages"]["1"]["seeds"] == [0, 2]
    assert point["stages"]["1"]["success_rate"]["mean"] == 0.75
    assert "failed: seed 1 (seed-1)" in (tmp_path / "sweep.md").read_text()
    # The "remote" run's files landed in the sweep folder; the local one's were left as written.
    assert (tmp_path / "seed-2" / "config.yaml").read_text() == "seed: 2\n"
    assert (tmp_path / "seed-2" / "stage-1" / "eval.json").is_file()
    assert not (tmp_path / "seed-0" / "stage-1").exists()


def test_set_values_are_typed_and_checked_like_the_config() -> None:
    cfg = preset_config("default", "oa", (1,))
    grid = parse_grid(["algo.learning_rate=1e-3,3e-4", "algo.net_arch=[64,64],[128,128]"])
    assert grid == {"algo.learning_rate": [1e-3, 3e-4], "algo.net_arch": [[64, 64], [128, 128]]}
    runs = plan(cfg, [0, 4], grid)
    assert len(runs) == 8 and runs[0].name == "algo.learning_rate=0.001,algo.net_arch=64,64/seed-0"
    assert runs[-1].config.algo.learning_rate == 3e-4 and runs[-1].config.seed == 4
    assert runs[-1].config.algo.net_arch == (128, 128)
    assert apply(cfg, {"steps_per_stage.1": 5000}).stage_steps(1) == 5000
    assert apply(cfg, {"lidar_noise.range_std_m": 0.02}).lidar_noise == {"range_std_m": 0.02}
    with pytest.raises(ConfigError, match="unknown key 'learning_rat' in section algo"):
        apply(cfg, {"algo.learning_rat": 1e-3})
    with pytest.raises(ConfigError, match="expected int"):
        apply(cfg, {"expert.demo_steps": 0.5})
    with pytest.raises(ConfigError, match="num_envs must be a whole number"):
        apply(cfg, {"num_envs": 0})
    with pytest.raises(ConfigError, match="use --seeds"):
        parse_grid(["seed=1,2"])
    with pytest.raises(ConfigError, match=f"at most {MAX_RUNS}"):
        plan(cfg, range(MAX_RUNS // 2 + 1), {"algo.gamma": [0.9, 0.95]})
    assert MAX_RUNS == MAX_SWEEP_RUNS


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--seeds", "a-b"], "give seeds as A-B"),
        (["--seeds", "4-1"], "not a range"),
        (["--seeds", "0-2", "--set", "algo.nope=1,2"], "unknown key 'nope'"),
        (["--seeds", "0-2", "--set", "algo.learning_rate"], "give KEY=V1,V2"),
        (["--seeds", "0-2", "--workers", "0"], "--workers"),
        (["--seeds", "0-2", "--ray", "127.0.0.1:1"], "no Ray cluster reachable"),
        (["--workers", "2"], "give --seeds or --set"),
    ],
)
def test_bad_sweep_input_is_one_line(tmp_path: Path, args: list[str], expected: str) -> None:
    res = CliRunner().invoke(cli, ["train", *TINY, "--out", str(tmp_path / "s"), *args])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], res.stderr
    assert not (tmp_path / "s").exists()


# -- numbers checked wherever they enter (issue 23) ---------------------------------------------

SET_OUT_OF_LIMITS = [
    ("algo.learning_rate=nan", "algo.learning_rate must be a finite number in (0 … 1]"),
    ("algo.learning_rate=-1", "algo.learning_rate must be a finite number in (0 … 1]"),
    ("algo.learning_rate=inf", "algo.learning_rate must be a finite number in (0 … 1]"),
    ("algo.learning_rate=1e-3,nan", "got nan"),  # one bad point of a grid: no run starts
    ("algo.batch_size=0", "algo.batch_size must be a whole number in [1 …"),
    ("algo.gamma=2", "algo.gamma must be a finite number in [0 … 1]"),
    ("algo.tau=0", "algo.tau"),
    ("algo.net_arch=[64,0]", "algo.net_arch's widths"),
    ("algo.net_arch=[]", "algo.net_arch must be 1 …"),
    ("expert.demo_noise_std=-1", "expert.demo_noise_std"),
    ("reward_scale.goal=.nan", "reward_scale.goal"),
    ("confined.q_weight=inf", "confined.q_weight"),
    ("steps_per_stage.1=0", "steps_per_stage.1 must be a whole number"),
    ("lidar_noise.range_std_m=nan", "range_std_m must be a finite number in [0 … 1]"),
    ("lidar_noise.dropout_prob=1.5", "dropout_prob"),
    ("lidar_noise.colour=1", "unknown key(s) colour in lidar_noise"),
    ("confined.randomisation.force_max_n=inf", "force_max_n"),
    ("features.sectors=0", "--set features.sectors must be a whole number in [1 … 360], got 0"),
    # --sectors stops at 360, --set features.sectors once did not: one limit for both now.
    ("features.sectors=100000", "--set features.sectors must be a whole number in [1 … 360]"),
    ("features.stacks=91", "--set features.stacks must be a whole number in [1 … 90]"),
    ("features.max_range_m=1e9", "features.max_range_m must be a finite number in (0 … 1,000]"),
    ("features.elevation_max_deg=.inf", "features.elevation_max_deg must be a finite number"),
    ("features.elevation_min_deg=30", "elevation range must satisfy -90 ≤ min < max ≤ 90"),
    ("num_envs=0", "num_envs must be a whole number in [1 … 64]"),
    ("eval_episodes=-1", "eval_episodes"),
]


@pytest.mark.parametrize(
    ("item", "expected"), SET_OUT_OF_LIMITS, ids=[i for i, _ in SET_OUT_OF_LIMITS]
)
def test_a_set_value_out_of_its_limits_is_one_line_before_any_work(
    tmp_path: Path, item: str, expected: str
) -> None:
    # They once started the run (exit 1 later) or trained on (exit 0): NaN passes every
    # comparison, and the algorithm's section had no checks at all.
    res = CliRunner().invoke(cli, ["train", *TINY, "--out", str(tmp_path / "s"), "--set", item])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rmfcli: error: --set "), res.stderr
    assert expected in lines[0], lines[0]
    assert not (tmp_path / "s").exists()


def test_the_options_and_the_config_share_one_limit_each() -> None:
    """At and around each end of its range, an option takes a value exactly when the config
    (so --set and a config file) does."""
    import click

    from rmfcli import limits
    from rmfcli.commands import options as opt

    shared = {"seed": opt.SEED, "steps": opt.STEPS, "num_envs": opt.NUM_ENVS,
              "eval_episodes": opt.EVAL_EPISODES, "checkpoint_steps": opt.STEPS}  # fmt: skip
    for key, option in shared.items():
        limit = limits.TRAIN[key]
        for value in (int(limit.lo) - 1, int(limit.lo), int(limit.hi), int(limit.hi) + 1):
            try:
                option.convert(value, None, None)
                by_option = True
            except click.BadParameter:
                by_option = False
            try:
                preset_config("default", "oa", (1,), **{key: value})
                by_config = True
            except ConfigError:
                by_config = False
            assert by_option == by_config == limit.admits(value), (key, value)
    for field, noise in opt.NOISE_LIMITS.values():
        limit = limits.LIDAR_NOISE[field]
        assert (noise.min, noise.max, noise.min_open) == (limit.lo, limit.hi, limit.lo_open)
    # The features' layout: --sectors, --stacks, --max-range against --set features.*
    # (FeatureParams, which a config file and a policy file go through too); --elevation's
    # range is the limit of each end of the band (their order is FeatureParams' own check).
    cfg = preset_config("default", "oa", (1,))
    layout: dict[str, click.ParamType] = {
        "sectors": opt.SECTORS, "stacks": opt.STACKS, "max_range_m": opt.FEATURE_RANGE_M
    }  # fmt: skip
    for key, kind in layout.items():
        limit = limits.FEATURES[key]
        ends: list[float] = [limit.lo, limit.hi]
        if limit.integer:  # whole numbers as ints: a float is no whole number to the config
            ends = [int(limit.lo), int(limit.hi)]
        step: float = 1 if limit.integer else 0.5
        for x in (ends[0] - step, *ends, ends[0] + step, ends[1] - step, ends[1] + step):
            try:
                kind.convert(x, None, None)
                by_option = True
            except click.BadParameter:
                by_option = False
            try:
                apply(cfg, {f"features.{key}": x})
                by_set = True
            except ConfigError:
                by_set = False
            assert by_option == by_set == limit.admits(x), (key, x, by_option, by_set)
    for key in ("elevation_min_deg", "elevation_max_deg"):
        limit, kind = limits.FEATURES[key], opt.ELEVATION_DEG
        assert (kind.min, kind.max, kind.min_open, kind.max_open) == (
            limit.lo, limit.hi, limit.lo_open, limit.hi_open
        )  # fmt: skip


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ({"algo": {"learning_rate": float("nan")}}, "algo.learning_rate must be"),
        ({"algo": {"batch_size": True}}, "algo.batch_size must be a whole number"),
        ({"algo": {"gamma": "0.9"}}, "algo.gamma must be a finite number"),
        ({"steps_per_stage": {1: "x"}}, "steps_per_stage.1 must be a whole number"),
        ({"lidar_noise": [1, 2]}, "lidar_noise must be a mapping"),
        ({"num_envs": 10**400}, "num_envs must be a whole number"),
    ],
)
def test_a_config_file_out_of_its_limits_does_not_resume(
    tmp_path: Path, edit: dict[str, Any], expected: str
) -> None:
    import yaml

    run = tmp_path / "run"
    (run / "checkpoint").mkdir(parents=True)
    data = preset_config("default", "oa", (1,)).to_dict()
    for key, value in edit.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    (run / "config.yaml").write_text(yaml.safe_dump(data))
    (run / "checkpoint" / "state.json").write_text('{"stage": 1, "num_timesteps": 10}')
    before = sorted(p.name for p in run.rglob("*"))
    res = CliRunner().invoke(cli, ["train", "--resume", str(run), "--no-progress"])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--resume {run}: config.yaml: " in lines[0], res.stderr
    assert expected in lines[0], lines[0]
    assert sorted(p.name for p in run.rglob("*")) == before


def test_every_config_limit_is_in_the_cli_reference() -> None:
    from rmfcli.limits import config_limits_markdown

    table = config_limits_markdown()
    assert "nan" not in table.lower() and "algo.learning_rate` | (0 … 1]" in table
    doc = (Path(__file__).parents[1] / "docs" / "cli.md").read_text()
    assert table in doc, "docs/cli.md is stale: run .venv/bin/python scripts/make_cli_doc.py"
