"""Rotations, rigid transforms and pose interpolation, pure numpy.

Conventions:

* Quaternions are (x, y, z, w), as ROS writes them, unit length, Hamilton product.
* ``T_a_b`` is a (4, 4) homogeneous transform that maps coordinates in frame b to frame a:
  ``p_a = T_a_b @ p_b``; so ``T_a_c = T_a_b @ T_b_c``. Stacks of them are (M, 4, 4).
* A tf message "parent → child" carries ``T_parent_child``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def normalize_quaternions(q: npt.ArrayLike) -> FloatArray:
    """(…, 4) quaternions scaled to unit length; a zero quaternion becomes the identity."""
    qa = np.array(q, dtype=np.float64)
    n = np.linalg.norm(qa, axis=-1, keepdims=True)
    zero = n[..., 0] == 0
    qa[zero] = (0.0, 0.0, 0.0, 1.0)
    n[zero] = 1.0
    return qa / n


def quaternion_to_matrix(q: npt.ArrayLike) -> FloatArray:
    """(…, 4) quaternions (x, y, z, w) to (…, 3, 3) rotation matrices."""
    x, y, z, w = np.moveaxis(normalize_quaternions(q), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    m = np.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        axis=-1,
    )  # fmt: skip
    return m.reshape((*m.shape[:-1], 3, 3))


def matrix_to_quaternion(R: npt.ArrayLike) -> FloatArray:
    """(…, 3, 3) rotation matrices to (…, 4) unit quaternions (x, y, z, w) with w ≥ 0."""
    m = np.asarray(R, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    tr = np.trace(m, axis1=1, axis2=2)
    # Shepperd's method: take the largest of w, x, y, z as the pivot for accuracy.
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], tr], axis=1)
    pivot = np.argmax(diag, axis=1)
    for i in range(m.shape[0]):
        a = m[i]
        p = pivot[i]
        if p == 3:
            s = 2.0 * np.sqrt(1.0 + tr[i])
            q[i] = (
                (a[2, 1] - a[1, 2]) / s,
                (a[0, 2] - a[2, 0]) / s,
                (a[1, 0] - a[0, 1]) / s,
                s / 4,
            )
        elif p == 0:
            s = 2.0 * np.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2])
            q[i] = (
                s / 4,
                (a[0, 1] + a[1, 0]) / s,
                (a[0, 2] + a[2, 0]) / s,
                (a[2, 1] - a[1, 2]) / s,
            )
        elif p == 1:
            s = 2.0 * np.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2])
            q[i] = (
                (a[0, 1] + a[1, 0]) / s,
                s / 4,
                (a[1, 2] + a[2, 1]) / s,
                (a[0, 2] - a[2, 0]) / s,
            )
        else:
            s = 2.0 * np.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1])
            q[i] = (
                (a[0, 2] + a[2, 0]) / s,
                (a[1, 2] + a[2, 1]) / s,
                s / 4,
                (a[1, 0] - a[0, 1]) / s,
            )
    q[q[:, 3] < 0] *= -1.0
    return normalize_quaternions(q).reshape((*shape, 4))


def quaternion_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Hamilton product a ⊗ b of (…, 4) quaternions (x, y, z, w): rotate by b, then by a."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> FloatArray:
    """(4,) quaternion of the rotation Rz(yaw) · Ry(pitch) · Rx(roll), radians."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def slerp(q0: npt.ArrayLike, q1: npt.ArrayLike, u: npt.ArrayLike) -> FloatArray:
    """Spherical linear interpolation from q0 (u = 0) to q1 (u = 1), along the shorter arc.

    Args:
        q0, q1: (…, 4) unit quaternions.
        u: (…,) fractions, broadcast against them.

    Returns:
        (…, 4) unit quaternions.
    """
    a = normalize_quaternions(q0)
    b = normalize_quaternions(q1)
    t = np.asarray(u, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    # Nearly parallel: fall back to normalised lerp, which is exact to first order there.
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    return normalize_quaternions(w0 * a + w1 * b)


def make_transform(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> FloatArray:
    """(…, 4, 4) transforms from (…, 3, 3) rotations or (…, 4) quaternions and (…, 3) vectors."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-1] == 4:
        r = quaternion_to_matrix(r)
    t = np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(r.shape[:-2], t.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = r
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: npt.ArrayLike) -> FloatArray:
    """(…, 4, 4) inverse of rigid transforms: T_b_a from T_a_b."""
    Ta = np.asarray(T, dtype=np.float64)
    R = Ta[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(Ta)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, Ta[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(T_a_b: npt.ArrayLike, points_b: npt.NDArray[np.floating[Any]]) -> FloatArray:
    """(N, 3) points of frame b in frame a, given one (4, 4) ``T_a_b``."""
    T = np.asarray(T_a_b, dtype=np.float64)
    return np.asarray(points_b, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def interpolate_poses(
    stamps_ns: npt.NDArray[np.int64],
    positions: npt.ArrayLike,
    quaternions: npt.ArrayLike,
    query_ns: npt.ArrayLike,
    *,
    max_extrapolation_ns: int = 0,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Poses at the query times: linear in position, slerp in orientation.

    Args:
        stamps_ns: (T,) int64 sample times, nanoseconds, non-decreasing.
        positions: (T, 3) sample positions.
        quaternions: (T, 4) sample orientations (x, y, z, w).
        query_ns: (Q,) int64 times to evaluate.
        max_extrapolation_ns: a query up to this far outside [first, last] gets the nearest
            sample; farther ones are invalid.

    Returns:
        (Q, 3) positions, (Q, 4) quaternions, (Q,) bool valid; invalid rows are NaN.
    """
    t = np.asarray(stamps_ns, dtype=np.int64)
    q_ns = np.atleast_1d(np.asarray(query_ns, dtype=np.int64))
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    quat = normalize_quaternions(np.asarray(quaternions, dtype=np.float64).reshape(-1, 4))
    out_p = np.full((len(q_ns), 3), np.nan)
    out_q = np.full((len(q_ns), 4), np.nan)
    if len(t) == 0:
        return out_p, out_q, np.zeros(len(q_ns), dtype=bool)
    valid = (q_ns >= t[0] - max_extrapolation_ns) & (q_ns <= t[-1] + max_extrapolation_ns)
    hi = np.clip(np.searchsorted(t, q_ns, side="left"), 1, max(len(t) - 1, 1))
    lo = hi - 1
    if len(t) == 1:
        lo = hi = np.zeros_like(q_ns)
    dt = (t[hi] - t[lo]).astype(np.float64)
    u = np.where(dt > 0, (q_ns - t[lo]).astype(np.float64) / np.where(dt > 0, dt, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    pos = p[lo] + (p[hi] - p[lo]) * u[:, None]
    rot = slerp(quat[lo], quat[hi], u)
    out_p[valid] = pos[valid]
    out_q[valid] = rot[valid]
    return out_p, out_q, valid
