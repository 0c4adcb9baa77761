"""Where rmfcli keeps what it generates or computes once: the bundled dataset, SOR masks.

``datasets/cache/`` of a source checkout, else ``~/.cache/rmfcli/datasets``, or wherever
``RMFCLI_DATA_DIR`` points.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache folder (it may not exist yet)."""
    env = os.environ.get("RMFCLI_DATA_DIR")
    if env:
        return Path(env)
    repo_datasets = Path(__file__).resolve().parents[1] / "datasets"
    if repo_datasets.is_dir():
        return repo_datasets / "cache"
    return Path.home() / ".cache" / "rmfcli" / "datasets"
