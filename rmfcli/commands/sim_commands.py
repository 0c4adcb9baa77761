"""Commands of the simulator: ``demo``, ``bench``."""

from __future__ import annotations

from rmfcli.cli import cli, user_errors  # noqa: F401
