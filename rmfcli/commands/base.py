"""What every command is built on: the ``rmfcli`` click group they register on, and the
helpers they share — ``user_errors`` (the only place that turns the library's ``RmfError``,
Ctrl-C and SIGTERM into one line on stderr and an exit code), ``fail``, ``output_file``.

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
    """Print one line on stderr and exit with ``code``."""
    click.echo(f"rmfcli: error: {message}", err=True)
    sys.exit(code)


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
        from rmfcli.errors import RmfError

        try:
            return func(*args, **kwargs)
        except RmfError as err:
            fail(str(err).splitlines()[0] if str(err) else type(err).__name__)
        except FileNotFoundError as err:
            fail(f"{err.filename or err}: no such file or directory")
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
    suffix (when ``suffixes`` are given), that the folder it goes into exists and that it is
    not an existing folder — so that a long run never ends by failing to write its result.

    That no output overwrites an input or another output is checked by the command itself,
    once every path is known (``rmfcli.outputs.check_distinct``).
    """

    def check(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
        if value is None:
            return None
        path = Path(value)
        if suffixes and path.suffix not in suffixes:
            raise click.BadParameter(f"{path} must end in {' or '.join(suffixes)}")
        if not (path.parent if str(path.parent) else Path(".")).is_dir():
            raise click.BadParameter(f"{path}: folder {path.parent} does not exist")
        if path.is_dir():
            raise click.BadParameter(
                f"{path} is an existing folder; remove it or choose another output"
            )
        return value

    return check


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
    "output_file",
    "user_errors",
]
