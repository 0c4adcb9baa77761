"""``rmfcli.outputs``: no output overwrites an input or another output; writes are atomic."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import bag_fixtures as fx
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.errors import OutputError, RmfError
from rmfcli.outputs import atomic_path, check_distinct, same_file, write_json


def run(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return res.exit_code, res.stdout, res.stderr


# -- check_distinct ---------------------------------------------------------------------------


def test_same_file_sees_spellings_links_and_hard_links(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.bag").write_bytes(b"x")
    (tmp_path / "sub").mkdir()
    os.symlink(tmp_path / "a.bag", tmp_path / "sym.bag")
    os.link(tmp_path / "a.bag", tmp_path / "hard.bag")
    assert same_file("a.bag", tmp_path / "a.bag")
    assert same_file("sub/../a.bag", "./a.bag")
    assert same_file("sym.bag", "a.bag")
    assert same_file("hard.bag", "a.bag")
    assert same_file("new.json", tmp_path / "new.json")  # neither exists
    assert not same_file("a.bag", "b.bag")


def test_check_distinct_refuses_each_kind_of_clash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = tmp_path / "in.bag"
    bag.write_bytes(b"recording")
    os.link(bag, tmp_path / "hard.bag")
    folder = tmp_path / "r2"
    folder.mkdir()
    cases: dict[str, tuple[dict[str, Path], dict[str, Path | str]]] = {
        "is the input BAG": ({"BAG": bag}, {"-o": bag}),
        "is the input BAG ": ({"BAG": bag}, {"--json": tmp_path / "hard.bag"}),
        "inside the input BAG folder": ({"BAG": folder}, {"-o": folder / "x.db3"}),
        "are the same file": ({"BAG": bag}, {"-o": tmp_path / "o.bag", "--json": "o.bag"}),
    }
    monkeypatch.chdir(tmp_path)
    for needle, (inputs, outputs) in cases.items():
        with pytest.raises(OutputError, match=needle.strip()) as info:
            check_distinct(inputs, outputs)
        assert "\n" not in str(info.value)
    # Repeated labels as pairs; None is skipped; distinct paths pass.
    check_distinct([("--world", bag), ("--world", None)], [("--json", tmp_path / "o.json")])
    with pytest.raises(OutputError, match=r"--record .* and --record .* are the same file"):
        check_distinct([], [("--record", "a.rrd"), ("--record", tmp_path / "a.rrd")])
    assert issubclass(OutputError, RmfError)


# -- the commands -------------------------------------------------------------------------------


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    return fx.write_ros1(tmp_path / "in.bag")


def _clash_cases(bag: Path, tmp: Path) -> dict[str, list[str]]:
    hard = tmp / "hard.bag"
    os.link(bag, hard)
    straight = (Path(__file__).parents[1] / "rmfcli/worlds/straight.yaml").read_text()
    (tmp / "w.yaml").write_text(straight.replace("name: straight", "name: mine"))
    policy = tmp / "p.rrd"
    policy.write_bytes(b"not really a policy")
    return {
        "filter -o BAG": ["filter", str(bag), "-o", str(bag)],
        "filter -o hard link": ["filter", str(bag), "-o", str(hard)],
        "filter --json BAG": ["filter", str(bag), "-o", str(tmp / "o.bag"), "--json", str(bag)],
        "filter --json -o": [
            "filter", str(bag), "-o", str(tmp / "o.bag"), "--json", str(tmp / "o.bag"),
        ],
        "filter default -o": ["filter", str(bag), "--json", "in_sor.bag"],
        "features -o BAG": ["features", str(tmp / "x.csv"), "-o", str(tmp / "x.csv")],
        "replay --json BAG": ["replay", str(bag), "--controller", "potential-field", "--json", str(bag)],
        "replay --record --json": [
            "replay", str(bag), "--controller", "potential-field",
            "--record", str(tmp / "r.rrd"), "--json", str(tmp / "r.rrd"),
        ],
        "replay --json --waypoints": [
            "replay", str(bag), "--controller", "potential-field",
            "--waypoints", str(tmp / "w.yaml"), "--json", str(tmp / "w.yaml"),
        ],
        "evaluate --json world": [
            "evaluate", "--controller", "potential-field", "--world", str(tmp / "w.yaml"),
            "--json", str(tmp / "w.yaml"),
        ],
        "evaluate --record world rrd": [
            "evaluate", "--controller", "potential-field", "--world", str(tmp / "w.yaml"),
            "--world", "straight", "--record", str(tmp / "x.rrd"),
            "--json", str(tmp / "x-mine.rrd"),
        ],
        "evaluate --plot --json": [
            "evaluate", "--controller", "potential-field", "--world", "straight",
            "--plot", str(tmp), "--json", str(tmp / "straight.png"),
        ],
        "demo --record policy": ["demo", "--policy", str(policy), "--record", str(policy)],
        "bench --out --markdown": ["bench", "--out", str(tmp / "b"), "--markdown", str(tmp / "b")],
    }  # fmt: skip


def test_no_command_overwrites_an_input_or_another_output(
    bag: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(tmp_path / "cache"))
    (tmp_path / "x.csv").write_bytes(bag.read_bytes())
    cases = _clash_cases(bag, tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    for name, args in cases.items():
        code, out, err = run(*args)
        assert code == 2, (name, out, err)
        assert err.startswith("rmfcli: error: ") and err.count("\n") == 1, (name, err)
        assert "is the input" in err or "same file" in err, (name, err)
        after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
        assert after == before, name  # inputs byte-identical, nothing new written
    assert not (tmp_path / "cache").exists()  # the bundled flight was never generated


def test_an_output_file_option_naming_a_folder_is_refused_before_any_work(
    bag: Path, tmp_path: Path
) -> None:
    (tmp_path / "d").mkdir()
    code, _, err = run(
        "filter", str(bag), "-o", str(tmp_path / "o.bag"), "--json", str(tmp_path / "d")
    )
    assert code == 2 and "existing folder" in err
    assert not (tmp_path / "o.bag").exists()


# -- atomic_path --------------------------------------------------------------------------------


def test_atomic_path_replaces_on_success_and_leaves_nothing_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "o.json"
    write_json(target, {"a": 1})
    assert target.read_text() == '{\n  "a": 1\n}\n'
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise KeyboardInterrupt
    assert target.read_text() == '{\n  "a": 1\n}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.json"]
    with pytest.raises(OutputError, match="nothing was written"), atomic_path(target):
        pass
    with pytest.raises(OutputError, match="does not exist"), atomic_path(tmp_path / "no" / "x"):
        pass


def test_bags_output_is_the_same_module() -> None:
    import rmfcli.bags.output as old
    import rmfcli.outputs as new

    assert old.atomic_path is new.atomic_path and old.write_json is new.write_json


# -- swapped_folder and checkpoints -----------------------------------------------------------


def _write_all(folder: Path, step: int) -> None:
    for name in ("model.zip", "buffer.pkl", "state.json"):
        (folder / name).write_text(str(step))


def _steps(folder: Path) -> set[str]:
    return {(folder / n).read_text() for n in ("model.zip", "buffer.pkl", "state.json")}


def test_swapped_folder_replaces_the_whole_folder_or_nothing(tmp_path: Path) -> None:
    from rmfcli.outputs import swapped_folder

    ckpt = tmp_path / "checkpoint"
    ckpt.mkdir()  # a real folder, as runs made before the swap wrote it
    _write_all(ckpt, 0)
    with swapped_folder(ckpt) as tmp:
        _write_all(tmp, 1)
    assert ckpt.is_symlink() and _steps(ckpt) == {"1"}
    with pytest.raises(KeyboardInterrupt), swapped_folder(ckpt) as tmp:
        (tmp / "model.zip").write_text("2")
        raise KeyboardInterrupt  # a stop between the model and the buffer
    assert _steps(ckpt) == {"1"}
    (tmp_path / ".checkpoint.cut.d").mkdir()  # what a SIGKILL mid-write leaves
    with swapped_folder(ckpt) as tmp:
        _write_all(tmp, 3)
    assert _steps(ckpt) == {"3"}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["checkpoint", os.readlink(ckpt)])
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError, match="not a folder"), swapped_folder(tmp_path / "afile"):
        pass


def test_save_checkpoint_writes_model_buffer_and_state_of_one_step(tmp_path: Path) -> None:
    import json

    from rmfcli.rl.callbacks import save_checkpoint

    class Model:
        num_timesteps = 0

        def save(self, path: Path) -> None:
            path.write_text(f"model {self.num_timesteps}")

        def save_replay_buffer(self, path: Path) -> None:
            if self.num_timesteps == 3:
                raise KeyboardInterrupt  # killed between the model and the buffer
            path.write_text(f"buffer {self.num_timesteps}")

    model = Model()
    for step in (1, 2, 3):
        model.num_timesteps = step
        with contextlib.suppress(KeyboardInterrupt):
            save_checkpoint(model, tmp_path / "run" / "checkpoint", {"stage": 1})
    ckpt = tmp_path / "run" / "checkpoint"
    assert (ckpt / "model.zip").read_text() == "model 2"
    assert (ckpt / "buffer.pkl").read_text() == "buffer 2"
    assert json.loads((ckpt / "state.json").read_text()) == {"stage": 1, "num_timesteps": 2}


KILL_LOOP = """
import sys
from pathlib import Path
from rmfcli.outputs import swapped_folder

ckpt, step, pad = Path(sys.argv[1]), 0, "x" * 200_000
print("ready", flush=True)
while True:
    step += 1
    with swapped_folder(ckpt) as tmp:
        for name in ("model.zip", "buffer.pkl", "state.json"):
            (tmp / name).write_text(f"{step}\\n{pad}")
"""


@pytest.mark.slow
def test_a_checkpoint_killed_at_random_moments_is_always_one_step(tmp_path: Path) -> None:
    import random
    import signal
    import subprocess
    import sys
    import time

    ckpt = tmp_path / "checkpoint"
    rng = random.Random(0)
    for kill in range(8):
        proc = subprocess.Popen(
            [sys.executable, "-c", KILL_LOOP, str(ckpt)], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
        time.sleep(rng.uniform(0.05, 0.4))
        proc.send_signal(signal.SIGKILL if kill % 2 else signal.SIGTERM)
        proc.wait(timeout=30)
        if ckpt.exists():
            steps = {
                (ckpt / n).read_text().split("\n")[0]
                for n in ("model.zip", "buffer.pkl", "state.json")
            }
            assert len(steps) == 1, (kill, steps)
    assert ckpt.exists()
