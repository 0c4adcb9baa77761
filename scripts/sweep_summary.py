"""Summarise run folders as a sweep: sweep.json, sweep.md and curves.png over their seeds.

For runs trained apart (``rmfcli train --seed S --out OUT/seed-S``) or a sweep stopped before
its summary; each run counts with the stages it finished (``stage-N/eval.json``).

    .venv/bin/python scripts/sweep_summary.py runs/sweep-oa-default [--out results/sweep-oa-default]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from rmfcli.rl.config import config_from_dict
from rmfcli.sweep import SweepRun, read_run, summarise, write_summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="a folder of seed-S run folders")
    parser.add_argument("--out", type=Path, default=None, help="where to write (default: SWEEP)")
    args = parser.parse_args()
    runs, outcomes = [], []
    folders = [p for p in args.sweep.glob("seed-*") if p.name[5:].isdigit() and p.is_dir()]
    for folder in sorted(folders, key=lambda p: int(p.name[5:])):
        if not (folder / "config.yaml").is_file():
            continue
        data = yaml.safe_load((folder / "config.yaml").read_text())
        data.pop("resolved", None)
        cfg = config_from_dict(data)
        run = SweepRun(folder.name, "", cfg.seed, cfg)
        runs.append(run)
        outcomes.append(read_run(run, folder))
    out = args.out or args.sweep
    out.mkdir(parents=True, exist_ok=True)
    # The runs' own wall times are all there is: the longest stands for the sweep's (runs
    # trained apart at once; run one after another, it is a lower bound).
    summary = summarise(
        runs,
        outcomes,
        wall_s=max((o["wall_s"] for o in outcomes if isinstance(o, dict)), default=0.0),
    )
    write_summary(out, summary, outcomes)
    print(f"wrote {out / 'sweep.json'}, {out / 'sweep.md'}, {out / 'curves.png'}")


if __name__ == "__main__":
    main()
