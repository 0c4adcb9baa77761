"""What every command is built on: the ``rmfcli`` click group they register on, and the
helpers they share — ``user_errors`` (the only place that turns the library's ``RmfError``,
Ctrl-C and SIGTERM into one line on stderr and an exit code), ``fail``, ``warn``,
``output_file``, ``output_folder``.

The dependency runs one way: the command modules import this, and ``rmfcli.cli`` (the entry
point) imports the command modules so that they register; nothing here imports a command.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from rmfcli import __version__

F = TypeVar("F", bound=Callable[..., Any])

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that it unwinds as on Ctrl-C: every
    ``finally`` runs and no ``.part`` output is left (``rmfcli.outputs.atomic_path``)."""


def fail(message: str, code: int = EXIT_USAGE) -> None:
    """Print one line on stderr and exit with ``code``; the warnings held back (``warn``) go
    unprinted: the error is the line."""
    _held_warnings.clear()
    click.echo(f"rmfcli: error: {message}", err=True)
    sys.exit(code)


# Warnings of the running command, held back until it has done its work (``warn``).
_held_warnings: list[str] = []


def warn(message: str) -> None:
    """A warning for the user, printed as one ``rmfcli: warning:`` line on stderr — held back
    until the command's work is done (``flush_warnings``, or the end of the command), so that
    a warning never comes before the error it leads to: a command that fails prints its error
    alone."""
    _held_warnings.append(message)


def flush_warnings() -> None:
    """Print the warnings held back so far (the command's work is done: what it prints next is
    its result)."""
    while _held_warnings:
        click.echo(f"rmfcli: warning: {_held_warnings.pop(0)}", err=True)


def _interruption(err: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM behind ``err``, if one is in its chain: an extension module hit
    by it while it initialises re-raises it as its own error (pybind11's ``ImportError:
    initialization failed``, with the interrupt as its cause)."""
    seen: set[int] = set()
    cause: BaseException | None = err
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return None


def user_errors(func: F) -> F:
    """Turn the library's ``RmfError`` (and a missing file) into one line and exit code 2;
    Ctrl-C and SIGTERM into one line and 130 / 143, also where an extension module turned
    them into an error of its own."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        import warnings

        from rmfcli.errors import RmfError

        _held_warnings.clear()
        try:
            with warnings.catch_warnings():
                # numpy's own RuntimeWarnings (an empty slice's mean, a 0/0) are several
                # lines each, about a line of rmfcli's code; what they mean for the user is
                # rmfcli's to say, in one line.
                warnings.simplefilter("ignore", RuntimeWarning)
                result = func(*args, **kwargs)
            flush_warnings()
            return result
        except RmfError as err:
            fail(str(err).splitlines()[0] if str(err) else type(err).__name__)
        except FileNotFoundError as err:
            fail(f"{err.filename or err}: no such file or directory")
        except PermissionError as err:  # an output checked before the work, then made read-only
            fail(f"{err.filename or err}: permission denied")
        except Terminated:
            fail("terminated (SIGTERM)", code=EXIT_TERMINATED)
        except KeyboardInterrupt:
            fail("interrupted", code=EXIT_INTERRUPTED)
        except Exception as err:
            interrupt = _interruption(err)
            if interrupt is None:
                raise
            if isinstance(interrupt, Terminated):
                fail("terminated (SIGTERM)", code=EXIT_TERMINATED)
            fail("interrupted", code=EXIT_INTERRUPTED)

    return wrapper  # type: ignore[return-value]


class OneLineErrors(click.Group):
    """A click group whose usage errors (a bad option value, a missing argument) are one line
    on stderr and exit code 2, like every other error of rmfcli."""

    def main(self, *args: Any, **kwargs: Any) -> Any:
        kwargs["standalone_mode"] = False
        try:
            return super().main(*args, **kwargs)
        except click.exceptions.Exit as err:
            sys.exit(err.exit_code)
        except click.UsageError as err:
            hint = f" (see `{err.ctx.command_path} --help`)" if err.ctx is not None else ""
            fail(err.format_message().replace("\n", " ") + hint)
        except click.ClickException as err:
            fail(err.format_message(), code=err.exit_code)
        except click.Abort as err:
            # click turns a KeyboardInterrupt outside a command's body into Abort.
            if isinstance(_interruption(err), Terminated):
                fail("terminated (SIGTERM)", code=EXIT_TERMINATED)
            fail("aborted", code=1)


def output_file(*suffixes: str) -> Callable[[click.Context, click.Parameter, Any], Any]:
    """A click callback for an output file option: checked before any work is done — the
    suffix (when ``suffixes`` are given), that the folder it goes into exists and can be
    written in and that it is not an existing folder (``rmfcli.outputs.check_writable``) — so
    that a long run never ends by failing to write its result.

    That no output overwrites an input or another output is checked by the command itself,
    once every path is known (``rmfcli.outputs.check_distinct``).
    """

    def check(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
        if value is None:
            return None
        from rmfcli.outputs import OutputError, check_writable

        path = Path(value)
        if suffixes and path.suffix not in suffixes:
            raise click.BadParameter(f"{path} must end in {' or '.join(suffixes)}")
        try:
            check_writable(path)
        except OutputError as err:
            raise click.BadParameter(str(err)) from None
        return value

    return check


def output_folder(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """A click callback for an output folder option (made, with its parents, where missing):
    checked before any work — not a file, not below one, in a folder that can be written in
    (``rmfcli.outputs.check_out_folder``)."""
    if value is None:
        return None
    from rmfcli.outputs import OutputError, check_out_folder

    try:
        check_out_folder(Path(value))
    except OutputError as err:
        raise click.BadParameter(str(err)) from None
    return value


@click.group(cls=OneLineErrors, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rmfcli")
def cli() -> None:
    """Train, evaluate and test a LiDAR-based collision-avoidance policy for the RMF quadcopter."""


__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_TERMINATED",
    "EXIT_USAGE",
    "OneLineErrors",
    "Terminated",
    "cli",
    "fail",
    "flush_warnings",
    "output_file",
    "output_folder",
    "user_errors",
    "warn",
]
