"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
REAL_DATA = REPO_ROOT.parent / "shared" / "data" / "real"


@pytest.fixture
def real_data() -> Path:
    """The real recordings beside the checkout; the test is skipped where they are absent."""
    if not REAL_DATA.is_dir():
        pytest.skip(f"real recordings not found at {REAL_DATA} (they live in ../shared/data/real)")
    return REAL_DATA


@pytest.fixture(scope="session")
def mine_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bundled dataset's generator, 3 s of flight (30 scans of 28,800 points)."""
    from rmfcli.dataset import MineConfig, generate_mine_bag

    path = tmp_path_factory.mktemp("mine") / "mine3.bag"
    return generate_mine_bag(path, MineConfig(seed=0, duration_s=3.0))


@pytest.fixture
def private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A dataset and mask cache of the test's own (``RMFCLI_DATA_DIR``), so that no test reads
    what another wrote."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("RMFCLI_DATA_DIR", str(cache))
    return cache
