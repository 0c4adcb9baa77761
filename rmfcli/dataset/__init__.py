"""The bundled dataset: a SYNTHETIC room-and-pillar mine flight (``mine``, datasets/README.md).

It is generated on first use into a cache folder — ``datasets/cache/`` of a source checkout,
else ``~/.cache/rmfcli/datasets`` — or wherever ``RMFCLI_DATA_DIR`` points.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from rmfcli.cache import cache_dir
from rmfcli.dataset.mine import MineConfig, generate_mine_bag
from rmfcli.sor_cache import prefilter

# Bump when the generator changes what it writes, so stale caches are not used.
# 2: walls with 0.3 m of metre-scale relief (KISS-ICP registers them), scans cast by
# sim/lidar.py's Lidar, the route a closed lap flown again for a longer --duration.
DATASET_VERSION = 2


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


__all__ = [
    "DATASET_VERSION",
    "MineConfig",
    "bundled_bag",
    "bundled_bag_path",
    "cache_dir",
    "generate_mine_bag",
    "prefilter",
]
