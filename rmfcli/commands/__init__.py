"""CLI commands, one module per command group; each registers itself on ``rmfcli.cli.cli``."""

from rmfcli.commands import sim_commands  # noqa: F401
from rmfcli.commands import train_commands  # noqa: F401
from rmfcli.commands import data_commands  # noqa: F401
from rmfcli.commands import world_commands  # noqa: F401
