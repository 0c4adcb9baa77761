"""The exception hierarchy of rmfcli.

Library code raises these; only ``rmfcli.cli`` turns them into one-line messages and exit codes.
Every message names the problem and what to do about it.
"""

from __future__ import annotations


class RmfError(Exception):
    """Base of every error a user can act on (bad input, bad option, missing file)."""


class ConfigError(RmfError, ValueError):
    """An option or configuration value is invalid."""


class WorldError(RmfError, ValueError):
    """A world file or world name is invalid."""


class BagError(RmfError):
    """A recorded flight cannot be read, or lacks what was asked for."""


class PolicyError(RmfError):
    """A policy file cannot be loaded or does not fit the task."""


class OutputError(RmfError):
    """An output cannot be written, or would overwrite an input or another output."""


class InputError(RmfError):
    """An input cannot be read as given: a FIFO, a device or a socket where a file belongs."""
