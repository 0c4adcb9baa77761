"""CLI commands, one module per command group; each registers itself on the group in
``rmfcli.commands.base`` (``rmfcli.cli`` imports this package for that)."""

from rmfcli.commands import (
    data_commands,  # noqa: F401
    fly_commands,  # noqa: F401
    map_commands,  # noqa: F401
    sim_commands,  # noqa: F401
    train_commands,  # noqa: F401
    world_commands,  # noqa: F401
)
