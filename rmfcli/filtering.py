"""Statistical outlier removal (SOR, thesis §6.4.1, Eq. 6.1–6.3; SPEC §4).

For each point take the mean distance ``m_i`` to its k nearest neighbours; a point is an
outlier when ``m_i`` exceeds the global mean of the ``m_i`` plus ``n`` times their standard
deviation. Two counting conventions exist and both are offered:

``open3d`` (default, the library the thesis cites: ``remove_statistical_outlier``)
    The k neighbours include the point itself (distance 0), so ``m_i`` averages k − 1 real
    distances and a zero. Points whose ``m_i`` is 0 (k − 1 exact duplicates) are left out of
    the global sums but still counted in the divisor V (Open3D's own arithmetic):
    μ = Σ_{m>0} m / V, σ = sqrt(Σ_{m>0} (m − μ)² / (V − 1)), and a point is kept when
    0 < m_i < μ + n·σ, strictly.
``pcl``
    PCL's ``StatisticalOutlierRemoval``: k neighbours besides the point itself, μ and the
    sample σ over every point, kept when m_i ≤ μ + n·σ. On a cloud without duplicates this
    keeps the same points as ``open3d`` with k + 1 (every m_i scales by k/(k+1), the threshold
    with them) except for ties. ROS' ``pcl_ros`` node passes its ``mean_k`` on unchanged to an
    older PCL that counted the point itself, i.e. it behaves like ``pcl`` with k − 1.

Decision (a cloud too small for the statistic): a cloud with fewer points than one full
neighbourhood — k for ``open3d``, k + 1 for ``pcl`` — is passed through unfiltered (every point
kept, ``SorResult.filtered`` False). Open3D would silently average over fewer neighbours and,
below two points, keep nothing; for collision avoidance a sparse scan must not go blind.

Invalid points (NaN, ±inf, the (0, 0, 0) "no return" markers) are never neighbours: they are
dropped before filtering and reported as removed.

Backends compute the same thing: ``open3d`` (Open3D's own function, TBB-threaded) and
``scipy`` (a ``cKDTree`` query and the statistics below in numpy). ``auto`` is the faster on
this project's benchmark (docs/benchmarks.md).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError

Semantics = Literal["open3d", "pcl"]
Backend = Literal["auto", "open3d", "scipy"]
SEMANTICS: tuple[str, ...] = ("open3d", "pcl")
BACKENDS: tuple[str, ...] = ("auto", "open3d", "scipy")

# The faster backend on a 28,800-point puck-lite scan, k = 40 (rmfcli.bench_data).
DEFAULT_BACKEND: Literal["open3d", "scipy"] = "open3d"
# cKDTree query threads; -1 = every core, as Open3D's TBB does by default.
SCIPY_WORKERS = -1


@dataclass(frozen=True)
class SorParams:
    """SOR settings.

    Attributes:
        k: neighbours per point (``--sor-k``), ≥ 1 (≥ 2 for ``open3d``, whose k counts the
            point itself: with k = 1 every mean is 0 and every point would go).
        std_ratio: n of Eq. 6.3 (``--sor-n``), ≥ 0.
        semantics: ``open3d`` or ``pcl`` counting, see the module docstring.
        backend: ``auto``, ``open3d`` or ``scipy``.
    """

    k: int = 40
    std_ratio: float = 0.01
    semantics: str = "open3d"
    backend: str = "auto"

    def __post_init__(self) -> None:
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ConfigError(f"--sor-k must be a whole number ≥ 1, got {self.k}")
        if self.semantics not in SEMANTICS:
            raise ConfigError(
                f"--sor-semantics must be one of {', '.join(SEMANTICS)}, got {self.semantics!r}"
            )
        if self.semantics == "open3d" and self.k < 2:
            raise ConfigError(
                "--sor-k 1 with open3d semantics counts only the point itself (every mean is 0 "
                "and every point would be removed): use --sor-k 2 or more, or --sor-semantics pcl"
            )
        if not (math.isfinite(self.std_ratio) and self.std_ratio >= 0):
            raise ConfigError(f"--sor-n must be a number ≥ 0, got {self.std_ratio}")
        if self.backend not in BACKENDS:
            raise ConfigError(
                f"SOR backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}"
            )

    @property
    def neighbourhood(self) -> int:
        """Points in one neighbourhood, the query point included."""
        return self.k if self.semantics == "open3d" else self.k + 1

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class SorResult(NamedTuple):
    """Outcome of SOR on one cloud.

    Attributes:
        keep: (M,) bool over the input points (invalid ones False).
        valid: number of valid input points.
        kept: number of points kept.
        threshold: μ + n·σ, metres (NaN when not filtered).
        filtered: False when the cloud was too small and passed through.
    """

    keep: npt.NDArray[np.bool_]
    valid: int
    kept: int
    threshold: float
    filtered: bool


def valid_mask(points: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.bool_]:
    """(M,) True for points that are returns: finite and not (0, 0, 0)."""
    p = np.asarray(points)
    return np.asarray(np.isfinite(p).all(axis=1) & p.any(axis=1))


def mean_neighbour_distances(
    points: npt.NDArray[np.floating[Any]], params: SorParams, workers: int | None = None
) -> npt.NDArray[np.float64]:
    """(N,) m_i under ``params.semantics`` with a scipy cKDTree; needs N ≥ neighbourhood."""
    from scipy.spatial import cKDTree

    workers = SCIPY_WORKERS if workers is None else workers
    pts = np.asarray(points, dtype=np.float64)
    # Leaves of 32 and the sliding-midpoint tree were the fastest k = 40 queries measured
    # (scripts/scipy_sor_study.py); the result is exact whatever the tree.
    tree = cKDTree(pts, leafsize=32, balanced_tree=False, compact_nodes=False)
    # Querying in the tree's own order keeps consecutive queries in the same leaves (cache).
    order = tree.indices
    dist_sorted, _ = tree.query(pts[order], k=params.neighbourhood, workers=workers)
    dist = np.empty_like(np.asarray(dist_sorted).reshape(len(pts), -1))
    dist[order] = np.asarray(dist_sorted).reshape(len(pts), -1)
    if params.semantics == "open3d":
        return dist.mean(axis=1)
    # The nearest of the k + 1 is the point itself (or an exact duplicate: the same distance 0).
    return dist[:, 1:].mean(axis=1)


def threshold_and_keep(
    means: npt.NDArray[np.float64], std_ratio: float, semantics: str
) -> tuple[float, npt.NDArray[np.bool_]]:
    """Eq. 6.2–6.3 on the mean distances, with the rules of ``semantics``."""
    m = np.asarray(means, dtype=np.float64)
    v = m.size
    if semantics == "open3d":
        pos = m > 0
        mu = float(m[pos].sum()) / v
        sq = float(np.sum((m[pos] - mu) ** 2))
        sigma = math.sqrt(sq / (v - 1)) if v > 1 else math.nan
        thr = mu + std_ratio * sigma
        return thr, np.asarray((m > 0) & (m < thr))
    mu = float(m.mean())
    sigma = float(m.std(ddof=1)) if v > 1 else math.nan
    thr = mu + std_ratio * sigma
    return thr, np.asarray(m <= thr)


def _open3d_keep(points: npt.NDArray[np.float64], params: SorParams) -> npt.NDArray[np.bool_]:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, idx = pc.remove_statistical_outlier(nb_neighbors=params.k, std_ratio=params.std_ratio)
    keep = np.zeros(len(points), dtype=bool)
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def resolve_backend(params: SorParams) -> str:
    """The backend that will run: ``auto`` → the default; Open3D cannot do n = 0 or ``pcl``."""
    backend = DEFAULT_BACKEND if params.backend == "auto" else params.backend
    if backend == "open3d" and (params.semantics != "open3d" or params.std_ratio == 0):
        # Open3D refuses std_ratio 0 and knows only its own counting; the numpy statistics
        # are the same definition.
        return "scipy"
    return backend


def statistical_outlier_removal(
    points: npt.NDArray[np.floating[Any]], params: SorParams | None = None
) -> SorResult:
    """SOR on one cloud.

    Args:
        points: (M, 3) metres, any frame; invalid rows are allowed and never kept.
        params: settings; defaults to the thesis' k = 40, n = 0.01, Open3D counting.

    Returns:
        ``SorResult`` with a keep mask over all M input rows.
    """
    params = params or SorParams()
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {pts.shape}")
    valid = valid_mask(pts)
    idx = np.flatnonzero(valid)
    keep = np.zeros(len(pts), dtype=bool)
    if idx.size < params.neighbourhood:
        keep[idx] = True
        return SorResult(keep, int(idx.size), int(idx.size), math.nan, False)
    vp = np.ascontiguousarray(pts[idx], dtype=np.float64)
    thr = math.nan
    if resolve_backend(params) == "open3d":
        sub = _open3d_keep(vp, params)
    else:
        thr, sub = threshold_and_keep(
            mean_neighbour_distances(vp, params), params.std_ratio, params.semantics
        )
    keep[idx[sub]] = True
    return SorResult(keep, int(idx.size), int(sub.sum()), thr, True)
