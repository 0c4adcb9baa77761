"""Pose files: KITTI (one row-major 3 × 4 ``[R|t]`` a line) and TUM (``t x y z qx qy qz qw``).

A KITTI line gives ``T_world_sensor`` of one frame (KITTI's convention: frame 0 often the
identity); a TUM line the same pose with its stamp in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt

from rmfcli.errors import BagError
from rmfcli.geometry import matrix_to_quaternion

FloatArray = npt.NDArray[np.float64]


def read_kitti_poses(path: Path, expected: int | None = None) -> FloatArray:
    """(F, 4, 4) ``T_world_sensor`` of each line of a KITTI poses file.

    Raises:
        BagError: a missing file, a line that is not 12 finite numbers (with its number), no
            pose, or ``expected`` given and the file holding another number of poses.
    """
    if not path.is_file():
        raise BagError(f"poses file {path}: no such file")
    rows: list[list[float]] = []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = text.replace(",", " ").split()
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise BagError(f"{path}:{number}: not a number in {text[:60]!r}") from None
        if len(values) != 12 or not all(math.isfinite(v) for v in values):
            raise BagError(
                f"{path}:{number}: a KITTI pose is 12 finite numbers (3 × 4 [R|t], row-major), "
                f"got {len(values)}"
            )
        rows.append(values)
    if not rows:
        raise BagError(f"{path}: no pose in it (KITTI format: 12 numbers a line)")
    if expected is not None and len(rows) != expected:
        raise BagError(
            f"{path}: {len(rows)} poses for {expected} frames; a KITTI poses file has one line "
            "a frame"
        )
    T = np.repeat(np.eye(4)[None], len(rows), axis=0)
    T[:, :3, :] = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    return T


def format_poses(path: Path, stamps_ns: npt.ArrayLike, T_world_sensor: FloatArray) -> str:
    """The text of a poses file for ``path``'s suffix: ``.txt`` KITTI, ``.tum`` TUM.

    Raises:
        BagError: another suffix.
    """
    T = np.asarray(T_world_sensor, dtype=np.float64).reshape(-1, 4, 4)
    if path.suffix == ".txt":
        return "".join(" ".join(f"{v:.9g}" for v in M[:3, :].ravel()) + "\n" for M in T)
    if path.suffix == ".tum":
        q = matrix_to_quaternion(T[:, :3, :3])
        st = np.asarray(stamps_ns, dtype=np.int64)
        return "".join(
            f"{int(s) // 1_000_000_000}.{int(s) % 1_000_000_000:09d} "
            + " ".join(f"{v:.9g}" for v in (*M[:3, 3], *qq))
            + "\n"
            for s, M, qq in zip(st, T, q, strict=True)
        )
    raise BagError(f"--write-poses {path}: KITTI poses go to a .txt file, TUM poses to a .tum file")
