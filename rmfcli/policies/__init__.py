"""The policies shipped with rmfcli, found from any folder and addressable by name.

``oa.pt`` (obstacle avoidance: one bundle for every place, its safety layer pinned inside it)
and ``tracking.pt`` (the tracking controller) are package data: they live here, in ``rmfcli/policies/``, and are installed with the package, so ``--policy oa``
and the default policy of ``replay`` and ``demo`` work wherever rmfcli runs. In a source
checkout ``policies/oa.pt`` and ``policies/tracking.pt`` are relative symbolic links to these
files (the paths the docs and the results use): there is one copy of each policy, and
``cp NEW.pt policies/oa.pt`` — cp writes through a link — replaces the shipped one.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

# name → file in this package. ``oa`` is one bundle for every place: its confined-space actor
# and, for sensors whose field ends below the feature band's (a VLP-16's ±15°), the stage-4
# actor, chosen from the sensor (``rmfcli.rl.policy_file.choose_variant``).
SHIPPED = {"oa": "oa.pt", "tracking": "tracking.pt"}
# Old names that still work for one release, and what they now mean.
ALIASES = {"oa-confined": "oa"}
DEFAULT = "oa"


def alias_note(name: str) -> str | None:
    """The note a user of an old name should read, or None for a current one."""
    if name not in ALIASES:
        return None
    return (
        f"note: --policy {name} is now {ALIASES[name]!r}, one policy for every place "
        f"(docs/results.md); the name {name!r} goes in the next release"
    )


def shipped_policy(name: str) -> Path:
    """The installed file of the shipped policy ``name`` (a key of ``SHIPPED``); it may be
    missing from a broken installation — the loader then says so."""
    name = ALIASES.get(name, name)
    if name not in SHIPPED:
        raise KeyError(f"no shipped policy {name!r}; shipped: {', '.join(SHIPPED)}")
    return Path(str(resources.files(__name__).joinpath(SHIPPED[name])))


def resolve_policy(value: str | os.PathLike[str]) -> Path:
    """The file ``--policy VALUE`` means: an existing file as given; else a shipped policy's
    name (a key of ``SHIPPED``); else the path as given (whose absence the loader reports).

    A folder is no policy file: a folder named ``oa`` in the current folder does not hide the
    shipped ``oa`` (``./oa`` still names the folder, for the loader to refuse)."""
    path = Path(value)
    if not path.is_file() and (os.fspath(value) in SHIPPED or os.fspath(value) in ALIASES):
        return shipped_policy(os.fspath(value))
    return path


__all__ = ["ALIASES", "DEFAULT", "SHIPPED", "alias_note", "resolve_policy", "shipped_policy"]
