"""The bundled dataset: a SYNTHETIC room-and-pillar mine flight (``mine``, datasets/README.md).

It is generated on first use into a cache folder — ``datasets/cache/`` of a source checkout,
else ``~/.cache/rmfcli/datasets`` — or wherever ``RMFCLI_DATA_DIR`` points.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from rmfcli.dataset.mine import MineConfig, generate_mine_bag

# Bump when the generator changes what it writes, so stale caches are not used.
DATASET_VERSION = 1


def cache_dir() -> Path:
    """Where the generated dataset lives."""
    env = os.environ.get("RMFCLI_DATA_DIR")
    if env:
        return Path(env)
    repo_datasets = Path(__file__).resolve().parents[2] / "datasets"
    if repo_datasets.is_dir():
        return repo_datasets / "cache"
    return Path.home() / ".cache" / "rmfcli" / "datasets"


def bundled_bag_path(seed: int = 0) -> Path:
    """Where the bundled mine flight of ``seed`` lies in the cache (it may not exist yet)."""
    return cache_dir() / f"mine_seed{seed}_v{DATASET_VERSION}.bag"


def bundled_bag(
    seed: int = 0, *, force: bool = False, progress: Callable[[str], None] | None = None
) -> Path:
    """The path of the bundled mine flight, generated first if it is not in the cache."""
    path = bundled_bag_path(seed)
    if path.exists() and not force:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    if progress is not None:
        progress(f"generating the SYNTHETIC mine dataset into {path} (first use) …")
    generate_mine_bag(path, MineConfig(seed=seed))
    if progress is not None:
        progress("filtering its scans once (SOR k 40, n 0.01); replays reuse the result …")
    prefilter(path)
    return path


def prefilter(path: Path) -> None:
    """Compute the default SOR masks of every scan of ``path`` into the replay's cache.

    The bundled flight is generated once and replayed often (the demo, the benchmark): doing
    its default filtering at generation time, as a recording pipeline would store a filtered
    topic, lets every replay of it run from filtered scans. Other settings, or other bags, are
    filtered on first use by the replay itself.
    """
    from rmfcli.filtering import SorParams
    from rmfcli.replay import SorMasks, load_recording, sor_cache_file

    recording = load_recording(path)
    sor = SorParams()
    masks = SorMasks(recording, sor, sor_cache_file(recording, sor))
    for index in range(len(recording.clouds)):
        masks(index)
    masks.save()


__all__ = [
    "DATASET_VERSION",
    "MineConfig",
    "bundled_bag",
    "bundled_bag_path",
    "cache_dir",
    "generate_mine_bag",
    "prefilter",
]
