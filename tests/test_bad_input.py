"""Bad input, round two (issue 23): every input protected from the outputs, every unwritable
output one line before any work, outputs written as one set, no hang on a special file, one
line meaning one line, and messages that tell the truth.

Each command case asserts the same contract: exit code 2, one line on stderr that starts
``rmfcli: error:``, no traceback, nothing new written and every input byte-identical, within
10 s.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import bag_fixtures as fx
import click
import numpy as np
import pytest
from click.testing import CliRunner

from rmfcli.cli import cli
from rmfcli.commands.base import user_errors, warn
from rmfcli.errors import BagError, InputError, OutputError
from rmfcli.outputs import (
    check_out_folder,
    check_writable,
    output_set,
    special_kind,
)
from rmfcli.policies import SHIPPED, resolve_policy, shipped_policy
from rmfcli.sim.mesh_io import write_mesh_file

ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False
SECONDS = 10.0


def _files(folder: Path) -> dict[str, bytes]:
    """Every regular file under ``folder`` (hidden ones too) and its bytes."""
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.is_symlink() and special_kind(p) is None
    }


def _refused(args: list[str], folder: Path, needle: str = "") -> str:
    """Run ``rmfcli ARGS``: exit 2, one line, nothing written or changed under ``folder``."""
    before = _files(folder)
    t0 = time.perf_counter()
    res = CliRunner().invoke(cli, args, catch_exceptions=False)
    took = time.perf_counter() - t0
    err = res.stderr
    assert res.exit_code == 2, (args, res.stdout, err)
    assert err.startswith("rmfcli: error: ") and err.count("\n") == 1, (args, err)
    assert "Traceback" not in err and not res.stdout, (args, res.stdout)
    assert needle in err, (args, err)
    assert took < SECONDS, (args, took)
    assert _files(folder) == before, args  # nothing new, every input byte-identical
    return err


@pytest.fixture(autouse=True)
def _here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(tmp_path / "cache"))


def _mesh_world(folder: Path, name: str = "t") -> Path:
    """A world file ``NAME.yaml`` whose one mesh (a tetrahedron, clear of the route) is the
    file ``NAME.ply`` beside it."""
    write_mesh_file(
        folder / f"{name}.ply",
        [[20, 20, 0], [21, 20, 0], [20, 21, 0], [20, 20, 1]],
        [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
    world = folder / f"{name}.yaml"
    world.write_text(
        f"name: {name}\nmeshes:\n  - {{file: {name}.ply}}\nspawn: [0, 0, 1]\n"
        "waypoints:\n  - [5, 0, 1]\n"
    )
    return world


def _frames(folder: Path, n: int = 2) -> Path:
    """A folder of ``n`` KITTI .bin frames (a few points each)."""
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        rec = np.ones((50, 4), dtype="<f4")
        rec[:, :3] = rng.uniform(-5, 5, (50, 3))
        rec.tofile(folder / f"{i:06d}.bin")
    return folder


def _pcap(path: Path) -> Path:
    """A pcap file: the global header only (little-endian, microseconds, Ethernet)."""
    path.write_bytes(bytes.fromhex("d4c3b2a1020004000000000000000000ffff000001000000"))
    return path


# -- 1: every input is an input -----------------------------------------------------------------


def test_every_file_a_command_reads_is_protected(tmp_path: Path) -> None:
    bag = fx.write_ros1(tmp_path / "in.bag")
    meta = tmp_path / "meta.json"
    meta.write_text('{"sensor": "not really"}\n')
    _mesh_world(tmp_path)
    frames = _frames(tmp_path / "frames")
    poses = tmp_path / "poses.txt"
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 2)
    cap = _pcap(tmp_path / "cap.pcap")
    (tmp_path / "cap.json").write_text("{}\n")
    run = tmp_path / "run"
    run.mkdir()
    shutil.copyfile(shipped_policy("oa"), run / "policy.pt")
    wp = tmp_path / "wp.txt"
    wp.write_text("1 0 0\n")
    cases = {
        "filter --json over --meta": [
            "filter", str(cap), "--meta", str(meta), "-o", "x.npz", "--json", str(meta),
        ],
        "filter --json over the pcap's metadata beside it": [
            "filter", str(cap), "-o", "x.npz", "--json", "cap.json",
        ],
        "inspect --write-poses over --poses-file": [
            "inspect", str(frames), "--poses-file", str(poses), "--write-poses", str(poses),
        ],
        "features' sidecar over --meta": [
            "features", str(cap), "--meta", "out.csv.json", "-o", "out.csv",
        ],
        "features -o over --poses-file": [
            "features", str(frames), "--poses-file", "p.txt", "-o", "p.txt",
        ],
        "evaluate --json over the world's mesh": [
            "evaluate", "--controller", "potential-field", "--world", "t.yaml", "--json", "t.ply",
        ],
        "worlds show --plot over the world's mesh": ["worlds", "show", "t.yaml", "--plot", "t.ply"],
        "replay --json over --map's mesh": [
            "replay", str(bag), "--controller", "potential-field", "--map", "t.yaml",
            "--json", "t.ply",
        ],
        "replay --record over --meta": [
            "replay", str(cap), "--controller", "potential-field", "--meta", str(meta),
            "--record", str(meta.with_suffix(".rrd")), "--json", str(meta),
        ],
        "map's mesh OUT.ply over --waypoints": [
            "map", str(bag), "-o", "wp.yaml", "--waypoints", "wp.ply",
        ],
        "map's OUT.points.ply over --poses-file": [
            "map", str(frames), "-o", "m.yaml", "--poses-file", "m.points.ply",
        ],
        "train --out over --init": ["train", "--init", str(run / "policy.pt"), "--out", str(run)],
    }  # fmt: skip
    (tmp_path / "wp.ply").write_text("1 0 0\n")
    (tmp_path / "p.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 2)
    (tmp_path / "m.points.ply").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 2)
    (tmp_path / "out.csv.json").write_text("{}\n")
    for name, args in cases.items():
        err = _refused(args, tmp_path)
        assert "is the input" in err or "same file" in err, (name, err)


# -- 2: an unwritable output is one line, before any work -----------------------------------------


def _unwritable_cases(bad: Path, bag: Path) -> dict[str, list[str]]:
    """Every command and output option, each with an output under ``bad``."""
    pf = ["--controller", "potential-field", "--world", "straight", "--episodes", "1"]
    return {
        "worlds generate -o": ["worlds", "generate", "tunnel", "--seed", "1", "-o", f"{bad}/w.yaml"],
        "worlds generate --plot": [
            "worlds", "generate", "tunnel", "--seed", "1", "-o", "w.yaml", "--plot", f"{bad}/p.png",
        ],
        "worlds show --plot": ["worlds", "show", "straight", "--plot", f"{bad}/p.png"],
        "evaluate --plot": ["evaluate", *pf, "--plot", f"{bad}/plots"],
        "evaluate --json": ["evaluate", *pf, "--json", f"{bad}/r.json"],
        "evaluate --record": ["evaluate", *pf, "--record", f"{bad}/r.rrd"],
        "train --out": ["train", "--steps", "10", "--out", f"{bad}/run"],
        "train --seeds --out": ["train", "--steps", "10", "--seeds", "0-1", "--out", f"{bad}/s"],
        "train --set --out": [
            "train", "--steps", "10", "--set", "algo.learning_rate=1e-3,3e-4", "--out", f"{bad}/s",
        ],
        "inspect --write-poses": ["inspect", str(bag), "--write-poses", f"{bad}/p.txt"],
        "filter -o": ["filter", str(bag), "-o", f"{bad}/o.bag"],
        "filter --json": ["filter", str(bag), "-o", "o.bag", "--json", f"{bad}/s.json"],
        "filter --record": ["filter", str(bag), "-o", "o.bag", "--record", f"{bad}/r.rrd"],
        "features -o": ["features", str(bag), "-o", f"{bad}/f.csv"],
        "map -o": ["map", str(bag), "-o", f"{bad}/m.yaml"],
        "map --json": ["map", str(bag), "-o", "m.yaml", "--json", f"{bad}/m.json"],
        "replay --record": [
            "replay", str(bag), "--controller", "potential-field", "--record", f"{bad}/r.rrd",
        ],
        "replay --json": [
            "replay", str(bag), "--controller", "potential-field", "--json", f"{bad}/r.json",
        ],
        "demo --record": ["demo", "--record", f"{bad}/d.rrd"],
        "bench --out": ["bench", "--quick", "--out", f"{bad}/b.json"],
        "dataset mine -o": ["dataset", "mine", "-o", f"{bad}/m.bag", "--duration", "1"],
    }  # fmt: skip


def test_an_output_below_a_file_is_one_line_before_any_work(tmp_path: Path) -> None:
    bag = fx.write_ros1(tmp_path / "in.bag")
    (tmp_path / "afile").write_text("a file, not a folder\n")
    for name, args in _unwritable_cases(Path("afile"), bag).items():
        err = _refused(args, tmp_path, "afile is a file, not a folder")
        assert "Invalid value for" in err, (name, err)
    assert not (tmp_path / "cache").exists()  # the bundled flight was never generated


@pytest.mark.skipif(ROOT, reason="root writes into a read-only folder: chmod stops no one")
def test_an_output_in_a_read_only_folder_is_one_line_before_any_work(tmp_path: Path) -> None:
    bag = fx.write_ros1(tmp_path / "in.bag")
    ro = tmp_path / "RO"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for _name, args in _unwritable_cases(Path("RO"), bag).items():
            _refused(args, tmp_path, "cannot write in RO")
    finally:
        ro.chmod(0o755)


def test_check_writable_and_check_out_folder_say_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "f").write_text("x")
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match="f is a file, not a folder"):
        check_writable(tmp_path / "f" / "a" / "o.json")
    with pytest.raises(OutputError, match=r"folder .*missing does not exist"):
        check_writable(tmp_path / "missing" / "o.json")
    with pytest.raises(OutputError, match="is an existing folder"):
        check_writable(tmp_path / "d")
    check_writable(tmp_path / "d", folder=True)
    with pytest.raises(OutputError, match="exists and is not a folder"):
        check_writable(tmp_path / "f", folder=True)
    check_out_folder(tmp_path / "new" / "deeper")  # made on the way: fine
    with pytest.raises(OutputError, match="is a file, not a folder"):
        check_out_folder(tmp_path / "f")
    with pytest.raises(OutputError, match="f is a file, not a folder"):
        check_out_folder(tmp_path / "f" / "run")
    # What a read-only folder says, for root too: os.access is what is asked.
    monkeypatch.setattr(os, "access", lambda *_a, **_k: False)
    with pytest.raises(OutputError, match=r"cannot write in .*d \(permission denied\)"):
        check_writable(tmp_path / "d" / "o.json")
    with pytest.raises(OutputError, match="permission denied"):
        check_out_folder(tmp_path / "d" / "run")


# -- 3: outputs as one set ----------------------------------------------------------------------


def test_output_set_writes_all_or_none(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "sub").mkdir()
    targets = [tmp_path / "w.yaml", tmp_path / "w.ply", tmp_path / "sub" / "p.png"]
    for t in targets:
        t.write_text(f"old {t.name}")
    old = _files(tmp_path)

    # Failing while writing: every old file as it was, no temporary left.
    with pytest.raises(RuntimeError), output_set(targets) as tmps:
        assert [t.name for t in tmps] == [t.name for t in targets]
        assert tmps[0].parent == tmps[1].parent  # a world file's mesh lies beside it
        for t in tmps[:2]:
            t.write_text("new")
        raise RuntimeError("plotting failed")
    assert _files(tmp_path) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub", "w.ply", "w.yaml"]

    # A rename failing half-way: the renames done are undone.
    real = os.replace
    calls = {"n": 0}

    def flaky(a: object, b: object) -> None:
        calls["n"] += 1
        if calls["n"] == 4:  # old w.yaml aside, new in; old w.ply aside, then the new fails
            raise OSError(28, "No space left on device")
        real(a, b)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(OSError, match="No space"), output_set(targets) as tmps:
        for t in tmps:
            t.write_text("new")
    monkeypatch.setattr(os, "replace", real)
    assert _files(tmp_path) == old

    # A SIGTERM while renaming is held back until all are in, then raised.
    got: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda n, _f: got.append(n))
    try:

        def replace_and_signal(a: object, b: object) -> None:
            if not got and not calls.get("sent"):
                calls["sent"] = 1
                os.kill(os.getpid(), signal.SIGTERM)
            real(a, b)  # type: ignore[arg-type]

        monkeypatch.setattr(os, "replace", replace_and_signal)
        with output_set(targets) as tmps:
            for t in tmps:
                t.write_text("new")
        monkeypatch.setattr(os, "replace", real)
        assert got == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert all(t.read_text() == "new" for t in targets)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub", "w.ply", "w.yaml"]


def test_worlds_generate_failing_while_it_plots_keeps_the_old_world(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ["worlds", "generate", "tunnel", "--seed", "3", "--difficulty", "0", "-o", "w.yaml"]
    res = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    old = _files(tmp_path)
    assert set(old) == {"w.yaml", "w.ply"}

    def broken(*_a: object, **_k: object) -> None:
        raise BagError("the plot failed")  # any failure, as one line

    import rmfcli.sim.world_plot as world_plot

    monkeypatch.setattr(world_plot, "plot_world", broken)
    # Another seed: a new mesh and a new world file, neither of which may be left.
    new = [*args[:4], "4", *args[5:], "--plot", "p.png"]
    _refused(new, tmp_path, "the plot failed")
    assert _files(tmp_path) == old


_KILL_SCRIPT = """
import sys
from rmfcli.cli import main
sys.argv = ["rmfcli", *sys.argv[1:]]
main()
"""


@pytest.mark.slow
def test_worlds_generate_stopped_at_any_moment_leaves_the_old_world_or_the_new(
    tmp_path: Path,
) -> None:
    base = ["worlds", "generate", "tunnel", "--difficulty", "0", "-o", "w.yaml", "--plot", "p.png"]
    cmd = [sys.executable, "-c", _KILL_SCRIPT]
    t0 = time.perf_counter()
    subprocess.run([*cmd, *base, "--seed", "1"], cwd=tmp_path, check=True, capture_output=True)
    full = time.perf_counter() - t0
    old = _files(tmp_path)
    rng = np.random.default_rng(23)
    outcomes = set()
    for _ in range(5):
        proc = subprocess.Popen(
            [*cmd, *base, "--seed", "2"], cwd=tmp_path, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        time.sleep(float(rng.uniform(0.3, 1.2)) * full)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        now = _files(tmp_path)
        assert set(now) == set(old), now.keys()  # no temporary file left
        if proc.returncode in (143, 1):
            # 1: a SIGTERM while the command imports its libraries exits 1 with this line
            # (before this change too; issue 23 item 4, signals, is another's). What this
            # test pins is the files, below.
            assert err == "rmfcli: error: terminated (SIGTERM)\n", err
        else:  # done before the signal, or stopped before rmfcli set its handler
            assert proc.returncode in (0, -signal.SIGTERM), err
        changed = {name for name in now if now[name] != old[name]}
        assert changed in (set(), set(old)), changed  # all old or all new
        outcomes.add("new" if changed else "old")
        if changed:  # back to the old world for the next try
            for name, data in old.items():
                (tmp_path / name).write_bytes(data)
    assert outcomes  # (which of the two each stop gave depends on the machine's speed)


# -- 6: no hang on a special file ---------------------------------------------------------------


@contextlib.contextmanager
def _fifo_watchdog(fifos: list[Path]) -> Iterator[None]:
    """After ``SECONDS``, open every FIFO for writing and close it again: a reader blocked on
    one gets its end, so that a hang fails the test instead of stopping the suite."""
    done = threading.Event()

    def release() -> None:
        if done.wait(SECONDS):
            return
        for fifo in fifos:
            with contextlib.suppress(OSError):
                fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
                os.close(fd)

    thread = threading.Thread(target=release, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_a_fifo_as_any_input_is_refused_at_once(tmp_path: Path) -> None:
    bag = fx.write_ros1(tmp_path / "in.bag")
    frames = _frames(tmp_path / "frames")
    names = ["f.bag", "f.pcap", "f.json", "f.txt", "f.yaml", "f.pt", "f.ply"]
    fifos = [tmp_path / n for n in names]
    for fifo in fifos:
        os.mkfifo(fifo)
    (tmp_path / "m.yaml").write_text(
        "name: m\nmeshes:\n  - {file: f.ply}\nspawn: [0, 0, 1]\nwaypoints:\n  - [5, 0, 1]\n"
    )
    pf = ["--controller", "potential-field"]
    cases = {
        "inspect BAG": (["inspect", "f.bag"], "BAG f.bag is a FIFO"),
        "features BAG": (["features", "f.pcap", "-o", "o.csv"], "BAG f.pcap is a FIFO"),
        "filter BAG": (["filter", "f.bag", "-o", "o.npz"], "is a FIFO"),
        "map BAG": (["map", "f.bag", "-o", "o.yaml"], "is a FIFO"),
        "replay BAG": (["replay", "f.bag", *pf], "is a FIFO"),
        "--meta": (["inspect", str(bag), "--meta", "f.json"], "--meta f.json is a FIFO"),
        "--poses-file": (
            ["inspect", str(frames), "--poses-file", "f.txt"], "--poses-file f.txt is a FIFO",
        ),
        "--waypoints": (["replay", str(bag), *pf, "--waypoints", "f.txt"], "is a FIFO"),
        "--world": (["evaluate", *pf, "--world", "f.yaml"], "f.yaml is a FIFO"),
        "worlds show": (["worlds", "show", "f.yaml"], "f.yaml is a FIFO"),
        "a world's mesh": (["worlds", "show", "m.yaml"], "f.ply is a FIFO"),
        "--policy": (["evaluate", "--policy", "f.pt", "--world", "straight"], "is a FIFO"),
        "policy info": (["policy", "info", "f.pt"], "PATH f.pt is a FIFO"),
        "train --init": (["train", "--init", "f.pt", "--steps", "10", "--out", "r"], "FIFO"),
    }  # fmt: skip
    with _fifo_watchdog(fifos):
        for name, (args, needle) in cases.items():
            err = _refused(args, tmp_path, needle)
            assert "\x1b" not in err, name
    assert all(special_kind(f) == "a FIFO" for f in fifos)


def test_special_kind_names_what_is_not_a_file(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    assert special_kind(tmp_path / "f") is None
    assert special_kind(tmp_path) is None
    assert special_kind(tmp_path / "missing") is None
    if os.path.exists("/dev/null"):
        assert special_kind("/dev/null") == "a device"
    from rmfcli.outputs import check_inputs

    with pytest.raises(InputError, match="--meta /dev/null is a device"):
        check_inputs({"--meta": Path("/dev/null")})


# -- 7: one line means one line -----------------------------------------------------------------


def test_a_warning_never_comes_before_the_error_it_leads_to() -> None:
    @click.command()
    @click.option("--fail", is_flag=True)
    @user_errors
    def cmd(fail: bool) -> None:
        warn("2 of 3 scans have no point")
        np.mean(np.zeros(0))  # numpy's RuntimeWarning: silenced at the boundary
        _ = np.zeros(1) / np.zeros(1)
        if fail:
            raise BagError("no scan holds a point to map")
        click.echo("done")

    ok = CliRunner().invoke(cmd, [])
    assert ok.exit_code == 0 and ok.stdout == "done\n"
    assert ok.stderr == "rmfcli: warning: 2 of 3 scans have no point\n"
    bad = CliRunner().invoke(cmd, ["--fail"])
    assert bad.exit_code == 2 and not bad.stdout
    assert bad.stderr == "rmfcli: error: no scan holds a point to map\n"


def test_open3d_chatter_on_a_broken_mesh_is_silenced(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    # A PLY with the magic, cut short: Open3D's reader prints RPly lines to fd 2 and an ANSI
    # warning to fd 1 unless silenced.
    (tmp_path / "t.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n"
    )
    (tmp_path / "t.yaml").write_text(
        "name: t\nmeshes:\n  - {file: t.ply}\nspawn: [0, 0, 1]\nwaypoints:\n  - [5, 0, 1]\n"
    )
    capfd.readouterr()
    res = CliRunner().invoke(cli, ["worlds", "show", "t.yaml"])
    out, err = capfd.readouterr()  # what reached the real file descriptors
    assert "RPly" not in out + err and "Open3D" not in out + err, (out, err)
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.output
    assert "t.ply" in res.stderr


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("000000.ply", "hello, not a cloud\n"),  # RPly: Wrong magic number + ANSI warning
        (
            "000000.pcd",
            "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            "WIDTH 5\nHEIGHT 1\nPOINTS 5\nDATA binary\nxx",
        ),  # cut short
    ],
)
def test_open3d_chatter_on_a_broken_frame_is_silenced(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], name: str, text: str
) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / name).write_text(text)
    shutil.copy(folder / name, folder / name.replace("000000", "000001"))
    capfd.readouterr()
    err = _refused(["inspect", str(folder)], tmp_path, f"{name}: Open3D read no point")
    out, fd_err = capfd.readouterr()  # what reached the real file descriptors
    assert out == "" and fd_err == "", (out, fd_err, err)


def test_native_output_silenced_restores_the_descriptors(
    capfd: pytest.CaptureFixture[str],
) -> None:
    from rmfcli.quiet import native_output_silenced

    with native_output_silenced():
        os.write(1, b"chatter on 1\n")
        os.write(2, b"chatter on 2\n")
    os.write(1, b"after\n")
    out, err = capfd.readouterr()
    assert out == "after\n" and err == ""


def test_pybullet_is_imported_without_its_banner_and_a_failed_import_still_raises() -> None:
    # pybullet's extension prints "pybullet build time: …" on stderr when a process imports
    # it: in the command and in every --workers process, before.
    code = (
        "from rmfcli.quiet import quiet_import\n"
        "quiet_import('pybullet').connect\n"
        "try:\n"
        "    quiet_import('rmfcli_no_such_module')\n"
        "except ModuleNotFoundError as err:\n"
        "    print('raised', err.name)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    assert res.stdout == "raised rmfcli_no_such_module\n"


# -- 8: messages that tell the truth ------------------------------------------------------------


def test_a_folder_named_like_a_shipped_policy_does_not_hide_it(tmp_path: Path) -> None:
    for name in SHIPPED:
        (tmp_path / name).mkdir()
        assert resolve_policy(name) == shipped_policy(name)
    assert resolve_policy("./oa") == Path("oa")  # a path still names the folder
    (tmp_path / "tracking").rmdir()
    (tmp_path / "tracking").write_bytes(b"a file of that name wins")
    assert resolve_policy("tracking") == Path("tracking")
    res = CliRunner().invoke(cli, ["policy", "info", "oa", "--json"])
    assert res.exit_code == 0, res.output
    assert '"task": "oa"' in res.stdout


@pytest.mark.parametrize(
    "command",
    [["evaluate"], ["replay"], ["demo"], ["train"], ["policy", "info"]],
)
def test_help_names_every_shipped_policy(command: list[str]) -> None:
    res = CliRunner().invoke(cli, [*command, "--help"], terminal_width=400)
    assert res.exit_code == 0
    text = " ".join(res.stdout.split())
    assert ", ".join(SHIPPED) in text, text


def test_train_names_curves_only_when_it_wrote_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rmfcli.commands.train_commands import _summary

    _summary([], tmp_path)
    out = capsys.readouterr().out
    assert "curves.png" not in out and "no learning curves" in out
    (tmp_path / "curves.png").write_bytes(b"png")
    _summary([], tmp_path)
    assert f"learning curves: {tmp_path / 'curves.png'}" in capsys.readouterr().out


def test_a_world_with_nothing_to_fly_is_not_a_success(tmp_path: Path) -> None:
    # A static recording's map: its one waypoint is its spawn.
    (tmp_path / "s.yaml").write_text("name: s\nspawn: [0, 0, 1]\nwaypoints:\n  - [0, 0, 1]\n")
    _refused(
        ["evaluate", "--controller", "potential-field", "--world", "s.yaml", "--episodes", "1"],
        tmp_path,
        "no route to fly",
    )
