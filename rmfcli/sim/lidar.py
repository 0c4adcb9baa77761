"""The simulated LiDAR (SPEC §2): a profile's rays cast against a world, in the body frame.

Two backends share one interface: Open3D's Embree ``RaycastingScene`` (default, fast) and
PyBullet's ``rayTestBatch`` (the reference). Both are built from the same ``World`` record by
``set_world``, which the environment calls whenever obstacles move, so the two never see
different worlds. A miss returns no point: its range is ``inf``. Returns nearer than the
profile's minimum range are dropped as a real sensor drops them.

Any triangle mesh is cast the same way, as a ``World`` holding it as a ``MeshSolid``: the
synthetic mine dataset (``dataset/mine.py``) scans its rock with this ``Lidar``, so recorded
and simulated scans share one set of rays, range rules and noise.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError
from rmfcli.sim.lidar_profiles import LidarProfile, get_profile
from rmfcli.sim.world import World

FloatArray = npt.NDArray[np.float64]

BACKENDS = ("open3d", "pybullet")
# PyBullet refuses more rays in one rayTestBatch call.
_PYBULLET_MAX_RAYS = 16383


class RaycastBackend(Protocol):
    """Casts world-frame rays against the current world."""

    def set_world(self, world: World) -> None: ...

    def cast(
        self, origin_world: FloatArray, directions_world: FloatArray
    ) -> npt.NDArray[np.float32]:
        """(R,) float32 distance to the first surface along each unit ray, ``inf`` for a miss."""
        ...

    def close(self) -> None: ...


class Open3DBackend:
    """Embree ray casting over the world's triangle mesh (64-segment cylinders).

    Args:
        threads: TBB threads per cast; 1 keeps a process on one core, 0 uses every core.
    """

    def __init__(self, threads: int = 1) -> None:
        self._threads = threads
        self._caster: Any = None

    def set_world(self, world: World) -> None:
        from rmfcli.sim.mesh import world_mesh
        from rmfcli.sim.raycast import MeshRaycaster

        vertices, triangles = world_mesh(world)
        self._caster = MeshRaycaster(vertices, triangles, threads=self._threads)

    def cast(
        self, origin_world: FloatArray, directions_world: FloatArray
    ) -> npt.NDArray[np.float32]:
        if self._caster is None:
            raise RuntimeError("set_world() must be called before cast()")
        out: npt.NDArray[np.float32] = self._caster.cast(origin_world, directions_world)
        return out

    def close(self) -> None:
        self._caster = None


class PyBulletBackend:
    """``rayTestBatch`` against static PyBullet bodies in a client of its own.

    Args:
        max_range_m: rays are cast this far.
        threads: ``rayTestBatch`` threads; 1 keeps a process on one core, 0 uses every core.
    """

    def __init__(self, max_range_m: float, threads: int = 1) -> None:
        from rmfcli.quiet import quiet_import
        from rmfcli.sim.physics import StaticBodies

        pb: Any = quiet_import("pybullet")  # its build-time banner on stderr kept off

        self._pb = pb
        self._max_range_m = max_range_m
        self._threads = threads
        self._client = pb.connect(pb.DIRECT)
        self._static = StaticBodies(pb, self._client)

    def set_world(self, world: World) -> None:
        self._static.replace(world)

    def cast(
        self, origin_world: FloatArray, directions_world: FloatArray
    ) -> npt.NDArray[np.float32]:
        pb = self._pb
        origin = np.asarray(origin_world, dtype=np.float64)
        ends = origin + np.asarray(directions_world, dtype=np.float64) * self._max_range_m
        starts = np.broadcast_to(origin, ends.shape)
        out = np.full(len(ends), np.inf, dtype=np.float32)
        for lo in range(0, len(ends), _PYBULLET_MAX_RAYS):
            hi = min(lo + _PYBULLET_MAX_RAYS, len(ends))
            hits = pb.rayTestBatch(
                starts[lo:hi], ends[lo:hi], numThreads=self._threads, physicsClientId=self._client
            )
            body = np.fromiter((h[0] for h in hits), dtype=np.int64, count=hi - lo)
            frac = np.fromiter((h[2] for h in hits), dtype=np.float64, count=hi - lo)
            hit = body >= 0
            out[lo:hi][hit] = frac[hit] * self._max_range_m
        return out

    def close(self) -> None:
        if self._client >= 0:
            self._pb.disconnect(physicsClientId=self._client)
            self._client = -1


@dataclass(frozen=True)
class LidarNoise:
    """Optional measurement corruption (thesis §3.5, §8.5). All off by default.

    Attributes:
        range_std_m: Gaussian range noise on every return, metres.
        dropout_prob: probability that a return is lost.
        spurious_prob: probability per ray of a spurious near return ("mist").
        spurious_max_range_m: spurious returns are uniform in [min range, this], metres.
    """

    range_std_m: float = 0.0
    dropout_prob: float = 0.0
    spurious_prob: float = 0.0
    spurious_max_range_m: float = 2.0

    def __post_init__(self) -> None:
        from rmfcli.limits import LIDAR_NOISE, check_fields

        check_fields("LiDAR noise ", self, LIDAR_NOISE)

    @property
    def enabled(self) -> bool:
        return self.range_std_m > 0 or self.dropout_prob > 0 or self.spurious_prob > 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def make_backend(name: str, max_range_m: float, threads: int = 1) -> RaycastBackend:
    """The ray-casting backend called ``name`` (``open3d`` or ``pybullet``); ``threads`` per
    cast, 0 for every core."""
    if threads < 0:
        raise ConfigError(f"LiDAR threads must be ≥ 0 (0 = every core), got {threads}")
    if name == "open3d":
        return Open3DBackend(threads=threads)
    if name == "pybullet":
        return PyBulletBackend(max_range_m=max_range_m, threads=threads)
    raise ConfigError(f"unknown LiDAR backend {name!r}; known backends: {', '.join(BACKENDS)}")


class Lidar:
    """A LiDAR of a given profile mounted at the RMF's centre, axes aligned with {b}.

    Args:
        profile: a ``LidarProfile`` or its name.
        backend: ``open3d`` or ``pybullet``.
        noise: optional corruption of the returns.
        threads: ray-casting threads per scan; 1 (one core, what training's parallel
            environments need) or 0 for every core.
    """

    def __init__(
        self,
        profile: LidarProfile | str = "os1-64",
        backend: str = "open3d",
        noise: LidarNoise | None = None,
        threads: int = 1,
    ) -> None:
        self.profile = get_profile(profile) if isinstance(profile, str) else profile
        self.backend = make_backend(backend, self.profile.max_range_m, threads)
        self.noise = noise or LidarNoise()
        self.directions_body = self.profile.directions_body()
        self._directions_world = np.empty_like(self.directions_body)
        self.world: World | None = None

    def set_world(self, world: World) -> None:
        """Point the backend at ``world``; call whenever obstacles change."""
        self.backend.set_world(world)
        self.world = world

    def scan(
        self,
        position_world: FloatArray,
        rotation_world_body: FloatArray,
        rng: np.random.Generator | None = None,
    ) -> npt.NDArray[np.float32]:
        """One revolution from a pose (the scan is taken at one instant; no motion skew).

        Args:
            position_world: (3,) sensor origin, metres, {w}.
            rotation_world_body: (3, 3) R_world_body.
            rng: needed only when noise is enabled.

        Returns:
            (rays,) float32 ranges along ``directions_body``, metres, ``inf`` where nothing
            returned.
        """
        np.matmul(
            self.directions_body, np.asarray(rotation_world_body).T, out=self._directions_world
        )
        ranges = self.backend.cast(
            np.asarray(position_world, dtype=np.float64), self._directions_world
        )
        ranges = np.asarray(ranges, dtype=np.float32)
        if self.noise.enabled:
            if rng is None:
                raise ValueError("a random generator is needed for LiDAR noise")
            ranges = self._corrupt(ranges, rng)
        p = self.profile
        ranges[(ranges < p.min_range_m) | (ranges > p.max_range_m)] = np.inf
        return ranges

    def _corrupt(
        self, ranges: npt.NDArray[np.float32], rng: np.random.Generator
    ) -> npt.NDArray[np.float32]:
        n = self.noise
        out = ranges.copy()
        hit = np.isfinite(out)
        if n.range_std_m > 0:
            out[hit] += rng.normal(0.0, n.range_std_m, int(hit.sum())).astype(np.float32)
        if n.dropout_prob > 0:
            out[hit & (rng.random(len(out)) < n.dropout_prob)] = np.inf
        if n.spurious_prob > 0:
            mist = rng.random(len(out)) < n.spurious_prob
            near = rng.uniform(self.profile.min_range_m, n.spurious_max_range_m, int(mist.sum()))
            out[mist] = np.minimum(out[mist], near.astype(np.float32))
        return out

    def points_body(self, ranges: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """(H, 3) float32 hit points in {b}, metres, for the finite ranges only."""
        hit = np.isfinite(ranges)
        return (self.directions_body[hit] * ranges[hit, None]).astype(np.float32)

    def close(self) -> None:
        self.backend.close()
