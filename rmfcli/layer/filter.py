"""A safety filter on the LiDAR features: the nearest commanded acceleration that can still stop.

A learned policy flies well on average and badly at the tail: in a 1.5 m tunnel one leg in ten
ends against the wall (docs/training.md). The filter bounds that tail with what the policy
itself sees — the N·K bin distances of ``s_pc`` and the velocity of the observation — and
nothing else, so it runs on the real RMF as it runs here.

Each near bin j (range d_j, centre direction n_j, {b}; the RMF holds yaw 0, so {b} and {w}
differ by the small tilt only) allows an approach speed that braking at ``brake_mps2`` can
still cancel before ``stop_distance_m``:

    u_j = sqrt(2 · b · (d_j − d_stop))          for d_j ≥ d_stop,
    u_j = −recede_gain · (d_stop − d_j)         inside it (back off, gently).

The velocity one response time τ after the command, v + a·τ, must respect every bound:
n_jᵀ a ≤ (u_j − n_jᵀ v) / τ. The filtered action is the acceleration nearest the controller's
that meets these half-spaces and the box [−a_max, a_max]³ — a small QP, solved by Hildreth's
dual coordinate ascent (exact in the limit, a few dozen sweeps here). Where the bounds
contradict each other (walls on all sides nearer than d_stop) the iteration cap leaves the
nearest compromise, clipped to the box: the filter never makes an action non-finite.

**Decision — where in its bin an obstacle lies.** A bin holds only its nearest range, not its
direction. Its centre is the natural guess, and wrong for a wall beside the RMF: in a 1 m
passage the 45°–90° bin's nearest return is at 90° (straight to the side), but its centre at
67.5° makes the wall look 38 % ahead — the bounds of both side walls then add up to "back off"
and the RMF stalls between them. The nearest point of a surface that runs on into a
neighbouring bin lies at the shared edge when that neighbour is as near or nearer, so on each
axis (azimuth, elevation) a bin takes the angle of the edge it shares with a neighbour within
``edge_tolerance`` of its own range and nearer than its neighbour on the other side
(``edges``); a bin whose neighbours are farther, or alike on both sides — a column, a wall
faced head-on — keeps its centre. Where the guess is wrong (a column
at a bin's centre beside a nearer wall) the direction is off by half a bin, and the bound on
approaching it loosens by 1/cos(22.5°) = 8 % at eight sectors.

**Decision — roofs and floors.** The band (±22.5° for the thesis layout) sees a roof or a floor
only obliquely, nearest at the band's outer edge; taken at the bin's direction, a roof 0.2 m
above the RMF reads as eight walls 0.5 m away all round it, and every horizontal move is
refused (the RMF stalled under pipes and drift roofs of the confined suite this way). Where an
outer stack's bin is nearer than the bin inside it in the same sector (``surfaces``) the
surface runs on beyond the band: the two returns, at the edges where each bin's minimum lies,
span a line in the sector's vertical plane, and the foot of the perpendicular from the LiDAR
to that line is the surface's nearest point — straight above for a flat roof, at the true
height. A bin whose inner neighbour is more than ``surface_ratio`` times as far (a lone pipe in
an otherwise open band) is no surface, and keeps its edge direction. A bound whose direction
is vertical stops at ``stop_distance_vertical_m`` (the RMF is 0.10 m tall, 0.30 m wide),
blended by the direction's squared vertical component in between.

**Decision — a return must persist.** Mist and spurious returns come and go from one scan to
the next; rock stays. A bin's range is taken as the larger of this scan's and the previous
scan's less the distance the RMF can close in one decision (``|v| · decision_period_s``), so a
single-scan return nearer than the stop distance no longer flings the RMF back (``persist``),
while a real obstacle bounds one decision later at most. This makes the filter stateful:
``reset()`` between episodes.

**Decision — the blind cone.** Above and below the band the LiDAR sees nothing, and a roof
seen only at the band's edge is far in range but near in height: climbing at 1 m/s under a
vaulted roof, the RMF met the roof before any bin was within ``influence_m`` (a random
pilot behind the filter hit the roof in most tunnels within 3 s). Every surface that reaches
the band's upper edge in some sector is at least that edge ray's height above the LiDAR, and a
bin's nearest return lies at or inside its edge ray's, so min over the top stack of
d·sin(elevation_max) is a lower bound on the height of any such roof (``blind_cone``); the
climb is bounded by it as by a bin straight up, with its own stop distance
(``blind_stop_m``, the RMF being 0.10 m tall) and no push back (it is inferred, not seen). The
same holds for floors below the bottom stack. Exact for a flat roof; what it cannot bound is a
thing wholly inside the cone (a pipe straight overhead, narrower than the cone at its height),
written down in docs/flying.md.

**Decision — the vehicle's own limit.** The Lee controller reaches a new acceleration by
tilting; a command that reverses its horizontal part from one decision to the next asks for
torques that saturate the rotors, and the collective thrust the saturated rotors give is not
the one asked for: behind a random pilot the RMF kept climbing at +0.7 m/s² while the filter
commanded −1 (measured, docs/flying.md). The filtered action therefore moves at most
``slew_mps2`` per axis per decision from the last one, and the QP's box is that window: the
braking the bounds assume (``brake_mps2`` = half of a_max) is then what the vehicle delivers.

Why d_stop is well outside the RMF's 0.15 m half-width: the LiDAR drops returns nearer than
its minimum range (0.3 m for the Ouster profiles), so a wall closer than that vanishes from
``s_pc``; the filter must act before the RMF gets there.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError
from rmfcli.features import (
    OBS_FEATURES_START,
    OBS_NEG_VELOCITY,
    BinGeometry,
    FeatureParams,
    bin_directions,
)

# The on/off settings of ``SafetyParams``; every other one is a positive number.
_SWITCHES = ("edges", "surfaces", "persist", "blind_cone")


@dataclass(frozen=True)
class SafetyParams:
    """Settings of the safety filter (module docstring).

    Attributes:
        stop_distance_m: bin range at which the approach speed must be zero, metres from the
            LiDAR (the RMF's centre).
        brake_mps2: deceleration the allowed approach speed assumes, m/s² (below a_max, so
            braking leaves authority to steer).
        response_s: time from a command to the velocity it asks for, seconds (one decision
            period plus the vehicle's lag).
        influence_m: bins farther than this bound nothing, metres.
        recede_gain: speed away from a bin per metre inside ``stop_distance_m``, 1/s.
        sweeps: Hildreth iterations over all bounds.
        edges: a bin whose neighbour is as near takes the shared edge's direction (module
            docstring); False: every bin its centre.
        edge_tolerance: "as near": within this fraction of the bin's own range.
        surfaces: an outer stack's bin nearer than the one inside it is a roof or a floor
            running on beyond the band (module docstring); False: the band's edge direction.
        surface_ratio: the inner bin may be at most this many times as far for that.
        stop_distance_vertical_m: the stop distance of a bound straight up or down, metres.
        persist: a bin's range is the larger of this and the previous observation's
            (less the closing distance of one decision: the policy's decision period at the
            measured speed); False: this observation alone.
        blind_cone: bound the climb and the descent by the height up to which the band's
            outer edge sees nothing (module docstring); False: only what the bins bound.
        blind_stop_m: the stop distance of those two bounds, metres from the LiDAR (no
            recede: they are inferred, not seen).
        slew_mps2: the most the filtered acceleration changes per axis from one decision to
            the next, m/s² (module docstring, "the vehicle's own limit").
    """

    stop_distance_m: float = 0.5
    brake_mps2: float = 0.5
    response_s: float = 0.2
    influence_m: float = 2.0
    recede_gain: float = 1.0
    sweeps: int = 30
    edges: bool = True
    edge_tolerance: float = 0.05
    surfaces: bool = True
    surface_ratio: float = 4.0
    stop_distance_vertical_m: float = 0.35
    persist: bool = True
    blind_cone: bool = True
    blind_stop_m: float = 0.15
    slew_mps2: float = 0.5

    def __post_init__(self) -> None:
        for name in _SWITCHES:
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(
                    f"safety filter: {name} must be true or false, got {getattr(self, name)!r}"
                )
        for f in fields(self):
            if f.name in _SWITCHES:
                continue
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ConfigError(
                    f"safety filter: {f.name} must be a positive number, got {value!r}"
                )
        if not isinstance(self.sweeps, int) or isinstance(self.sweeps, bool):
            raise ConfigError(f"safety filter: sweeps must be an integer, got {self.sweeps!r}")
        if self.surface_ratio <= 1.0:
            raise ConfigError(
                f"safety filter: surface_ratio must exceed 1, got {self.surface_ratio!r}"
            )
        if self.influence_m <= self.stop_distance_m:
            raise ConfigError(
                f"safety filter: influence_m ({self.influence_m}) must exceed stop_distance_m "
                f"({self.stop_distance_m})"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SafetyParams:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"safety filter: unknown setting(s) {', '.join(unknown)}")
        return cls(**data)


class SafetyFilter:
    """Maps (observation, action) to the nearest safe action (module docstring).

    Stateful when ``params.persist``: it keeps the previous observation's bins, so call
    ``reset()`` at the start of every episode."""

    def __init__(
        self,
        features: FeatureParams,
        params: SafetyParams | None = None,
        *,
        decision_period_s: float = 0.1,
        accel_limit_mps2: float = 1.0,
    ) -> None:
        """``decision_period_s``, seconds, and ``accel_limit_mps2``, m/s² per axis: the
        policy's decision period and action box (``rmfcli.layer.settings.PilotLimits``), not
        settings of the filter's own."""
        self.features = features
        self.params = params or SafetyParams()
        self.decision_period_s = decision_period_s
        self.accel_limit_mps2 = accel_limit_mps2
        self._directions = bin_directions(features)  # (N·K, 3) unit, {b}
        self._geometry = BinGeometry(features)
        self._previous: npt.NDArray[np.float64] | None = None
        self._last_action: npt.NDArray[np.float64] | None = None

    def reset(self) -> None:
        """Forgets the previous observation and action (a new episode)."""
        self._previous = None
        self._last_action = None

    def ranges(
        self,
        observation: npt.NDArray[np.floating[Any]],
        previous: npt.NDArray[np.float64] | None = None,
    ) -> npt.NDArray[np.float64]:
        """(N·K,) the bin ranges the bounds use, metres: the observation's, or with
        ``previous`` (the last observation's bins) the persistent ones (module docstring)."""
        obs = np.asarray(observation, dtype=np.float64).reshape(-1)
        ranges = obs[OBS_FEATURES_START : OBS_FEATURES_START + self.features.size]
        if previous is None or not self.params.persist:
            return ranges
        closing_m = float(np.linalg.norm(obs[OBS_NEG_VELOCITY])) * self.decision_period_s
        return np.fmax(ranges, previous - closing_m)

    def bounds(
        self,
        observation: npt.NDArray[np.floating[Any]],
        previous: npt.NDArray[np.float64] | None = None,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The active half-spaces nᵀa ≤ c of one observation: (J, 3) normals, (J,) limits m/s².
        ``previous``: the last observation's bin ranges (``ranges``), when persistence is on."""
        p = self.params
        obs = np.asarray(observation, dtype=np.float64).reshape(-1)
        velocity = -obs[OBS_NEG_VELOCITY]
        ranges = self.ranges(obs, previous)
        near = np.isfinite(ranges) & (ranges < p.influence_m)
        n = self._directions[near]
        d = ranges[near]
        if p.edges and len(d):
            finite = np.where(np.isfinite(ranges), ranges, np.inf)
            n, bounding = _directions(self._geometry, finite, near, p.edge_tolerance)
            if p.surfaces:
                n, d = _surfaces(
                    self._geometry, finite, near, n, d, p.edge_tolerance, p.surface_ratio
                )
            n, d = n[bounding], d[bounding]
        # The stop distance shrinks towards the vertical: the RMF is flatter than it is wide.
        stop = p.stop_distance_m + (p.stop_distance_vertical_m - p.stop_distance_m) * n[:, 2] ** 2
        allowed = np.where(
            d >= stop,
            np.sqrt(2.0 * p.brake_mps2 * np.maximum(d - stop, 0.0)),
            -p.recede_gain * (stop - d),
        )
        if p.blind_cone:
            up, down = _clear_heights(self._geometry, ranges, self.features.max_range_m)
            n = np.vstack([n, [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
            heights = np.array([up, down]) - p.blind_stop_m
            allowed = np.concatenate(
                [allowed, np.sqrt(2.0 * p.brake_mps2 * np.maximum(heights, 0.0))]
            )
        return n, (allowed - n @ velocity) / p.response_s

    def __call__(
        self, observation: npt.NDArray[np.floating[Any]], action: npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float32]:
        """(3,) the filtered acceleration, m/s², {w}, for one (6 + N·K,) observation."""
        p = self.params
        a_max = self.accel_limit_mps2
        lo, hi = np.full(3, -a_max), np.full(3, a_max)
        if self._last_action is not None:
            lo = np.maximum(lo, self._last_action - p.slew_mps2)
            hi = np.minimum(hi, self._last_action + p.slew_mps2)
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), lo, hi)
        n, c = self.bounds(observation, self._previous)
        self._previous = self.ranges(observation).copy()  # this scan's own bins, for the next call
        if len(c) == 0 or np.all(n @ a <= c):
            self._last_action = a
            return a.astype(np.float32)
        # The box as six more half-spaces, so the projection respects it too.
        eye = np.eye(3)
        normals = np.vstack([n, eye, -eye])
        limits = np.concatenate([c, hi, -lo])
        safe = np.clip(_project(a, normals, limits, p.sweeps), lo, hi)
        self._last_action = safe
        return safe.astype(np.float32)


def _clear_heights(
    geometry: BinGeometry, ranges: npt.NDArray[np.float64], max_range_m: float
) -> tuple[float, float]:
    """Metres above and below the LiDAR up to which no surface that reaches the band's
    outer edge can lie (module docstring, "the blind cone"): the nearest height at which
    the top (bottom) stack's returns meet that edge. A bin's range is its nearest return,
    at or inside the edge ray's, so the height is a lower bound."""
    clean = np.where(np.isfinite(ranges), ranges, max_range_m)
    up = float(np.min(clean[geometry.stack == 0])) * math.sin(geometry.top_rad)
    down = float(np.min(clean[geometry.stack == geometry.stacks - 1])) * math.sin(
        -geometry.bottom_rad
    )
    # A band that does not reach above (below) the level sees no roof (floor) at all.
    return max(up, 0.0), max(down, 0.0)


def _directions(
    geometry: BinGeometry,
    ranges: npt.NDArray[np.float64],
    near: npt.NDArray[np.bool_],
    tolerance: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """(J, 3) unit directions of the ``near`` bins — on each axis the edge shared with the
    one neighbour that is as near as the bin and nearer than the other, else the centre —
    and (J,) which of them bound anything: a bin whose surface runs on into a strictly
    nearer bin above or below it is that bin's surface, and the nearer bin's bound along
    the same azimuth is the tighter one (kept, it would only tilt the bounds of two facing
    walls into a push up or down)."""
    d = ranges[near]
    az, _ = _choose(geometry.azimuth[near], geometry.az_neighbours[near], ranges, d, tolerance)
    el, nearer = _choose(
        geometry.elevation[near], geometry.el_neighbours[near], ranges, d, tolerance
    )
    unit = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    return unit, ~nearer


def _surfaces(
    geometry: BinGeometry,
    ranges: npt.NDArray[np.float64],
    near: npt.NDArray[np.bool_],
    unit: npt.NDArray[np.float64],
    d: npt.NDArray[np.float64],
    tolerance: float,
    ratio: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The ``near`` bins' (J, 3) directions and (J,) distances with every roof or floor
    bin's replaced by the nearest point of the line through its two returns (module
    docstring); the other bins' as given."""
    idx = np.flatnonzero(near)
    inner = geometry.inner[idx]
    d_in = np.where(inner >= 0, ranges[np.maximum(inner, 0)], np.inf)
    surface = geometry.outer[idx] & (d_in > d * (1.0 + tolerance)) & (d_in <= ratio * d)
    if not surface.any():
        return unit, d
    rows = idx[surface]
    # The sector's vertical plane: h along the bin's azimuth, z up.
    e_out, e_in = geometry.outer_edge[rows], geometry.shared_edge[rows]
    p_out = np.stack([d[surface] * np.cos(e_out), d[surface] * np.sin(e_out)], axis=1)
    p_in = np.stack([d_in[surface] * np.cos(e_in), d_in[surface] * np.sin(e_in)], axis=1)
    t = p_out - p_in
    s = -np.einsum("ij,ij->i", p_in, t) / np.einsum("ij,ij->i", t, t)
    # The foot lies beyond the outer return where the surface runs on past the band; where
    # it does not, the outer return is itself the nearest point.
    foot = np.where((s > 1.0)[:, None], p_in + s[:, None] * t, p_out)
    h = np.maximum(foot[:, 0], 0.0)  # beyond the vertical: the point straight above/below
    z = foot[:, 1]
    dist = np.hypot(h, z)
    el = np.arctan2(z, h)
    u = unit[surface]
    az = np.arctan2(u[:, 1], u[:, 0])
    unit, d = unit.copy(), d.copy()
    unit[surface] = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    d[surface] = dist
    return unit, d


def _choose(
    angles: npt.NDArray[np.float64],
    neighbours: npt.NDArray[np.int64],
    ranges: npt.NDArray[np.float64],
    d: npt.NDArray[np.float64],
    tolerance: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """The angle on one axis (``_BinGeometry.directions``), and whether the neighbour across
    the chosen edge is strictly nearer than the bin."""
    nb = np.where(neighbours >= 0, ranges[np.maximum(neighbours, 0)], np.inf)
    lower, upper = nb[:, 0], nb[:, 1]
    as_near = d * (1.0 + tolerance)
    to_lower = (lower <= as_near) & (lower < upper * (1.0 - tolerance))
    to_upper = (upper <= as_near) & (upper < lower * (1.0 - tolerance))
    angle = np.where(to_lower, angles[:, 1], np.where(to_upper, angles[:, 2], angles[:, 0]))
    nearer = (to_lower & (lower < d)) | (to_upper & (upper < d))
    return angle, nearer


def _project(
    x0: npt.NDArray[np.float64],
    normals: npt.NDArray[np.float64],
    limits: npt.NDArray[np.float64],
    sweeps: int,
) -> npt.NDArray[np.float64]:
    """(3,) the point nearest ``x0`` with ``normals @ x <= limits``: Hildreth's dual
    coordinate ascent. Plain floats: on 3-vectors numpy's per-call cost is the whole cost."""
    x0_, x1, x2 = (float(v) for v in x0)
    rows = [(*map(float, n), float(c)) for n, c in zip(normals, limits, strict=True)]
    inv = [1.0 / (n0 * n0 + n1 * n1 + n2 * n2) for n0, n1, n2, _ in rows]
    lam = [0.0] * len(rows)
    for _ in range(sweeps):
        for j, (n0, n1, n2, c) in enumerate(rows):
            new = max(0.0, lam[j] + (n0 * x0_ + n1 * x1 + n2 * x2 - c) * inv[j])
            step = new - lam[j]
            if step:
                x0_, x1, x2 = x0_ - step * n0, x1 - step * n1, x2 - step * n2
                lam[j] = new
    return np.array([x0_, x1, x2])
