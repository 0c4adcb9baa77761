"""Writing a bag of the same format as an open one, some messages replaced, the rest copied."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any, Protocol

from rmfcli.bags.reader import Bag
from rmfcli.bags.records import RawMessage
from rmfcli.errors import BagError

# The output file suffix each format must have (a ROS 2 folder has none).
SUFFIXES = {"ros1-bag": ".bag", "ros1-mcap": ".mcap", "ros2-mcap": ".mcap", "ros2-sqlite3": ".db3"}


class Copier(Protocol):
    def write(self, raw: RawMessage, data: bytes | memoryview) -> None: ...
    def close(self) -> None: ...


def check_output_name(bag: Bag, out: Path) -> None:
    """Refuse an output name whose suffix says another format than the input's."""
    if out.suffix == ".npz":
        return
    if bag.path.is_dir():
        if out.suffix in (".bag", ".mcap", ".db3"):
            raise BagError(
                f"-o {out}: the input is a ROS 2 bag folder, so the output is a folder too; "
                "give a name without a suffix, or .npz"
            )
        return
    want = SUFFIXES[bag.format]
    if out.suffix != want:
        raise BagError(
            f"-o {out}: the output has the input's format ({bag.format}); name it *{want} or *.npz"
        )


class BagCopy:
    """A new bag like ``bag`` at ``path`` (which must not exist); ``write`` each message."""

    def __init__(self, bag: Bag, path: Path) -> None:
        self._bag = bag
        self._path = path
        self._tmpdir: Path | None = None
        backend: Any = bag.backend
        fmt = bag.format
        if bag.path.is_dir():
            from rmfcli.bags._rosbags import Ros2Copier

            self._copier: Copier = Ros2Copier(path, backend)
        elif fmt == "ros1-bag":
            from rmfcli.bags._rosbags import Ros1BagCopier

            self._copier = Ros1BagCopier(path, backend)
        elif fmt.endswith("-mcap"):
            from rmfcli.bags._mcap import McapCopier

            self._copier = McapCopier(path, backend)
        elif fmt == "ros2-sqlite3":
            from rmfcli.bags._rosbags import Ros2Copier

            # rosbags writes folders: write one beside, keep only its .db3.
            self._tmpdir = path.with_name(path.name + ".dir")
            self._copier = Ros2Copier(self._tmpdir, backend)
        else:  # pragma: no cover - every detected format is handled above
            raise BagError(f"cannot write {fmt}")

    def write(self, raw: RawMessage, data: bytes | memoryview | None = None) -> None:
        self._copier.write(raw, raw.data if data is None else data)

    def close(self) -> None:
        self._copier.close()
        if self._tmpdir is not None:
            db3 = next(self._tmpdir.glob("*.db3"))
            shutil.move(str(db3), str(self._path))
            shutil.rmtree(self._tmpdir, ignore_errors=True)
