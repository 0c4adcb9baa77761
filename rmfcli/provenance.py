"""What produced a report: the code, the bytes that flew, the layer, the noise and the seed.

Every JSON report (``evaluate``, ``replay``, ``map``, ``train``) carries a ``provenance``
block, so that a figure can be traced to the policy file's SHA-256 (equal to ``sha256sum`` of
the file that flew) and to the commit it was measured at, not only to a path that may since
hold other bytes.
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any


def sha256_of(path: str | Path) -> str:
    """The hex SHA-256 of a file's bytes (as ``sha256sum`` prints it)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """rmfcli's version, and the git commit (and whether the tree had changes) when it runs
    from a checkout; None where it does not (an installed wheel) or git is absent."""
    try:
        rmfcli_version = version("rmfcli")
    except PackageNotFoundError:
        rmfcli_version = "unknown"
    package = Path(__file__).resolve().parent
    commit: str | None = None
    dirty: bool | None = None
    try:
        top = _git(package, "rev-parse", "--show-toplevel")
        # Only a checkout of rmfcli itself: an installed copy inside another repository
        # would otherwise name that repository's commit.
        if (Path(top) / "rmfcli" / "provenance.py").resolve() == Path(__file__).resolve():
            commit = _git(package, "rev-parse", "HEAD")
            dirty = bool(_git(package, "status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        pass
    return {"rmfcli": rmfcli_version, "git_commit": commit, "git_dirty": dirty}


def _git(where: Path, *args: str) -> str:
    done = subprocess.run(
        ["git", *args],
        cwd=where,
        capture_output=True,
        text=True,
        timeout=5,
        check=True,
    )
    return done.stdout.strip()


def provenance(
    *,
    policy: str | Path | None,
    layer: dict[str, Any] | None,
    seed: int | None,
    lidar_noise: dict[str, Any] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The report's ``provenance`` block: ``code_version()``, the policy file and its SHA-256
    (None for a baseline), the resolved layer settings (None: flown bare), the LiDAR noise and
    the seed, and whatever else the command names (``extra``: a bundle's variant …)."""
    return {
        **code_version(),
        "policy": None if policy is None else str(policy),
        "policy_sha256": None if policy is None else sha256_of(policy),
        "safety_layer": layer,
        "lidar_noise": lidar_noise,
        "seed": seed,
        **extra,
    }
