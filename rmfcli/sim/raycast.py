"""Ray casting against triangle meshes with Open3D's ``RaycastingScene`` (Intel Embree).

This is the only module that touches ``open3d.t.geometry.RaycastingScene``. The scene cannot be
pickled (MEASURED.md): build it inside the process that casts, never hold it in anything that
``model.save`` or a vector env pickles.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


class MeshRaycaster:
    """Casts rays against a fixed triangle mesh.

    Args:
        vertices: (V, 3) metres, any frame (the rays must be in the same one).
        triangles: (T, 3) vertex indices.
        threads: Embree/TBB threads per call; 1 keeps each process on one core.
    """

    def __init__(
        self,
        vertices: npt.NDArray[np.floating],
        triangles: npt.NDArray[np.integer],
        threads: int = 1,
    ) -> None:
        from rmfcli.quiet import quiet_import

        quiet_import("open3d")  # whole: a SIGTERM mid-import exits 1 (rmfcli.quiet)
        import open3d as o3d

        self._o3d = o3d
        self._threads = threads
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=threads)
        if len(triangles):
            self._scene.add_triangles(
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32)),
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(triangles, dtype=np.uint32)),
            )
        self._rays = np.empty((0, 6), dtype=np.float32)

    def cast(
        self, origins: npt.NDArray[np.floating], directions: npt.NDArray[np.floating]
    ) -> npt.NDArray[np.float32]:
        """Distance along each ray to the first surface, ``inf`` for a miss.

        Args:
            origins: (R, 3) or (3,) ray origins.
            directions: (R, 3) unit directions.

        Returns:
            (R,) float32, in the units of the mesh (metres) because directions are unit.
        """
        n = len(directions)
        if self._rays.shape[0] != n:
            self._rays = np.empty((n, 6), dtype=np.float32)
        self._rays[:, :3] = origins
        self._rays[:, 3:] = directions
        result = self._scene.cast_rays(
            self._o3d.core.Tensor.from_numpy(self._rays), nthreads=self._threads
        )
        return result["t_hit"].numpy()
