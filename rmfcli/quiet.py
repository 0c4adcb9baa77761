"""Native libraries' own prints kept off the user's terminal.

Open3D's readers write straight to the process's file descriptors, past Python's
``sys.stdout``: ``RPly: Wrong magic number`` on stderr and an ANSI-coloured ``[Open3D
WARNING] Read PLY failed`` on stdout for a file that is not what its suffix says. What such a
file means is rmfcli's to say, in one line (a ``RmfError``); ``native_output_silenced`` wraps
the native call so that its chatter goes nowhere.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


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


__all__ = ["native_output_silenced"]
