"""Every file rmfcli writes: never over one of its inputs, never half-written.

* ``check_distinct`` — before any work, each output path is compared with every input and
  with the other outputs (resolved paths, so ``./a.bag`` and ``a.bag`` or a symbolic link are
  one file; ``os.path.samefile`` where both exist, so hard links are too). A clash is an
  ``OutputError``: the command refuses to start rather than overwrite a recording or a policy.
* ``atomic_path`` — a temporary sibling, renamed over the target when complete and removed
  otherwise (an exception, Ctrl-C or SIGTERM — ``rmfcli.cli`` turns SIGTERM into
  ``KeyboardInterrupt``). ``write_text`` / ``write_json`` / ``write_bytes`` are built on it;
  ``PendingOutput`` is the same for a writer that stays open (a recording of a whole flight).
* ``swapped_folder`` — a folder of several files that must change together (a training
  checkpoint: model, replay buffer, state), written whole beside the target and swapped in with
  one rename, so that a kill at any moment leaves the previous folder or the new one, never a
  mix.

Every error here is an ``OutputError``; ``rmfcli.cli`` turns it into one line and exit code 2.
"""

from __future__ import annotations

import contextlib
import glob
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from rmfcli.errors import OutputError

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


def check_distinct(inputs: NamedPaths, outputs: NamedPaths) -> None:
    """Refuse outputs that would overwrite an input or each other; call it before any work.

    Args:
        inputs: what the command reads, keyed by how the user named it (``"BAG"``,
            ``"--policy"``): a mapping, or (label, path) pairs where a label repeats; None
            paths are skipped.
        outputs: what it will write, named the same way (``"-o"``, ``"--json"``).

    Raises:
        OutputError: an output that is an input (the same path, a link to it, a hard link of
            it), lies inside an input folder (a ROS 2 bag), or is another output.
    """
    ins, outs = _named(inputs), _named(outputs)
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
        OutputError: the folder of ``target`` does not exist or cannot be written in,
            ``target`` is an existing folder (or, with ``directory``, an existing file).
    """

    def __init__(self, target: PathLike, *, directory: bool = False) -> None:
        self.target = Path(target)
        parent = self.target.parent if str(self.target.parent) else Path(".")
        if not parent.is_dir():
            raise OutputError(f"{self.target}: folder {parent} does not exist")
        if self.target.is_dir():
            raise OutputError(
                f"{self.target} is an existing folder; remove it or choose another output"
            )
        if directory and self.target.exists():
            raise OutputError(
                f"{self.target} exists and is not a folder; remove it or choose another output"
            )
        try:
            self._holder = Path(
                tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".part", dir=parent)
            )
        except OSError as err:
            raise OutputError(f"{self.target}: cannot write in {parent} ({err.strerror})") from err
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
        OutputError: the folder of ``target`` does not exist, or ``target`` is a file.
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{target}: folder {parent} does not exist")
    if target.exists() and not target.is_dir():
        raise OutputError(
            f"{target} exists and is not a folder; remove it or choose another output"
        )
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
    "OutputError",
    "PendingOutput",
    "atomic_path",
    "check_distinct",
    "finite",
    "same_file",
    "swapped_folder",
    "write_bytes",
    "write_json",
    "write_text",
]
