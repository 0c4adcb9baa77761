"""Write docs/cli.md from the commands' own help, so the reference cannot drift from the code.

.venv/bin/python scripts/make_cli_doc.py
"""

from __future__ import annotations

from pathlib import Path

import click

from rmfcli.cli import cli
from rmfcli.commands.options import limits_markdown

INTRO = """# Command-line reference

Generated from the commands' own `--help` by `scripts/make_cli_doc.py`; regenerate it after
changing an option. Every command exits 0 on success and 2 with one line on stderr
(`rmfcli: error: …`) for bad input: a missing file, a bad option value, a corrupt bag, an
unknown world, topic or profile, a policy trained on other features, an output that would
overwrite an input or another output. Outputs are written to a temporary file and renamed, so a
failed or stopped command (Ctrl-C: exit 130; SIGTERM: exit 143) never leaves half a file behind.

## Limits of the numeric options

Every number an option takes is checked before any work (`rmfcli/commands/options.py`): NaN and
±inf are refused everywhere, and each has a range outside which it has no physical sense — a
value outside it is one line and exit code 2. Each option's `--help` below shows its range too.
Waypoint files (`replay --waypoints`) hold at most 10,000 waypoints, each within 1,000 m of the
first recorded pose on every axis; world files have their own limits (docs/worlds.md).

"""


def walk(command: click.Command, path: list[str]) -> list[tuple[str, str]]:
    ctx = click.Context(command, info_name=" ".join(path))
    out = [(" ".join(path), command.get_help(ctx))]
    if isinstance(command, click.Group):
        for name in sorted(command.list_commands(ctx)):
            sub = command.get_command(ctx, name)
            if sub is not None and not sub.hidden:
                out += walk(sub, [*path, name])
    return out


def main() -> None:
    parts = [INTRO + limits_markdown() + "\n"]
    for name, text in walk(cli, ["rmfcli"]):
        parts += [f"## `{name}`", "", "```text", text.rstrip(), "```", ""]
    Path("docs/cli.md").write_text("\n".join(parts))
    print("wrote docs/cli.md")


if __name__ == "__main__":
    main()
