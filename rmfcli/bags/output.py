"""Outputs never half-written: a temporary sibling, renamed when complete."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rmfcli.errors import BagError


@contextlib.contextmanager
def atomic_path(target: Path, *, directory: bool = False) -> Iterator[Path]:
    """Yield a fresh path next to ``target``; on success it replaces ``target``, else it goes.

    The yielded path does not exist yet (writers such as rosbags' refuse existing targets).
    A ``target`` folder that exists is refused rather than deleted.
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise BagError(f"{target}: folder {parent} does not exist")
    if target.is_dir():
        raise BagError(f"{target} is an existing folder; remove it or choose another output")
    if directory and target.exists():
        raise BagError(f"{target} exists and is not a folder; remove it or choose another output")
    holder = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".part", dir=parent))
    tmp = holder / target.name
    try:
        yield tmp
        if not tmp.exists():
            raise BagError(f"{target}: nothing was written")
        os.replace(tmp, target)
    finally:
        shutil.rmtree(holder, ignore_errors=True)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text)


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    write_text(path, json.dumps(data, indent=2) + "\n")
