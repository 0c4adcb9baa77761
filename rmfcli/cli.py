"""The ``rmfcli`` command line: the console entry point ``main``.

Each command parses and validates its options, then calls one library function. Heavy imports
(torch, pybullet, open3d, rerun) happen inside the commands so that ``rmfcli --help`` is
instant. The click group, ``user_errors`` (the only place that turns ``RmfError`` into a
one-line message and an exit code) and the commands' other helpers live in
``rmfcli.commands.base``, which the command modules import; this module imports the commands,
so that they register on the group, and re-exports the helpers under their old names.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Any

from rmfcli import commands as _commands  # noqa: F401  (each command registers itself on ``cli``)
from rmfcli.commands.base import (
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    EXIT_USAGE,
    OneLineErrors,
    Terminated,
    cli,
    fail,
    output_file,
    user_errors,
)

# Interrupts raised by the handlers below so far: a signal sent again (``_redeliver_interrupts``) is not
# sent if another was raised meanwhile, so that one Ctrl-C is never two.
_raised = 0
_redelivering = False  # a redelivery is on its way


def _on_sigint(signum: int, frame: object) -> None:
    global _raised
    _raised += 1
    raise KeyboardInterrupt


def _on_sigterm(signum: int, frame: object) -> None:
    global _raised
    _raised += 1
    # One is enough: a second SIGTERM during the clean-up would cut the clean-up short, so
    # it is ignored (SIGKILL still stops the process at once).
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated


def _redeliver_interrupts(unraisable: Any) -> None:
    """``sys.unraisablehook``: an interrupt raised where Python cannot propagate it (a
    ``__del__``, a weakref callback such as the one ``importlib`` runs at the end of every
    import) would be printed as "Exception ignored" and lost, and the command would go on.
    The signal is sent again instead, a moment later from another thread, so that its handler
    runs back in the program rather than here (where it would be lost the same way) — unless
    an interrupt reached the program meanwhile, or it is already exiting."""
    if isinstance(unraisable.exc_value, Terminated):
        signal.signal(signal.SIGTERM, _on_sigterm)  # it ignores a second one; here, the main thread
        again = signal.SIGTERM
    elif isinstance(unraisable.exc_value, KeyboardInterrupt):
        again = signal.SIGINT
    else:
        sys.__unraisablehook__(unraisable)
        return
    global _redelivering
    if _redelivering:  # one lost interrupt reported twice is still one interrupt
        return
    _redelivering = True
    seen = _raised

    def redeliver() -> None:
        global _redelivering
        _redelivering = False
        if _raised == seen and not sys.is_finalizing():
            os.kill(os.getpid(), again)

    timer = threading.Timer(0.01, redeliver)
    timer.daemon = True  # never holds up an exit
    timer.start()


def main() -> None:
    """Console entry point. SIGTERM (a ``kill``, a job scheduler, ``timeout``) is handled as
    Ctrl-C is: the command stops, removes what it had half written and exits with 143."""
    signal.signal(signal.SIGINT, _on_sigint)
    signal.signal(signal.SIGTERM, _on_sigterm)
    sys.unraisablehook = _redeliver_interrupts
    cli(prog_name="rmfcli")


__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_TERMINATED",
    "EXIT_USAGE",
    "OneLineErrors",
    "Terminated",
    "cli",
    "fail",
    "main",
    "output_file",
    "user_errors",
]

if __name__ == "__main__":
    main()
