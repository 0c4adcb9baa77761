"""SIGTERM is handled as Ctrl-C is: the command stops, leaves nothing half-written, exits 143."""

from __future__ import annotations

import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import bag_fixtures as fx
import pytest

pytestmark = pytest.mark.slow


def test_sigterm_during_filter_leaves_no_part_files(tmp_path: Path) -> None:
    bag = fx.write_slow_ros1(tmp_path / "in.bag")
    before = bag.read_bytes()
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "rmfcli", "filter", str(bag), "--sor-k", "100",
         "-o", str(out / "m.bag"), "--record", str(out / "m.rrd"), "--json", str(out / "m.json")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    # Wait until the outputs are being written: their hidden .part folders exist.
    deadline = time.monotonic() + 60
    while not list(out.iterdir()) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, f"filter ended before it could be stopped: {proc.communicate()}"
    assert any(p.name.endswith(".part") for p in out.iterdir())
    time.sleep(0.3)  # into the scans
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 143, (stdout, stderr)
    assert stderr.strip().splitlines()[-1] == "rmfcli: error: terminated (SIGTERM)"
    assert "Traceback" not in stderr
    assert list(out.iterdir()) == []  # no output, no .part folder
    assert bag.read_bytes() == before


def test_an_interrupt_an_extension_turned_into_its_own_error_is_still_an_interrupt() -> None:
    # pybind11 re-raises what interrupts a module's initialisation as "ImportError:
    # initialization failed" with the interrupt as its cause: SIGTERM during `import open3d`.
    import click
    from click.testing import CliRunner

    from rmfcli.cli import Terminated, user_errors

    def command(interrupt: BaseException) -> click.Command:
        @click.command()
        @user_errors
        def run() -> None:
            try:
                raise interrupt
            except BaseException as err:
                raise ImportError("initialization failed") from err

        return run

    res = CliRunner().invoke(command(Terminated()), [])
    assert res.exit_code == 143 and res.stderr == "rmfcli: error: terminated (SIGTERM)\n"
    res = CliRunner().invoke(command(KeyboardInterrupt()), [])
    assert res.exit_code == 130 and res.stderr == "rmfcli: error: interrupted\n"
    res = CliRunner().invoke(command(ValueError("a bug")), [])
    assert isinstance(res.exception, ImportError)  # anything else is still a bug, shown as one


def test_sigterm_before_the_first_checkpoint_leaves_no_run_folder(tmp_path: Path) -> None:
    """A run stopped before it has anything to resume from leaves nothing behind (issue 14)."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rmfcli", "train", "--stage", "1", "--steps", "20000",
         "--demo-steps", "5000", "--eval-episodes", "0", "--no-progress", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not (out / "config.yaml").exists() and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.2)
    assert (out / "config.yaml").exists()
    time.sleep(2.0)  # into the demonstrations: no checkpoint yet
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143, stderr.decode(errors="replace")[-2000:]
    assert not out.exists()


SIGTERM_IN_A_FINALISER = """
import os, signal, sys, time
from rmfcli import cli

@cli.cli.command("selfterm")
@cli.user_errors
def selfterm() -> None:
    class Finalised:
        def __del__(self) -> None:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(100_000):  # the handler runs here, where Python cannot raise
                pass
    Finalised()
    time.sleep(30)
    print("went on")

sys.argv = ["rmfcli", "selfterm"]
cli.main()
"""


def test_sigterm_inside_a_finaliser_still_stops_the_command() -> None:
    # CI once caught SIGTERM in importlib's weakref callback: "Exception ignored", a traceback,
    # and the training went on as if never told to stop.
    t0 = time.monotonic()
    res = subprocess.run(
        [sys.executable, "-c", SIGTERM_IN_A_FINALISER], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 143, (res.stdout, res.stderr)
    assert res.stderr == "rmfcli: error: terminated (SIGTERM)\n"
    assert "went on" not in res.stdout
    assert time.monotonic() - t0 < 25


SIGTERM_DURING_IMPORT_OPEN3D = """
import os, signal, sys, threading, time
from rmfcli import cli

DELAY = float(sys.argv[1])  # after Open3D's extension starts loading; < 0: measure how long
begun = {}

class Watch:
    def find_spec(self, name, path=None, target=None):
        begun.setdefault(name, time.perf_counter())
        if name == "open3d.pybind" and DELAY >= 0:
            threading.Timer(DELAY, os.kill, (os.getpid(), signal.SIGTERM)).start()
        return None

@cli.cli.command("importer")
@cli.user_errors
def importer() -> None:
    sys.meta_path.insert(0, Watch())
    from rmfcli.quiet import quiet_import
    quiet_import("open3d")
    if DELAY < 0:
        print(begun["open3d.visualization"] - begun["open3d.pybind"])
        return
    time.sleep(30)
    print("went on")

sys.argv = ["rmfcli", "importer"]
cli.main()
"""


def test_sigterm_during_import_open3d_is_143() -> None:
    # Open3D's pybind11 module stopped half-way through its initialisation keeps the tensors
    # it had made; at exit its memory statistic finds them and calls exit(1) from a C++
    # destructor, after Python's 143. It made test_sigterm_before_the_first_checkpoint_...
    # exit 1 about one run in four (its SIGTERM often lands in `import open3d`); here a plain
    # `import open3d` exits 1 for a third of these moments.
    run = [sys.executable, "-c", SIGTERM_DURING_IMPORT_OPEN3D]
    took = float(subprocess.run([*run, "-1"], capture_output=True, text=True, check=True).stdout)
    for k in range(1, 10):
        res = subprocess.run([*run, f"{took * k / 10:.3f}"], capture_output=True, text=True,
                             timeout=60)  # fmt: skip
        assert res.returncode == 143, (k, took, res.stdout, res.stderr[-2000:])
        assert res.stderr == "rmfcli: error: terminated (SIGTERM)\n" and not res.stdout, res


# -- SIGTERM under --ray ------------------------------------------------------------------------
# A local Ray cluster's daemons start in rmfcli's process group: a SIGTERM sent to the group
# (``timeout``, a job scheduler) once killed them under the driver, which then hung a minute and
# died with Ray's stack dump (exit 134); sent to rmfcli alone, Ray's own handler gave exit 1.

RMFCLI = [sys.executable, "-m", "rmfcli"]


def _session_processes(sid: int) -> list[str]:
    """The processes still alive in session ``sid`` (the command and whatever it started)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        name, fields = text[text.index("(") + 1 : text.rindex(")")], text[text.rindex(")") + 2 :]
        state, session = fields.split()[0], int(fields.split()[3])
        if session == sid and state != "Z":
            alive.append(f"{stat.parent.name} {name}")
    return alive


def _sigterm_at(args: list[str], delay: float, to_group: bool) -> tuple[int | None, str]:
    """Run rmfcli ``args`` in a session of its own, SIGTERM it (or its whole process group)
    after ``delay`` s; its exit status (None: it had finished before) and stderr. Every
    process it started must be gone within 15 s of its exit."""
    proc = subprocess.Popen(
        [*RMFCLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        proc.wait(timeout=delay)
        return None, proc.communicate()[1]
    except subprocess.TimeoutExpired:
        pass
    if to_group:
        os.killpg(proc.pid, signal.SIGTERM)
    else:
        proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    deadline = time.monotonic() + 15
    while _session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _session_processes(proc.pid)
    assert not left, (delay, to_group, left, stderr[-2000:])
    return proc.returncode, stderr


def _check_one_line(code: int | None, stderr: str, own: str) -> None:
    """Exit 143 and, besides rmfcli's own progress lines (``own``, a regex), only its one
    line: no Ray dump, log line or traceback."""
    assert code == 143, stderr[-3000:]
    lines = stderr.strip().splitlines()
    assert lines[-1] == "rmfcli: error: terminated (SIGTERM)", stderr[-3000:]
    assert all(re.match(own, line) for line in lines[:-1]), stderr[-3000:]


def _moments(name: str, lo: float, hi: float, n: int = 5) -> list[tuple[float, bool]]:
    seed = int(os.environ.get("RMFCLI_SIGNAL_SEED", random.randrange(2**32)))
    rng = random.Random(seed)
    print(f"{name}: RMFCLI_SIGNAL_SEED={seed}")
    # Sent to the process alone and to its whole group, alternately.
    return [(rng.uniform(lo, hi), k % 2 == 1) for k in range(n)]


def _sigterm_in_time(
    args: list[str], delay: float, to_group: bool, earliest: float, finished: Callable[[str], None]
) -> tuple[int | None, str, float]:
    """``_sigterm_at``; where the command finished before the signal (a fast machine), call
    ``finished(stderr)`` (check and clear its outputs) and try again earlier — halving the delay,
    never below ``earliest`` — up to three times. (code or None, stderr, the delay used)."""
    code, stderr = _sigterm_at(args, delay, to_group)
    for _ in range(3):
        if code is not None:
            break
        finished(stderr)
        delay = max(earliest, delay / 2)
        code, stderr = _sigterm_at(args, delay, to_group)
    return code, stderr, delay


def test_sigterm_under_ray_evaluate_is_143_one_line_and_no_output(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    args = ["evaluate", "--policy", "oa", "--world", "straight", "--episodes", "2",
            "--ray", "auto", "--json", str(out / "e.json")]  # fmt: skip
    stopped = 0
    for delay, to_group in _moments("evaluate", 0.5, 9.0):
        code, stderr, delay = _sigterm_in_time(
            args, delay, to_group, 0.5, lambda _err: (out / "e.json").unlink()
        )
        if code is None:
            (out / "e.json").unlink()
            continue
        _check_one_line(code, stderr, r"(flying \d+ episode|\d+/\d+ episodes flown)")
        assert list(out.iterdir()) == [], (delay, to_group)
        stopped += 1
    assert stopped >= 4


def test_sigterm_under_local_workers_evaluate_is_143_one_line_and_no_output(
    tmp_path: Path,
) -> None:
    # Each spawned worker printed pybullet's "pybullet build time: …" banner on stderr when it
    # imported it, so a stopped `evaluate --workers 2` was three lines or more.
    out = tmp_path / "out"
    out.mkdir()
    args = ["evaluate", "--policy", "oa", "--world", "straight", "--episodes", "2",
            "--workers", "2", "--json", str(out / "e.json")]  # fmt: skip

    def finished(stderr: str) -> None:
        assert "pybullet" not in stderr, stderr
        (out / "e.json").unlink()

    stopped = 0
    for delay, to_group in _moments("evaluate --workers", 3.0, 12.0, n=4):
        code, stderr, delay = _sigterm_in_time(args, delay, to_group, 3.0, finished)
        if code is None:
            finished(stderr)
            continue
        _check_one_line(code, stderr, r"(flying \d+ episode|\d+/\d+ episodes flown)")
        assert list(out.iterdir()) == [], (delay, to_group)
        stopped += 1
    assert stopped >= 3


def test_sigterm_under_ray_train_seeds_leaves_only_resumable_runs(tmp_path: Path) -> None:
    from rmfcli.rl.train import _load_run

    args = ["train", "--stage", "1", "--steps", "300", "--demo-steps", "0", "--eval-episodes",
            "0", "--checkpoint-steps", "100", "--no-progress", "--seeds", "0,1", "--ray", "auto"]  # fmt: skip
    stopped = 0
    for k, (delay, to_group) in enumerate(_moments("train", 1.0, 14.0)):
        out = tmp_path / f"sweep-{k}"

        def finished(_err: str, out: Path = out) -> None:
            assert (out / "sweep.json").is_file()
            shutil.rmtree(out)

        code, stderr, delay = _sigterm_in_time(
            [*args, "--out", str(out)], delay, to_group, 1.0, finished
        )
        if code is None:
            finished(stderr)
            continue
        _check_one_line(code, stderr, r"$^")  # nothing else on stderr
        stopped += 1
        if not out.exists():
            continue
        assert not (out / "sweep.json").exists() and not (out / "sweep.md").exists()
        for run in out.iterdir():
            assert run.name in ("seed-0", "seed-1"), run
            _load_run(run)  # raises unless it resumes
            hidden = [p.name for p in run.iterdir() if p.name.startswith(".")]
            assert hidden == [(run / "checkpoint").resolve().name], hidden
    assert stopped >= 4


def test_sigterm_at_any_moment_of_map_leaves_all_of_its_files_or_none(tmp_path: Path) -> None:
    """`rmfcli map` writes a world, its mesh and the points as one set: a SIGTERM at 6 random
    moments of a run leaves all three or none (and no temporary file) and exits 143 with one
    line — or, done before the signal, 0; or, signalled while Python itself starts, before any
    handler of rmfcli's exists, dies of it with nothing written."""
    bag = fx.write_ros1(tmp_path / "in.bag")
    script = "import sys\nfrom rmfcli.cli import main\nsys.argv = ['rmfcli', *sys.argv[1:]]\nmain()"
    cmd = [sys.executable, "-c", script, "map", str(bag), "--no-filter", "-o"]
    env = {**os.environ, "RMFCLI_DATA_DIR": str(tmp_path / "cache")}
    (tmp_path / "full").mkdir()
    t0 = time.perf_counter()
    subprocess.run([*cmd, "full/m.yaml"], cwd=tmp_path, env=env, check=True, capture_output=True)
    full = time.perf_counter() - t0
    made = sorted(p.name for p in (tmp_path / "full").iterdir())
    assert made == ["m.ply", "m.points.ply", "m.yaml"], made
    rng = random.Random(29)
    stopped = 0
    for i in range(6):
        out = tmp_path / f"run{i}"
        out.mkdir()
        proc = subprocess.Popen(
            [*cmd, str(out / "m.yaml")], cwd=tmp_path, env=env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        time.sleep(rng.uniform(0.2, 1.0) * full)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        left = sorted(p.name for p in out.iterdir())  # hidden temporaries included
        assert left in ([], made), (i, left)
        if proc.returncode == 143:
            stopped += 1
            assert err == "rmfcli: error: terminated (SIGTERM)\n", err
            # Stopped: nothing of the set — or, stopped after the set was renamed into place
            # (while the summary prints), the whole set; never a part (checked above).
        elif proc.returncode == -signal.SIGTERM:
            stopped += 1
            # Signalled while Python starts, before rmfcli's handler exists (nothing written), or
            # as the interpreter shuts down after the set is in place (all of it): all or none,
            # as checked above.
            pass
        else:
            assert proc.returncode == 0 and left == made, (proc.returncode, err)
    assert stopped >= 1  # at least one of the moments fell inside the run
