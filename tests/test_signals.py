"""SIGTERM is handled as Ctrl-C is: the command stops, leaves nothing half-written, exits 143."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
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
