"""Native libraries' own prints kept off the user's terminal.

Open3D's readers write straight to the process's file descriptors, past Python's
``sys.stdout``: ``RPly: Wrong magic number`` on stderr and an ANSI-coloured ``[Open3D
WARNING] Read PLY failed`` on stdout for a file that is not what its suffix says. What such a
file means is rmfcli's to say, in one line (a ``RmfError``); ``native_output_silenced`` wraps
the native call so that its chatter goes nowhere.

PyBullet's extension prints ``pybullet build time: …`` on stderr when it is imported, in every
process that imports it — the command's and each worker of ``evaluate --workers`` or ``train
--seeds`` — so that a SIGTERM or an error was several lines. ``quiet_import`` imports such a
module with the descriptors silenced; a failed import still raises its ``ImportError`` (a Python
exception, raised after the descriptors are back), and nothing after the import is silenced.

It also imports the module whole: SIGINT and SIGTERM are held back until the import is done
and raised then (``rmfcli.outputs.interrupts_held``). Open3D's pybind11 module, stopped half-way
through its initialisation, leaves the tensors it had made allocated for good; at exit Open3D's
memory statistic finds them and calls ``exit(1)`` from a C++ destructor — after Python had
chosen 143 — so a SIGTERM during ``import open3d`` (a second or so, early in most commands) was
exit code 1. Every ``import open3d`` comes after a ``quiet_import("open3d")``.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from collections.abc import Iterator
from types import ModuleType


@contextlib.contextmanager
def native_output_silenced() -> Iterator[None]:
    """File descriptors 1 and 2 point at the null device inside (for a native call that
    prints); Python's own ``sys.stdout`` / ``sys.stderr`` are flushed first, so nothing of
    theirs is lost. Where the descriptors cannot be swapped (no fd 1 or 2), it does nothing."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def quiet_import(name: str) -> ModuleType:
    """``importlib.import_module(name)``, the first import in a process whole (SIGINT and
    SIGTERM held back until it is done) and under ``native_output_silenced`` (module
    docstring: pybullet's banner, Open3D's half-initialised module)."""
    module = sys.modules.get(name)
    if module is not None:
        return module
    from rmfcli.outputs import interrupts_held

    with interrupts_held(), native_output_silenced():
        return importlib.import_module(name)


__all__ = ["native_output_silenced", "quiet_import"]
