"""The LiDAR-bin safety filter: the nearest action that can still stop, checked against an
independent QP solver and in flight."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from policy_fixtures import oa_metadata
from scipy.optimize import minimize

from rmfcli.errors import ConfigError
from rmfcli.features import FeatureParams, bin_directions
from rmfcli.flight import Controller
from rmfcli.layer.filter import SafetyFilter, SafetyParams
from rmfcli.layer.pilot import FilteredController
from rmfcli.layer.settings import LayerSettings

FEATURES = FeatureParams()


def observation(velocity: tuple[float, float, float], ranges: dict[int, float]) -> np.ndarray:
    s_pc = np.full(FEATURES.size, 20.0)
    for j, d in ranges.items():
        s_pc[j] = d
    return np.concatenate([[5.0, 0.0, 0.0], -np.asarray(velocity), s_pc]).astype(np.float32)


def test_free_space_leaves_the_action_alone() -> None:
    f = SafetyFilter(FEATURES)
    action = np.array([0.7, -0.2, 0.1], dtype=np.float32)
    np.testing.assert_array_equal(f(observation((1.0, 0.0, 0.0), {}), action), action)


def test_a_wall_ahead_turns_full_throttle_into_braking() -> None:
    f = SafetyFilter(FEATURES)
    ahead = bin_directions(FEATURES)
    # Sector 0 spans azimuth 0–45°; its middle stack looks level: a wall 0.7 m away there.
    j = 0 * FEATURES.stacks + 1
    obs = observation((0.5, 0.0, 0.0), {j: 0.7})
    out = f(obs, np.array([1.0, 0.0, 0.0]))
    p = f.params
    allowed = np.sqrt(2 * p.brake_mps2 * (0.7 - p.stop_distance_m))
    v_next = np.array([0.5, 0.0, 0.0]) + p.response_s * out
    assert v_next @ ahead[j] <= allowed + 1e-6
    assert out @ ahead[j] < 0.0  # it now brakes along the bin


def test_inside_the_stop_distance_it_backs_off() -> None:
    f = SafetyFilter(FEATURES)
    j = 4 * FEATURES.stacks + 1  # sector 4: behind (azimuth 180–225°)
    out = f(observation((0.0, 0.0, 0.0), {j: 0.32}), np.zeros(3))
    assert out @ bin_directions(FEATURES)[j] < -0.1


def exact_projection(x0: np.ndarray, normals: np.ndarray, limits: np.ndarray) -> np.ndarray | None:
    """The point nearest ``x0`` with ``normals @ x <= limits`` in 3-D, by enumerating active
    sets of up to three constraints (the KKT point of each, kept if feasible with λ ≥ 0); None
    where the set is empty. Independent of the filter's iteration, and of any library's
    floating-point path: each candidate is a 3 × 3 solve at most."""
    best: np.ndarray | None = None
    tol = 1e-9
    rows = range(len(limits))
    for size in range(4):
        for active in itertools.combinations(rows, size):
            a = normals[list(active)]
            b = limits[list(active)]
            if size == 0:
                x, lam = x0.copy(), np.zeros(0)
            else:
                gram = a @ a.T
                if abs(np.linalg.det(gram)) < 1e-12:
                    continue
                lam = np.linalg.solve(gram, a @ x0 - b)
                x = x0 - a.T @ lam
            if np.any(lam < -tol) or np.any(normals @ x > limits + 1e-7):
                continue
            if best is None or np.sum((x - x0) ** 2) < np.sum((best - x0) ** 2) - 1e-12:
                best = x
    return best


def test_matches_an_independent_qp_solver() -> None:
    """On random feasible cases the filter's action is the QP's minimiser, found exactly by
    active-set enumeration. Each case is a fresh filter's first decision: the filter is
    stateful (returns persist a scan), and a case's answer must not depend on which cases
    came before it."""
    rng = np.random.default_rng(3)
    params = SafetyParams(sweeps=400)
    checked = 0
    for _ in range(60):
        near = rng.choice(FEATURES.size, size=rng.integers(1, 4), replace=False)
        obs = observation(
            tuple(rng.uniform(-0.6, 0.6, 3)), {int(j): float(rng.uniform(0.6, 1.8)) for j in near}
        )
        action = rng.uniform(-1.0, 1.0, 3)
        f = SafetyFilter(FEATURES, params)
        n, c = f.bounds(obs)
        eye = np.eye(3)
        ref = exact_projection(
            action, np.vstack([n, eye, -eye]), np.concatenate([c, np.full(6, 1.0)])
        )
        if ref is None:
            continue  # infeasible within the box: no unique reference
        np.testing.assert_allclose(f(obs, action), ref, atol=2e-3)
        checked += 1
    assert checked >= 40


def test_the_reference_solver_agrees_with_slsqp_where_both_answer() -> None:
    """The enumeration itself checked against SciPy on well-posed boxes (no filter involved)."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        normals = rng.normal(size=(3, 3))
        limits = rng.uniform(0.1, 1.0, 3)
        x0 = rng.uniform(-2.0, 2.0, 3)
        ours = exact_projection(x0, normals, limits)
        assert ours is not None  # x = 0 is always feasible here
        ref = minimize(
            lambda a, x0=x0: np.sum((a - x0) ** 2),
            np.zeros(3),
            jac=lambda a, x0=x0: 2 * (a - x0),
            constraints=[{"type": "ineq", "fun": lambda a, n=normals, c=limits: c - n @ a}],
            method="SLSQP",
            options={"ftol": 1e-12, "maxiter": 500},
        )
        if ref.success:
            np.testing.assert_allclose(ours, ref.x, atol=1e-4)


def test_output_is_finite_and_boxed_even_when_boxed_in() -> None:
    f = SafetyFilter(FEATURES)
    walls = {j: 0.31 for j in range(FEATURES.size)}  # nearer than d_stop on every side
    out = f(observation((1.0, -1.0, 0.5), walls), np.array([1.0, 1.0, 1.0]))
    assert np.isfinite(out).all() and np.all(np.abs(out) <= 1.0)


@pytest.mark.parametrize(
    "bad", [{"stop_distance_m": 0.0}, {"brake_mps2": float("nan")}, {"influence_m": 0.3}]
)
def test_bad_settings_are_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        SafetyParams.from_dict(bad)
    with pytest.raises(ConfigError, match="unknown"):
        SafetyParams.from_dict({"stop_m": 1.0})


def test_the_filter_keeps_a_field_off_a_wall_it_would_hit() -> None:
    """A goal straight through a wall: the field alone crashes into it (its repulsion is too
    weak at 1 m/s), the filtered field stops short."""
    from rmfcli.controllers import GoalSeekingController
    from rmfcli.flight import fly_episode
    from rmfcli.sim.env import RmfEnv
    from rmfcli.sim.world import Box, World

    wall = Box(center=(3.0, 0.0, 2.0), size=(0.4, 6.0, 4.0))
    world = World(
        name="wall",
        obstacles=(wall,),
        floor_size=(20.0, 20.0),
        spawn=(0.0, 0.0, 1.5),
        waypoints=((6.0, 0.0, 1.5),),
    )
    results = {}
    controllers: dict[str, Controller] = {
        "bare": GoalSeekingController(),
        "filtered": FilteredController(GoalSeekingController(), FEATURES, LayerSettings()),
    }
    for name, controller in controllers.items():
        env = RmfEnv(world=world, spawn_jitter_m=0.0, episode_s=20.0)
        results[name] = fly_episode(env, controller, seed=0)
        env.close()
    assert results["bare"].collision
    assert not results["filtered"].collision
    assert results["filtered"].min_clearance_m > 0.3


class _FullThrottle(torch.nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.ones(obs.shape[0], 3)


def test_a_policy_trained_behind_the_filter_flies_behind_it(tmp_path: Path) -> None:
    from rmfcli.evaluate import controller_spec
    from rmfcli.rl.policy_file import save_policy

    module = torch.jit.script(_FullThrottle().eval())
    path = save_policy(
        module, oa_metadata(safety_filter={"stop_distance_m": 0.6}), tmp_path / "p.pt"
    )
    wall = observation((0.5, 0.0, 0.0), {0 * FEATURES.stacks + 1: 0.7})
    auto = controller_spec(path, None)
    assert auto.layer is not None and auto.layer.filter.stop_distance_m == 0.6
    assert auto.make()(wall)[0] < 0.0  # braking, not the network's full throttle
    off = controller_spec(path, None, safety_filter="off")
    assert off.layer is None
    np.testing.assert_array_equal(off.make()(wall), np.ones(3, dtype=np.float32))


def test_baselines_fly_bare_unless_asked(tmp_path: Path) -> None:
    from rmfcli.evaluate import controller_spec

    assert controller_spec(None, "potential-field").layer is None
    assert controller_spec(None, "potential-field", safety_filter="on").layer == LayerSettings()
    with pytest.raises(ConfigError, match="safety filter mode"):
        controller_spec(None, "potential-field", safety_filter="maybe")


@pytest.mark.parametrize(
    "bad", ["on", {"stop_distance_m": -1.0}, {"sweeps": 2.5}, {"unknown_setting": 1.0}]
)
def test_policy_files_with_bad_filter_settings_are_refused(tmp_path: Path, bad: Any) -> None:
    from rmfcli.errors import PolicyError
    from rmfcli.rl.policy_file import load_policy, save_policy

    module = torch.jit.script(_FullThrottle().eval())
    path = save_policy(module, oa_metadata(safety_filter=bad), tmp_path / "p.pt")
    with pytest.raises(PolicyError, match="safety"):
        load_policy(path)


def _corridor_observation(half_width_m: float, speed_mps: float) -> np.ndarray:
    """The RMF flying along +x between two walls at y = ±half_width, seen as s_pc."""
    from rmfcli.features import pointcloud_features

    x, z = np.meshgrid(np.linspace(-6, 6, 481), np.linspace(-1.5, 1.5, 61))
    walls = [np.stack([x.ravel(), np.full(x.size, side * half_width_m), z.ravel()], axis=1)
             for side in (-1.0, 1.0)]  # fmt: skip
    s_pc = pointcloud_features(np.concatenate(walls), FEATURES)
    return np.concatenate([[5.0, 0.0, 0.0], [-speed_mps, 0.0, 0.0], s_pc]).astype(np.float32)


def test_side_walls_do_not_read_as_walls_ahead() -> None:
    """Between two walls 0.96 m apart a bin's centre puts each wall 22.5° ahead of where it is,
    and the two bounds add up to backing off: the stall of docs/training.md. The shared edge's
    direction lets the RMF fly on along the passage."""
    obs = _corridor_observation(0.48, 0.3)
    forward = np.array([1.0, 0.0, 0.0], dtype=np.float32)
    centres = SafetyFilter(FEATURES, SafetyParams(edges=False))(obs, forward)
    edges = SafetyFilter(FEATURES)(obs, forward)
    assert centres[0] < 0.0 and centres[2] < -0.5  # pushed back, and down
    # On along it, level; sideways only the compromise of two walls both inside the stop
    # distance (0.48 < 0.5 m: each asks to back off from it).
    assert edges[0] > 0.5 and abs(edges[2]) < 1e-6 and abs(edges[1]) <= 0.15


def test_an_obstacle_faced_head_on_still_brakes_with_edges() -> None:
    """A wall across the passage ahead: every bin facing it keeps a bound along its centre."""
    from rmfcli.features import pointcloud_features

    y, z = np.meshgrid(np.linspace(-3, 3, 241), np.linspace(-1.5, 1.5, 61))
    wall = np.stack([np.full(y.size, 0.8), y.ravel(), z.ravel()], axis=1)
    s_pc = pointcloud_features(wall, FEATURES)
    obs = np.concatenate([[5.0, 0.0, 0.0], [-0.8, 0.0, 0.0], s_pc]).astype(np.float32)
    out = SafetyFilter(FEATURES)(obs, np.array([1.0, 0.0, 0.0], dtype=np.float32))
    assert out[0] < -0.5  # braking hard: 0.8 m/s with 0.3 m left before the stop distance


def _roof_observation(height_m: float, velocity: tuple[float, float, float]) -> np.ndarray:
    """A flat roof ``height_m`` above the LiDAR, seen by the thesis band (±22.5°)."""
    from rmfcli.features import pointcloud_features

    x, y = np.meshgrid(np.linspace(-8, 8, 641), np.linspace(-8, 8, 641))
    roof = np.stack([x.ravel(), y.ravel(), np.full(x.size, height_m)], axis=1)
    s_pc = pointcloud_features(roof, FEATURES)
    return np.concatenate([[5.0, 0.0, 0.0], -np.asarray(velocity), s_pc]).astype(np.float32)


def test_a_roof_just_above_does_not_read_as_walls_all_round() -> None:
    """0.18 m under a roof the top stack reads 0.47 m in all eight sectors. Taken along the
    bins, that is eight walls inside the stop distance and every horizontal move is refused (the
    stall under pipes and drift roofs); the line through each sector's two returns puts the
    roof straight above, at its height, and the RMF flies on level."""
    obs = _roof_observation(0.18, (0.0, 0.0, 0.0))
    assert obs[6:].reshape(8, 3)[:, 0].max() < 0.5  # the top stack sees the roof close
    forward = np.array([1.0, 0.0, 0.0], dtype=np.float32)
    along_bins = SafetyFilter(FEATURES, SafetyParams(surfaces=False))(obs, forward)
    as_surface = SafetyFilter(FEATURES)(obs, forward)
    assert along_bins[0] < 0.2  # forward refused
    assert as_surface[0] > 0.9  # forward allowed
    # Up is refused: the roof is 0.18 m away, inside the vertical stop distance (0.35 m).
    up = SafetyFilter(FEATURES)(obs, np.array([0.0, 0.0, 1.0], dtype=np.float32))
    assert up[2] < 0.0


def test_a_roof_farther_than_the_vertical_stop_distance_lets_the_rmf_climb_slowly() -> None:
    f = SafetyFilter(FEATURES)
    params = f.params
    n, c = f.bounds(_roof_observation(0.5, (0.0, 0.0, 0.0)))
    vertical = n[:, 2] > 0.99
    assert vertical.any()
    # Hovering, the tightest bound is allowed speed / response time, for the roof's true
    # distance (the blind cone's bound up is looser: it stops at blind_stop_m).
    allowed = np.sqrt(2 * params.brake_mps2 * (0.5 - params.stop_distance_vertical_m))
    np.testing.assert_allclose(c[vertical].min(), allowed / params.response_s, rtol=0.05)


def test_a_roof_beyond_the_influence_radius_still_bounds_the_climb() -> None:
    """0.9 m under a flat roof the top stack reads 0.9 / sin 22.5° ≈ 2.4 m, beyond
    influence_m: no bin bounds anything, yet climbing at 1 m/s the RMF needs about 1 m to
    stop. The blind cone bounds the climb by the height the band's edge has seen clear."""
    climbing = _roof_observation(0.9, (0.0, 0.0, 1.0))
    assert climbing[6:].reshape(8, 3)[:, 0].min() > SafetyParams().influence_m
    up = np.array([0.0, 0.0, 1.0], dtype=np.float32)
    blind = SafetyFilter(FEATURES, SafetyParams(blind_cone=False))(climbing, up)
    cone = SafetyFilter(FEATURES)(climbing, up)
    assert blind[2] == 1.0  # nothing seen: full climb
    assert cone[2] < 0.0  # braking: 1 m/s is more than the roof 1.2 m up allows
    p = SafetyParams()
    allowed = np.sqrt(2 * p.brake_mps2 * (0.9 - p.blind_stop_m))
    assert 1.0 + p.response_s * cone[2] <= allowed + 0.05
    # Level flight under the same roof is left alone.
    level = _roof_observation(0.9, (1.0, 0.0, 0.0))
    forward = np.array([1.0, 0.0, 0.0], dtype=np.float32)
    np.testing.assert_allclose(SafetyFilter(FEATURES)(level, forward), forward)


def test_the_filtered_action_moves_at_most_the_slew_per_decision() -> None:
    """A pilot that reverses its command every decision: the output follows within
    ``slew_mps2`` per axis, the vehicle's own limit (rotor saturation on a tilt reversal)."""
    f = SafetyFilter(FEATURES)
    obs = observation((0.0, 0.0, 0.0), {})
    out = [f(obs, np.full(3, 1.0 if i % 2 else -1.0)) for i in range(12)]
    steps = np.abs(np.diff(np.array(out), axis=0))
    assert steps.max() <= f.params.slew_mps2 + 1e-6
    f.reset()  # a new episode: the first command is free
    np.testing.assert_allclose(f(obs, np.full(3, 1.0)), np.ones(3))


def test_a_single_scan_return_does_not_fling_the_rmf_back() -> None:
    """Mist: a return 0.35 m ahead in one scan and gone in the next was not there the scan
    before, so the persistent range ignores it; rock that stays bounds from its second scan."""
    j = 0 * FEATURES.stacks + 1
    forward = np.array([0.5, 0.0, 0.0], dtype=np.float32)
    clear = observation((0.3, 0.0, 0.0), {})
    mist = observation((0.3, 0.0, 0.0), {j: 0.35})
    f = SafetyFilter(FEATURES)
    f(clear, forward)
    np.testing.assert_allclose(f(mist, forward), forward)
    f.reset()  # a new episode: nothing remembered, so the first scan is trusted
    assert f(mist, forward) @ bin_directions(FEATURES)[j] < 0.0
    f.reset()
    f(mist, forward)
    assert f(mist, forward) @ bin_directions(FEATURES)[j] < 0.0  # it stayed: rock
    once = SafetyFilter(FEATURES, SafetyParams(persist=False))
    once(clear, forward)
    assert once(mist, forward) @ bin_directions(FEATURES)[j] < 0.0


def test_persistence_never_hides_what_the_rmf_closes_on() -> None:
    """Flying at 1 m/s at a wall, the previous scan's range less one decision's travel is no
    more than this scan's: the bound is the one of this scan alone."""
    j = 0 * FEATURES.stacks + 1
    f, fresh = SafetyFilter(FEATURES), SafetyFilter(FEATURES, SafetyParams(persist=False))
    before = observation((1.0, 0.0, 0.0), {j: 0.95})
    now = observation((1.0, 0.0, 0.0), {j: 0.85})
    f(before, np.zeros(3))
    np.testing.assert_allclose(f.bounds(now, f._previous)[1], fresh.bounds(now)[1])


def test_behind_the_filter_a_stalled_controller_is_given_a_detour() -> None:
    """The filter holds a goal-seeker in front of rock; after the stall time the controller is
    asked for another point (rmfcli.layer.detour), while the filter still judges the measured
    observation. ``detour: None`` leaves it asking for the waypoint."""
    seen: list[np.ndarray] = []

    def goal_seeker(obs: np.ndarray) -> np.ndarray:
        seen.append(obs.copy())
        return np.clip(obs[:3], -1.0, 1.0).astype(np.float32)

    rock = {s * FEATURES.stacks + k: 0.45 for s in (0, 7) for k in range(FEATURES.stacks)}
    obs = observation((0.0, 0.0, 0.0), rock)
    flown = FilteredController(goal_seeker, FEATURES, LayerSettings())
    flown.reset()
    actions = [flown(obs) for _ in range(60)]
    assert np.linalg.norm(seen[0][:3] - obs[:3]) == 0.0
    assert np.linalg.norm(seen[-1][:3] - obs[:3]) > 1.0  # a detour point, not the waypoint
    assert actions[-1][1] > 0.3 or actions[-1][1] < -0.3  # sideways, round the rock
    plain = FilteredController(goal_seeker, FEATURES, LayerSettings(detour=None))
    seen.clear()
    for _ in range(60):
        plain(obs)
    assert all(np.array_equal(s[:3], obs[:3]) for s in seen)
