"""The Resilient Micro Flyer: parameters, rotor allocation (Eq. 2.7–2.8), low-level control.

The policy commands a world-frame linear acceleration a ∈ [−1, 1]³ m/s². ``AccelerationController``
turns it, as RotorS' Lee controller does, into a collective thrust and a desired attitude with
the yaw held, the attitude error into body torques, and thrust and torques into four rotor
speeds through u = Bᵀ(BBᵀ)⁻¹τ with rotor-speed saturation. What the rotors then produce (after
saturation) is what the rigid body feels.

Frames: {w} world, z up; {b} body, x forward, z up, origin at the centre of mass.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the RMF (thesis Table 6.1; C_T, C_M RotorS-like, SPEC §1).

    Attributes:
        mass_kg: 0.5265 kg.
        arm_length_m: l, centre to rotor, "+" layout.
        inertia_kgm2: diagonal (Ix, Iy, Iz).
        thrust_constant: C_T, N/(rad/s)² — thrust of one rotor is C_T·ω².
        moment_constant_m: C_M, m — reaction torque of one rotor is C_M·thrust.
        rotor_speed_max_radps: saturation; max total thrust ≈ 2.5× hover.
        rotor_speed_min_radps: lower saturation (rotors never reverse).
        collision_size_m: the collision box around the centre of mass (SPEC §1 decision).
    """

    mass_kg: float = 0.5265
    arm_length_m: float = 0.1
    inertia_kgm2: tuple[float, float, float] = (0.01, 0.01, 0.01)
    # RotorS' default motor constant; with it the hover speed is ≈ 389 rad/s.
    thrust_constant: float = 8.54858e-6
    moment_constant_m: float = 0.016
    rotor_speed_max_radps: float = 620.0
    rotor_speed_min_radps: float = 0.0
    collision_size_m: tuple[float, float, float] = (0.30, 0.30, 0.10)

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * GRAVITY_MPS2

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.thrust_constant * self.rotor_speed_max_radps**2

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def allocation_matrix(params: VehicleParams) -> FloatArray:
    """B of Eq. 2.8: [T, τx, τy, τz]ᵀ = B·u with u = ω² of rotors 0…3.

    Rotors sit at +x (0), +y (1), −x (2), −y (3); 0 and 2 spin so that their reaction torque
    about z is negative.
    """
    ct, cm, arm = params.thrust_constant, params.moment_constant_m, params.arm_length_m
    return np.array(
        [
            [ct, ct, ct, ct],
            [0.0, arm * ct, 0.0, -arm * ct],
            [-arm * ct, 0.0, arm * ct, 0.0],
            [-ct * cm, ct * cm, -ct * cm, ct * cm],
        ]
    )


@dataclass(frozen=True)
class ControllerGains:
    """Attitude gains of the Lee controller, per unit inertia (so ≈ ω_n² and 2ζω_n)."""

    attitude: float = 625.0  # (25 rad/s)²
    rate: float = 45.0  # 2·0.9·25 rad/s


class AccelerationController:
    """Commanded world acceleration → rotor speeds → the wrench the body feels.

    Pure Python floats on the hot path: it runs at the physics rate (240 Hz), where numpy's
    per-call overhead on 3-vectors would cost more than the maths.
    """

    def __init__(
        self,
        params: VehicleParams,
        yaw_rad: float = 0.0,
        gains: ControllerGains | None = None,
        accel_limit_mps2: float = 1.0,
    ) -> None:
        self.params = params
        self.yaw_rad = yaw_rad
        self.gains = gains or ControllerGains()
        self.accel_limit_mps2 = accel_limit_mps2
        b = allocation_matrix(params)
        self._b_pinv = b.T @ np.linalg.inv(b @ b.T)
        self._u_min = params.rotor_speed_min_radps**2
        self._u_max = params.rotor_speed_max_radps**2
        self._b_rows = [tuple(float(v) for v in row) for row in b]
        self._b_pinv_rows = [tuple(float(v) for v in row) for row in self._b_pinv]
        self._u = [0.0] * 4

    def wrench(
        self,
        accel_cmd_world: tuple[float, float, float],
        rotation_world_body: FloatArray | tuple[float, ...],
        angular_velocity_body: tuple[float, float, float],
    ) -> tuple[float, tuple[float, float, float]]:
        """One control update.

        Args:
            accel_cmd_world: commanded acceleration, m/s², {w}; clipped to ±accel_limit.
            rotation_world_body: R_world_body, (3, 3) or its 9 entries row-major; its columns
                are the body axes in {w}.
            angular_velocity_body: ω of {b} relative to {w}, in {b}, rad/s.

        Returns:
            (thrust along body z in N, body torque (τx, τy, τz) in N·m), after rotor saturation.
        """
        p = self.params
        lim = self.accel_limit_mps2
        ax = min(max(accel_cmd_world[0], -lim), lim)
        ay = min(max(accel_cmd_world[1], -lim), lim)
        az = min(max(accel_cmd_world[2], -lim), lim)
        m = p.mass_kg
        fx, fy, fz = m * ax, m * ay, m * (az + GRAVITY_MPS2)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
            float(v) for v in np.asarray(rotation_world_body, dtype=np.float64).reshape(9)
        )
        # Collective thrust: the desired force projected on the current body z (Lee et al.).
        thrust = fx * r02 + fy * r12 + fz * r22
        # Desired attitude Rd = [b1 b2 b3]: body z along the force, body x as close to the held
        # yaw as possible.
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3x, b3y, b3z = fx / fn, fy / fn, fz / fn
        c1x, c1y = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        b2x, b2y, b2z = -b3z * c1y, b3z * c1x, b3x * c1y - b3y * c1x  # b3 × c1
        n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
        # e_R = ½ vee(Rdᵀ R − Rᵀ Rd); with M = Rdᵀ R, M_ij = b_i · (column j of R).
        m01 = b1x * r01 + b1y * r11 + b1z * r21
        m02 = b1x * r02 + b1y * r12 + b1z * r22
        m10 = b2x * r00 + b2y * r10 + b2z * r20
        m12 = b2x * r02 + b2y * r12 + b2z * r22
        m20 = b3x * r00 + b3y * r10 + b3z * r20
        m21 = b3x * r01 + b3y * r11 + b3z * r21
        erx, ery, erz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
        wx, wy, wz = angular_velocity_body
        ix, iy, iz = p.inertia_kgm2
        g = self.gains
        tx = ix * (-g.attitude * erx - g.rate * wx) + (iz - iy) * wy * wz
        ty = iy * (-g.attitude * ery - g.rate * wy) + (ix - iz) * wz * wx
        tz = iz * (-g.attitude * erz - g.rate * wz) + (iy - ix) * wx * wy
        # u = Bᵀ(BBᵀ)⁻¹τ (Eq. 2.7), saturated, then the wrench those rotor speeds really give.
        # Written out: at 240 Hz the generator expressions this replaces were a fifth of a
        # tunnel step (docs/benchmarks.md); the sums are the same, term by term, in order.
        lo, hi = self._u_min, self._u_max
        u = [
            min(max(r0 * thrust + r1 * tx + r2 * ty + r3 * tz, lo), hi)
            for r0, r1, r2, r3 in self._b_pinv_rows
        ]
        self._u = u
        u0, u1, u2, u3 = u
        t, tx, ty, tz = (r0 * u0 + r1 * u1 + r2 * u2 + r3 * u3 for r0, r1, r2, r3 in self._b_rows)
        return t, (tx, ty, tz)

    @property
    def rotor_speeds_radps(self) -> FloatArray:
        """(4,) the rotor speeds of the last update, rad/s."""
        return np.sqrt(np.asarray(self._u))
