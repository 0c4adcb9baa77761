"""Write docs/cli.md from the commands' own help, so the reference cannot drift from the code.

.venv/bin/python scripts/make_cli_doc.py
"""

from __future__ import annotations

from pathlib import Path

import click

from rmfcli.cli import cli

INTRO = """# Command-line reference

Generated from the commands' own `--help` by `scripts/make_cli_doc.py`; regenerate it after
changing an option. Every command exits 0 on success and 2 with one line on stderr
(`rmfcli: error: …`) for bad input: a missing file, a bad option value, a corrupt bag, an
unknown world, topic or profile, a policy trained on other features, an output that would
overwrite an input or another output. Outputs are written to a temporary file and renamed, so a
failed or stopped command (Ctrl-C: exit 130; SIGTERM: exit 143) never leaves half a file behind.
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
    parts = [INTRO]
    for name, text in walk(cli, ["rmfcli"]):
        parts += [f"## `{name}`", "", "```text", text.rstrip(), "```", ""]
    Path("docs/cli.md").write_text("\n".join(parts))
    print("wrote docs/cli.md")


if __name__ == "__main__":
    main()
