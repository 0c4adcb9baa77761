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

# How far a pose's rotation may be from a rotation (largest entry of RᵀR − I, and |det R − 1|):
# what rounding to 4 significant digits leaves, and far short of a reflection, a scale or a
# zero matrix (an all-zero rotation was read as a 180° roll).
ROTATION_TOL = 1e-3


def read_kitti_poses(path: Path, expected: int | None = None) -> FloatArray:
    """(F, 4, 4) ``T_world_sensor`` of each line of a KITTI poses file.

    Raises:
        BagError: a missing file, a line that is not 12 finite numbers (with its number), no
            pose, or ``expected`` given and the file holding another number of poses.
    """
    if not path.is_file():
        raise BagError(f"poses file {path}: no such file")
    rows: list[list[float]] = []
    numbers: list[int] = []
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
        numbers.append(number)
    if not rows:
        raise BagError(f"{path}: no pose in it (KITTI format: 12 numbers a line)")
    if expected is not None and len(rows) != expected:
        raise BagError(
            f"{path}: {len(rows)} poses for {expected} frames; a KITTI poses file has one line "
            "a frame"
        )
    T = np.repeat(np.eye(4)[None], len(rows), axis=0)
    T[:, :3, :] = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    bad = rotation_errors(T[:, :3, :3])
    if bad is not None:
        i, why = bad
        raise BagError(f"{path}:{numbers[i]}: {why}; a KITTI pose is [R|t] with R a rotation")
    return T


def rotation_errors(R: FloatArray) -> tuple[int, str] | None:
    """The first of (F, 3, 3) ``R`` that is no rotation within ``ROTATION_TOL`` — its index
    and what is wrong — or None.

    A pose file's numbers are finite but need not be a rotation: a zero matrix, a scale, a
    reflection. Every later step (quaternions, transforms) would turn it into some rotation
    without a word.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    largest = np.abs(R).max(axis=(1, 2))
    # A rotation's entries lie in [−1, 1]; checked first, so that RᵀR cannot overflow.
    unbounded = largest > 1.0 + ROTATION_TOL
    Rb = np.where(unbounded[:, None, None], 0.0, R)
    gram = np.abs(np.einsum("fji,fjk->fik", Rb, Rb) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(Rb)
    wrong = np.flatnonzero(unbounded | (gram > ROTATION_TOL) | (np.abs(det - 1.0) > ROTATION_TOL))
    if not len(wrong):
        return None
    i = int(wrong[0])
    if unbounded[i]:
        return i, f"the rotation is not orthonormal (an entry of {largest[i]:.3g})"
    if gram[i] > ROTATION_TOL:
        return i, f"the rotation is not orthonormal (RᵀR is {gram[i]:.3g} off the identity)"
    return i, f"the rotation has determinant {det[i]:.3g}, not 1 (a reflection)"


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
