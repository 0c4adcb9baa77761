"""The policies shipped with rmfcli, found from any folder and addressable by name.

``oa.pt`` (obstacle avoidance), ``tracking.pt`` (the tracking controller) and
``oa-confined.pt`` (obstacle avoidance after the confined-space stage 5) are package data:
they live here, in ``rmfcli/policies/``, and are installed with the package, so ``--policy oa``
and the default policy of ``replay`` and ``demo`` work wherever rmfcli runs. In a source
checkout ``policies/oa.pt`` and ``policies/tracking.pt`` are relative symbolic links to these
files (the paths the docs and the results use): there is one copy of each policy, and
``cp NEW.pt policies/oa.pt`` — cp writes through a link — replaces the shipped one.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

# name → file in this package
SHIPPED = {"oa": "oa.pt", "tracking": "tracking.pt", "oa-confined": "oa-confined.pt"}
DEFAULT = "oa"


def shipped_policy(name: str) -> Path:
    """The installed file of the shipped policy ``name`` (a key of ``SHIPPED``); it may be
    missing from a broken installation — the loader then says so."""
    if name not in SHIPPED:
        raise KeyError(f"no shipped policy {name!r}; shipped: {', '.join(SHIPPED)}")
    return Path(str(resources.files(__name__).joinpath(SHIPPED[name])))


def resolve_policy(value: str | os.PathLike[str]) -> Path:
    """The file ``--policy VALUE`` means: an existing file as given; else a shipped policy's
    name (a key of ``SHIPPED``); else the path as given (whose absence the loader reports).

    A folder is no policy file: a folder named ``oa`` in the current folder does not hide the
    shipped ``oa`` (``./oa`` still names the folder, for the loader to refuse)."""
    path = Path(value)
    if not path.is_file() and os.fspath(value) in SHIPPED:
        return shipped_policy(os.fspath(value))
    return path


__all__ = ["DEFAULT", "SHIPPED", "resolve_policy", "shipped_policy"]
