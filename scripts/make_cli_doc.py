"""Write docs/cli.md from the commands' own help, so the reference cannot drift from the code.

.venv/bin/python scripts/make_cli_doc.py
"""

from __future__ import annotations

from pathlib import Path

import click

from rmfcli.cli import cli
from rmfcli.commands.options import limits_markdown
from rmfcli.limits import config_limits_markdown

INTRO = """# Command-line reference

Generated from the commands' own `--help` by `scripts/make_cli_doc.py`; regenerate it after
changing an option. Every command exits 0 on success and 2 with one line on stderr
(`rmfcli: error: …`) for bad input: a missing file, a bad option value, a corrupt bag, an
unknown world, topic or profile, a policy trained on other features, an output that would
overwrite an input or another output. Outputs are written to a temporary file and renamed, so a
failed or stopped command (Ctrl-C: exit 130; SIGTERM: exit 143) never leaves half a file behind.

## Bad input

What every command checks before any work (`rmfcli/outputs.py`, `rmfcli/commands/base.py`):

- **Every input is an input.** No output may be, or lie inside, a file the command reads: BAG,
  `--meta` (or, without it, the metadata JSON an Ouster capture finds beside it),
  `--poses-file`, `--waypoints`, `--policy` / `--init`, `--world` / `--map` and the mesh files
  a world file names; nor may two outputs be one file — derived names included (`features`'
  `OUT.csv.json`, `map`'s `OUT.ply` and `OUT.points.ply`, a world's mesh beside its YAML,
  `train --out`'s `policy.pt`).
- **An unwritable output is one line.** Every output option (`-o`, `--out`, `--plot`,
  `--json`, `--record`, `--write-poses`, `--markdown`) is refused at once when its folder is
  missing, is a file or cannot be written in, or when it names an existing folder (an output
  folder such as `train --out` or `evaluate --plot` may not be, or lie below, a file).
- **Outputs as one set.** Files that belong together — a world file, its mesh and the `--plot`
  of `worlds generate`; `map`'s three files; `features`' CSV and its sidecar — are written
  beside their targets and renamed together, with Ctrl-C and SIGTERM held back for the
  moment it takes: a failure or a stop leaves all the old files or all the new, never a new
  mesh beside an old world file.
- **No special files.** A FIFO, a device or a socket given as an input is refused at once
  (reading one would block, or never end).
- **One line means one line.** Warnings (`rmfcli: warning: …`) are printed once the work is
  done, and not at all when the command ends in an error: the error is the line. numpy's own
  `RuntimeWarning`s and Open3D's prints (`RPly: …`, `[Open3D WARNING]`) are kept off the
  terminal.
- **Shipped policies by name.** `--policy NAME` takes a file, or one of the shipped policies
  (`rmfcli/policies/__init__.py`'s `SHIPPED`, listed in every `--help`); a folder of that name
  in the current folder does not hide the shipped policy (`./NAME` names the folder).
- **Nothing to fly is no success.** `evaluate` refuses a world whose every waypoint lies within
  the goal radius of its spawn (the map of a static recording) rather than report it flown.
- **Signals under Ray.** With `--ray` (`evaluate`, `train --seeds`/`--set`) SIGTERM is exit 143
  and one line, as without it, whether it reaches rmfcli alone or its whole process group
  (`timeout`, a job scheduler): Ray's own handlers (its `sys.exit`, its C++ core's stack dump)
  are kept off rmfcli's signals and terminal, the local cluster's daemons let the group's
  SIGTERM pass and are stopped by rmfcli, and nothing Ray started here is left running. A
  stopped sweep leaves only the runs that can resume (`train --resume OUT/RUN`).
- **Data that is not what it claims.** A poses file's rotations must be rotations, an Ouster
  metadata's geometry a sensor's, and scans with no valid point are counted and warned about
  by `inspect`, `filter`, `features` and `replay` alike (docs/data.md, "What is checked").

## Limits of the numeric options

Every number an option takes is checked before any work (`rmfcli/commands/options.py`): NaN and
±inf are refused everywhere, and each has a range outside which it has no physical sense — a
value outside it is one line and exit code 2. Each option's `--help` below shows its range too.
Waypoint files (`replay --waypoints`) hold at most 10,000 waypoints, each within 1,000 m of the
first recorded pose on every axis; world files have their own limits (docs/worlds.md).

"""

CONFIG_LIMITS = """
### Limits of the training configuration

The training configuration has the same limits wherever a number enters it — an option, a
`train --set KEY=V1,V2` value, or the `config.yaml` of a run that `train --resume` reads
again (`rmfcli/limits.py`, where each is written once; the options above that set the same
field take their range from there). A value outside them is one line and exit code 2 before
any run starts; so is an unknown key, in the config's free-form mappings (`lidar_noise`,
`features`, `confined.randomisation`) too, whose values their own settings check.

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
    parts = [INTRO + limits_markdown() + "\n" + CONFIG_LIMITS + config_limits_markdown() + "\n"]
    for name, text in walk(cli, ["rmfcli"]):
        parts += [f"## `{name}`", "", "```text", text.rstrip(), "```", ""]
    Path("docs/cli.md").write_text("\n".join(parts))
    print("wrote docs/cli.md")


if __name__ == "__main__":
    main()
