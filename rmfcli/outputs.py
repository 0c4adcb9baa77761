"""Every file rmfcli writes: never over one of its inputs, never half-written, never into a
folder it cannot write; and every file it reads a file, not a pipe that never ends.

* ``check_inputs`` — an input that is a FIFO, a device or a socket is an ``InputError`` at
  once (reading one blocks, or never ends).
* ``check_writable`` — an output whose folder is missing, is a file or cannot be written in (or
  that is itself an existing folder) is an ``OutputError`` before any work; ``check_out_folder``
  is the same for an output folder made on the way (``train --out``, ``evaluate --plot``).
* ``check_distinct`` — before any work, each output path is compared with every input and
  with the other outputs (resolved paths, so ``./a.bag`` and ``a.bag`` or a symbolic link are
  one file; ``os.path.samefile`` where both exist, so hard links are too). A clash is an
  ``OutputError``: the command refuses to start rather than overwrite a recording or a policy.
* ``atomic_path`` — a temporary sibling, renamed over the target when complete and removed
  otherwise (an exception, Ctrl-C or SIGTERM — ``rmfcli.cli`` turns SIGTERM into
  ``KeyboardInterrupt``). ``write_text`` / ``write_json`` / ``write_bytes`` are built on it;
  ``PendingOutput`` is the same for a writer that stays open (a recording of a whole flight).
* ``output_set`` — several files that belong together (a world file, its meshes and its plot;
  a map's three files): each written to a temporary sibling, and all renamed over their targets
  at once, with SIGINT and SIGTERM held back meanwhile and the old files put back should a
  rename fail — so a stop or a failure at any moment leaves all the old files or all the new.
* ``swapped_folder`` — a folder of several files that must change together (a training
  checkpoint: model, replay buffer, state), written whole beside the target and swapped in with
  one rename, so that a kill at any moment leaves the previous folder or the new one, never a
  mix.

Every error here is an ``OutputError`` (an ``InputError`` for a special input file);
``rmfcli.cli`` turns it into one line and exit code 2.
"""

from __future__ import annotations

import contextlib
import glob
import json
import math
import os
import shutil
import signal
import stat
import tempfile
import threading
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from rmfcli.errors import InputError, OutputError

PathLike = str | os.PathLike[str]
# Paths keyed by how the user named them: {"BAG": path} or [("--world", a), ("--world", b)].
NamedPaths = Mapping[str, PathLike | None] | Iterable[tuple[str, PathLike | None]]


def _resolved(path: Path) -> Path:
    # strict=False: an output usually does not exist yet; its folder's links still resolve.
    return Path(os.path.abspath(path)).resolve()


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name one file: the same resolved path, or (where both exist)
    the same inode — a hard link is the file it links."""
    pa, pb = Path(a), Path(b)
    with contextlib.suppress(OSError):
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    return _resolved(pa) == _resolved(pb)


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` lies inside the existing folder ``folder`` (at any depth)."""
    if not folder.is_dir():
        return False
    here, top = _resolved(path), _resolved(folder)
    return here != top and here.is_relative_to(top)


def _named(paths: NamedPaths) -> list[tuple[str, Path]]:
    items = paths.items() if isinstance(paths, Mapping) else paths
    return [(label, Path(p)) for label, p in items if p is not None]


def special_kind(path: PathLike) -> str | None:
    """``"a FIFO"``, ``"a device"`` or ``"a socket"`` when ``path`` is one (a link is
    followed), else None (a regular file, a folder, or nothing there)."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return None


def check_inputs(inputs: NamedPaths) -> None:
    """Refuse inputs that are FIFOs, devices or sockets; call it before opening any.

    Raises:
        InputError: naming the option and the path.
    """
    for label, path in _named(inputs):
        kind = special_kind(path)
        if kind is not None:
            raise InputError(
                f"{label} {path} is {kind}, not a regular file: rmfcli reads files on disk"
            )


def _folder_of(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _unwritable_folder(folder: Path) -> str | None:
    """Why nothing can be created in ``folder`` (which should exist), or None."""
    if not folder.exists():
        # The first ancestor that is there says whether the folder is missing or a file's name.
        for above in folder.parents:
            if above.exists() and not above.is_dir():
                return f"{above} is a file, not a folder"
        return f"folder {folder} does not exist"
    if not folder.is_dir():
        return f"{folder} is a file, not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"cannot write in {folder} (permission denied)"
    return None


def check_writable(target: PathLike, *, folder: bool = False) -> None:
    """Refuse an output that could not be written: call it before any work.

    Args:
        target: the file to write (or, with ``folder``, the folder to replace whole).
        folder: ``target`` is a folder, which may exist already (``swapped_folder``).

    Raises:
        OutputError: the folder of ``target`` does not exist, is a file or cannot be written
            in; ``target`` is an existing folder (or, with ``folder``, an existing file).
    """
    target = Path(target)
    why = _unwritable_folder(_folder_of(target))
    if why is not None:
        raise OutputError(f"{target}: {why}")
    if target.is_dir() and not folder:
        raise OutputError(f"{target} is an existing folder; remove it or choose another output")
    if folder and target.exists() and not target.is_dir():
        raise OutputError(
            f"{target} exists and is not a folder; remove it or choose another output"
        )


def check_out_folder(folder: PathLike) -> None:
    """Refuse an output folder (made with its parents where missing) that could not be
    written: an existing file, or below a file, or in a folder that cannot be written in.

    Raises:
        OutputError: naming the folder and why.
    """
    folder = Path(folder)
    if folder.exists():
        if not folder.is_dir():
            raise OutputError(f"{folder} is a file, not a folder; choose another output folder")
        why = _unwritable_folder(folder)
    else:
        # The nearest folder that is there is where the missing ones will be made.
        above = next((a for a in folder.parents if a.exists()), Path("."))
        why = (
            f"{above} is a file, not a folder" if not above.is_dir() else _unwritable_folder(above)
        )
    if why is not None:
        raise OutputError(f"{folder}: {why}")


def check_distinct(inputs: NamedPaths, outputs: NamedPaths) -> None:
    """Refuse outputs that would overwrite an input or each other; call it before any work.

    Args:
        inputs: what the command reads, keyed by how the user named it (``"BAG"``,
            ``"--policy"``): a mapping, or (label, path) pairs where a label repeats; None
            paths are skipped.
        outputs: what it will write, named the same way (``"-o"``, ``"--json"``).

    Raises:
        InputError: an input that is a FIFO, a device or a socket (``check_inputs``).
        OutputError: an output that is an input (the same path, a link to it, a hard link of
            it), lies inside an input folder (a ROS 2 bag), or is another output.
    """
    ins, outs = _named(inputs), _named(outputs)
    check_inputs(ins)
    for label, out in outs:
        for in_label, inp in ins:
            if same_file(out, inp):
                raise OutputError(
                    f"{label} {out} is the input {in_label} {inp}: writing it would destroy "
                    "the input; choose another output path"
                )
            if _inside(out, inp):
                raise OutputError(
                    f"{label} {out} lies inside the input {in_label} folder {inp}; choose an "
                    "output path outside it"
                )
    for i, (label, out) in enumerate(outs):
        for other_label, other in outs[i + 1 :]:
            if same_file(out, other):
                raise OutputError(
                    f"{label} {out} and {other_label} {other} are the same file; give each "
                    "output its own path"
                )


class PendingOutput:
    """An output being written: write ``tmp``, then ``commit()`` it over ``target`` or
    ``discard()`` it. ``tmp`` does not exist yet (writers such as rosbags' refuse existing
    targets); it lies in a hidden ``.NAME.*.part`` folder beside ``target``, which both remove.

    Args:
        target: the file (or, with ``directory``, the folder) to write.
        directory: the writer makes a folder (a ROS 2 bag).

    Raises:
        OutputError: what ``check_writable`` refuses, or the hidden folder cannot be made.
    """

    def __init__(self, target: PathLike, *, directory: bool = False) -> None:
        self.target = Path(target)
        check_writable(self.target)
        if directory and self.target.exists():
            raise OutputError(
                f"{self.target} exists and is not a folder; remove it or choose another output"
            )
        self._holder = _holder(self.target)
        self.tmp = self._holder / self.target.name

    def commit(self) -> Path:
        """Rename ``tmp`` over ``target``; returns ``target``.

        Raises:
            OutputError: nothing was written to ``tmp``.
        """
        try:
            if not self.tmp.exists():
                raise OutputError(f"{self.target}: nothing was written")
            os.replace(self.tmp, self.target)
        finally:
            self.discard()
        return self.target

    def discard(self) -> None:
        """Remove ``tmp`` and its folder (again: harmless)."""
        shutil.rmtree(self._holder, ignore_errors=True)


def _holder(target: Path) -> Path:
    """A new hidden ``.NAME.*.part`` folder beside ``target``."""
    parent = _folder_of(target)
    try:
        return Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".part", dir=parent))
    except OSError as err:
        raise OutputError(f"{target}: cannot write in {parent} ({err.strerror})") from err


_INTERRUPTS = (signal.SIGINT, signal.SIGTERM)
_MASKS = hasattr(signal, "pthread_sigmask")  # not on Windows


@contextlib.contextmanager
def interrupts_held() -> Iterator[None]:
    """SIGINT and SIGTERM held back inside, and raised again, in order, on the way out: for
    what must not stop half-way (starting a worker process, renaming a set of outputs).

    Two holds, for two reasons. A new process inherits this thread's signal mask, so it
    begins with both blocked, and a Ctrl-C to the process group while it starts and imports
    cannot end it with a traceback (``rmfcli.filtering``'s worker unblocks them). And a mask is
    per thread: a signal sent to the process is taken by any thread that leaves it unblocked
    (Open3D's, rerun's) while Python runs its handler in the main thread regardless, so the
    handlers themselves are swapped for a recorder here."""
    held: list[int] = []
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for interrupt in _INTERRUPTS:
            previous[interrupt] = signal.signal(interrupt, lambda got, _frame: held.append(got))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _INTERRUPTS) if _MASKS else None
    try:
        yield
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for number, handler in previous.items():
            if handler is not None:  # None: a handler not set from Python, left as it is now
                signal.signal(number, handler)
        for got in dict.fromkeys(held):
            signal.raise_signal(got)


@contextlib.contextmanager
def output_set(targets: Iterable[PathLike]) -> Iterator[list[Path]]:
    """Yield a fresh path for each of ``targets`` (in that order); on success every target is
    replaced by its new file, else none is and the new files go.

    The new paths keep the targets' names, and targets in one folder get new paths in one
    folder, so a file may name its neighbours as the targets do (a world file its mesh). The
    renames happen with SIGINT and SIGTERM held back (``interrupts_held``); a rename that fails
    puts back the files already replaced.

    Raises:
        OutputError: what ``check_writable`` refuses for any target, or two targets that are
            one file.
    """
    paths = [Path(t) for t in targets]
    check_distinct({}, [("output", p) for p in paths])
    for p in paths:
        check_writable(p)
    holders: dict[Path, Path] = {}
    try:
        news = []
        for p in paths:
            key = _resolved(_folder_of(p))
            if key not in holders:
                holders[key] = _holder(p)
            news.append(holders[key] / p.name)
        yield news
        with interrupts_held():
            _replace_all(list(zip(news, paths, strict=True)), holders)
    finally:
        for holder in holders.values():
            shutil.rmtree(holder, ignore_errors=True)


def _replace_all(pairs: list[tuple[Path, Path]], holders: dict[Path, Path]) -> None:
    """Rename each new file over its target; on a failure, undo the renames done so far."""
    for new, _ in pairs:
        if not new.exists():
            raise OutputError(f"{new.name}: nothing was written")
    done: list[tuple[Path, Path | None]] = []  # (target, the old file moved aside, or None)
    try:
        for new, target in pairs:
            old: Path | None = None
            if target.exists() or target.is_symlink():
                old = holders[_resolved(_folder_of(target))] / f".old.{len(done)}.{target.name}"
                os.replace(target, old)
            done.append((target, old))
            os.replace(new, target)
    except BaseException:
        for target, old in reversed(done):
            if old is not None:
                os.replace(old, target)
            else:
                target.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_path(target: PathLike, *, directory: bool = False) -> Iterator[Path]:
    """Yield a fresh path next to ``target``; on success it replaces ``target``, else it goes.

    See ``PendingOutput`` (its ``tmp`` is the yielded path) for what is refused.
    """
    pending = PendingOutput(target, directory=directory)
    try:
        yield pending.tmp
        pending.commit()
    finally:
        pending.discard()


@contextlib.contextmanager
def swapped_folder(target: PathLike) -> Iterator[Path]:
    """Yield a fresh, empty folder; on success ``target`` becomes that folder, whole, in one
    rename; on failure it goes and ``target`` still names the folder it named before.

    ``target`` is a symbolic link to a hidden sibling ``.NAME.*.d`` (relative, so the parent
    can move): the new folder is written completely, a new link is renamed over ``target``
    (atomic), and the folder it named before goes, as do the leftovers of writes cut short
    (a SIGKILL mid-write). A ``target`` that is a real folder (from before this scheme) is
    moved aside once, just before the first swap.

    Raises:
        OutputError: what ``check_writable`` refuses (``target`` a file, say).
    """
    target = Path(target)
    parent = _folder_of(target)
    check_writable(target, folder=True)
    new = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".d", dir=parent))
    try:
        yield new
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
    link = new.with_name(new.name + ".link")
    try:
        os.symlink(new.name, link)
        if target.is_dir() and not target.is_symlink():
            os.rename(
                target, Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".d", dir=parent))
            )
        os.replace(link, target)
    finally:
        link.unlink(missing_ok=True)
    for old in parent.glob(f".{glob.escape(target.name)}.*.d"):
        if old.name != new.name:
            shutil.rmtree(old, ignore_errors=True)


def write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path: PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    write_text(path, json.dumps(data, indent=2) + "\n")


def finite(data: Any) -> Any:
    """``data`` with every infinity or NaN float, at any depth, as None (JSON has neither)."""
    if isinstance(data, float) and not math.isfinite(data):
        return None
    if isinstance(data, dict):
        return {k: finite(v) for k, v in data.items()}
    if isinstance(data, list):
        return [finite(v) for v in data]
    return data


__all__ = [
    "InputError",
    "OutputError",
    "PendingOutput",
    "atomic_path",
    "check_distinct",
    "check_inputs",
    "check_out_folder",
    "check_writable",
    "finite",
    "interrupts_held",
    "output_set",
    "same_file",
    "special_kind",
    "swapped_folder",
    "write_bytes",
    "write_json",
    "write_text",
]
