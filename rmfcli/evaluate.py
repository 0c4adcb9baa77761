"""Evaluation through the worlds of thesis §7.2 (SPEC §7).

Each world's waypoints are flown in order (δ_r = 0.45 m, the last also ‖v‖ < 0.3 m/s, as
``RmfEnv`` implements for worlds), ``episodes`` times, the start jittered uniformly by
``spawn_jitter_m`` per axis so that episodes differ. Episode i of a run with seed S uses seed
S + i, so a run is reproducible.

Two waypoint sets: the world's own, or its collision-free version
(``sim.waypoints.collision_free_waypoints``: waypoints inserted until every leg keeps a
clearance from all solids). A tracking policy sees no LiDAR and always flies the collision-free
set, as in thesis §7.5; obstacle-avoidance policies and the baseline fly it on request.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from rmfcli.errors import ConfigError, PolicyError
from rmfcli.features import FeatureParams
from rmfcli.flight import Controller, FlightResult, fly_episode
from rmfcli.sim.lidar import LidarNoise
from rmfcli.sim.waypoints import DEFAULT_CLEARANCE_M, collision_free_waypoints
from rmfcli.sim.world import World

if TYPE_CHECKING:
    from rmfcli.sim.env import Task

DEFAULT_SPAWN_JITTER_M = 0.2
TASKS = ("oa", "tracking")
WORLD_WAYPOINTS = "world"
COLLISION_FREE_WAYPOINTS = "collision-free"


@dataclass(frozen=True)
class ControllerSpec:
    """What flies: a loaded policy or a named baseline (``controllers.BASELINES``), and the
    observation it needs (a policy carries its own; a baseline takes the simulator's defaults).
    ``task``
    picks the environment's observation: ``oa`` (30,) or ``tracking`` (7,)."""

    name: str
    make: Callable[[], Controller]
    task: Task = "oa"
    features: FeatureParams = field(default_factory=FeatureParams)
    lidar_profile: str = "os1-64"
    decision_hz: int = 10
    privileged: bool = False


# Not a baseline: the expert that knows the world (rmfcli.sim.planner), flown to show what
# the confined stage teaches — a ceiling, not a competitor (it reads no LiDAR at all).
PRIVILEGED_EXPERT = "privileged-expert"


def controller_spec(
    policy_path: Path | None,
    baseline: str | None,
    tasks: Sequence[str] = ("oa",),
    feature_overrides: dict[str, Any] | None = None,
) -> ControllerSpec:
    """The controller of ``--policy FILE`` or ``--controller NAME`` (``controllers.BASELINES``).

    A policy's task comes from its metadata and must be one of ``tasks``: ``evaluate`` flies
    both (``TASKS``); replay and demo feed LiDAR features and take ``oa`` only.
    ``feature_overrides`` (``FeatureParams`` fields: ``replay --sectors`` …) change the
    feature layout: a baseline is built on the changed layout; a policy must have been trained
    on it.

    Raises:
        PolicyError: a missing or foreign policy file, a policy of a task not in ``tasks``, a
            policy trained on other features than the overrides ask for.
        ConfigError: both or neither given.
    """
    from rmfcli.controllers import BASELINES, PotentialFieldController, baseline_gains

    if (policy_path is None) == (baseline is None):
        raise ConfigError(
            f"give exactly one of --policy FILE or --controller {'|'.join(BASELINES)}"
        )
    if policy_path is None:
        name = str(baseline)
        if name == PRIVILEGED_EXPERT:
            return ControllerSpec(name, _no_controller, privileged=True)
        if name not in BASELINES:
            raise ConfigError(f"unknown controller {name!r}; known: {', '.join(BASELINES)}")
        features = replace(FeatureParams(), **(feature_overrides or {}))
        make = functools.partial(PotentialFieldController, features, baseline_gains(name))
        return ControllerSpec(name, make, features=features)
    from rmfcli.rl.policy_file import load_policy

    policy = load_policy(policy_path)
    if policy.task not in tasks:
        raise PolicyError(
            f"{policy_path}: a {policy.task} policy; this command flies "
            f"{' and '.join(tasks)} policies"
        )
    if feature_overrides:
        wanted = replace(policy.features, **feature_overrides)
        policy.check_compatible(policy.task, wanted, source="this replay")
    meta = policy.metadata
    if float(meta.get("action_scale_mps2", 1.0)) != 1.0:
        raise PolicyError(
            f"{policy_path}: actions scaled by {meta['action_scale_mps2']} m/s², but the "
            "simulator's a_max is 1 m/s²"
        )
    return ControllerSpec(
        name=str(policy_path),
        make=lambda: policy,
        task=cast("Task", policy.task),
        features=policy.features,
        lidar_profile=str(meta.get("lidar_profile", "os1-64")),
        decision_hz=int(meta.get("decision_hz", 10)),
    )


def _no_controller() -> Controller:
    raise AssertionError("the privileged expert is read from the environment")


def uses_collision_free_waypoints(spec: ControllerSpec, requested: bool) -> bool:
    """Whether ``spec`` flies the collision-free waypoints: on request, and always for a
    tracking policy — it has no LiDAR, so it would fly into whatever stands on a leg."""
    return requested or spec.task == "tracking"


def world_summary(runs: Sequence[FlightResult]) -> dict[str, Any]:
    """Per-world (or overall) figures over episodes; distances in metres, times in seconds.

    ``successes``, ``collisions``, ``out_of_bounds``, ``errors`` (the controller raised or
    gave a non-finite action) and ``timeouts`` add up to ``episodes``: each episode counts
    once, by its ``FlightResult.outcome`` (a collision ends an episode, so ``collisions`` —
    episodes that touched a solid — is the same count but for one that touched it on the step
    it reached the goal).
    """

    def mean(values: Sequence[float]) -> float | None:
        finite = [v for v in values if math.isfinite(v)]
        return round(float(np.mean(finite)), 4) if finite else None

    n = len(runs)
    clear = [r.min_clearance_m for r in runs if math.isfinite(r.min_clearance_m)]
    return {
        "episodes": n,
        "success_rate": round(sum(r.success for r in runs) / n, 4) if n else 0.0,
        "successes": sum(r.success for r in runs),
        "collisions": sum(r.collision for r in runs),
        "out_of_bounds": sum(r.outcome == "out_of_bounds" for r in runs),
        "errors": sum(r.outcome == "error" for r in runs),
        "timeouts": sum(r.outcome == "timeout" for r in runs),
        "waypoints_reached": mean([r.waypoints_reached for r in runs]),
        "waypoints_total": runs[0].waypoints_total if runs else 0,
        "time_s": mean([r.time_s for r in runs]),
        "path_length_m": mean([r.path_length_m for r in runs]),
        "mean_path_deviation": mean([r.mean_path_deviation_m for r in runs]),
        "max_path_deviation": (
            round(max(r.max_path_deviation_m for r in runs), 4) if runs else None
        ),
        "min_clearance": round(min(clear), 4) if clear else None,
        "decision_ms": mean([r.decision_ms for r in runs]),
    }


def _run_dict(r: FlightResult, seed: int) -> dict[str, Any]:
    return {
        "seed": seed,
        "outcome": r.outcome,
        "error": r.error,
        "waypoints_reached": r.waypoints_reached,
        "time_s": round(r.time_s, 3),
        "path_length_m": round(r.path_length_m, 3),
        "mean_path_deviation": round(r.mean_path_deviation_m, 4),
        "max_path_deviation": round(r.max_path_deviation_m, 4),
        "min_clearance": round(r.min_clearance_m, 4) if math.isfinite(r.min_clearance_m) else None,
        "decision_ms": round(r.decision_ms, 4),
    }


def record_path_for(record: Path, world: str, several: bool) -> Path:
    """The ``.rrd`` of one world: ``record`` itself for a single world, else ``STEM-WORLD.rrd``
    beside it (a recording holds one scene: one world's meshes and one flight)."""
    return record.with_name(f"{record.stem}-{world}{record.suffix}") if several else record


def evaluate(
    worlds: Sequence[World],
    spec: ControllerSpec,
    *,
    episodes: int = 10,
    seed: int = 0,
    lidar_noise: LidarNoise | None = None,
    spawn_jitter_m: float = DEFAULT_SPAWN_JITTER_M,
    record: Path | None = None,
    plot_dir: Path | None = None,
    cloud_every: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    collision_free: bool = False,
    waypoint_clearance_m: float = DEFAULT_CLEARANCE_M,
    groups: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Fly ``episodes`` episodes through each world; the report (the ``--json`` content).

    With ``collision_free`` (forced for a tracking policy, ``uses_collision_free_waypoints``)
    each world flies its collision-free waypoints, every leg at least ``waypoint_clearance_m``
    from any solid; all worlds are planned before the first flight, so a world without such a
    route fails at once (``WorldError``). Path deviation is then measured to the flown route.

    With ``record``, the first episode of each world is recorded (see ``record_path_for``).
    With ``plot_dir``, a top view per world with every episode's trajectory is written there.
    ``cloud_every`` sets the recording's LiDAR rate (``rerun_log.DEFAULT_CLOUD_EVERY``).
    ``groups`` names a group per world (a suite's kind and difficulty, ``rmfcli.suites``); the
    report then also sums the episodes of each group under ``"groups"``.

    Returns:
        ``{"controller", "task", "waypoint_set", "waypoint_clearance_m", "episodes", "seed",
        "spawn_jitter_m", "lidar_noise", "worlds": {NAME: {summary..., "waypoint_set",
        "waypoints_inserted", "runs": [...]}}, "overall": {...}, "recordings", "plots"}``;
        ``waypoint_set`` is ``"world"`` or ``"collision-free"``.
    """
    from rmfcli.sim.env import RmfEnv
    from rmfcli.sim.mesh import world_mesh
    from rmfcli.sim.world_plot import plot_world
    from rmfcli.viz.rerun_log import make_recorder

    if episodes < 1:
        raise ConfigError(f"--episodes must be ≥ 1, got {episodes}")
    noise = lidar_noise or LidarNoise()
    cf = uses_collision_free_waypoints(spec, collision_free)
    waypoint_set = COLLISION_FREE_WAYPOINTS if cf else WORLD_WAYPOINTS
    flown_worlds = [collision_free_waypoints(w, waypoint_clearance_m) if cf else w for w in worlds]
    if plot_dir is not None:
        plot_dir.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {
        "controller": spec.name,
        "task": spec.task,
        "waypoint_set": waypoint_set,
        "waypoint_clearance_m": waypoint_clearance_m if cf else None,
        "episodes": episodes,
        "seed": seed,
        "spawn_jitter_m": spawn_jitter_m,
        "lidar_noise": noise.to_dict(),
        "features": spec.features.to_dict(),
        "lidar_profile": spec.lidar_profile,
        "worlds": {},
        "recordings": [],
        "plots": [],
    }
    everything: list[FlightResult] = []
    for original, world in zip(worlds, flown_worlds, strict=True):
        env = RmfEnv(
            task=spec.task,
            world=world,
            spawn_jitter_m=spawn_jitter_m,
            lidar_noise=noise,
            features=spec.features,
            lidar_profile=spec.lidar_profile,
            decision_hz=spec.decision_hz,
            privileged_expert=spec.privileged,
        )
        controller = (lambda _obs, env=env: env.expert_action()) if spec.privileged else spec.make()
        reference = np.vstack([np.asarray(world.spawn)[None], world.waypoint_array()])
        runs: list[FlightResult] = []
        rows: list[dict[str, Any]] = []
        try:
            for i in range(episodes):
                if progress is not None:
                    progress(world.name, i, episodes)
                recorder = None
                if record is not None and i == 0:
                    path = record_path_for(record, world.name, len(worlds) > 1)
                    recorder = make_recorder(
                        path,
                        application=f"rmfcli-evaluate-{world.name}",
                        features=spec.features,
                        **({"cloud_every": cloud_every} if cloud_every else {}),
                    )
                ok = False
                try:
                    if recorder is not None:
                        recorder.log_world_mesh(*world_mesh(world))
                        recorder.log_waypoints(world.waypoint_array())
                        recorder.log_reference_path(reference)
                    result = fly_episode(
                        env, controller, seed=seed + i, recorder=recorder, reference_path=reference
                    )
                    ok = True
                finally:
                    if recorder is not None:
                        written = recorder.close(ok=ok)
                        if written is not None:
                            report["recordings"].append(str(written))
                runs.append(result)
                rows.append(_run_dict(result, seed + i))
        finally:
            env.close()
        everything += runs
        report["worlds"][world.name] = {
            **world_summary(runs),
            "waypoint_set": waypoint_set,
            "waypoints_inserted": len(world.waypoints) - len(original.waypoints),
            "runs": rows,
        }
        if plot_dir is not None:
            labels = [f"{r['seed']}: {r['outcome']}" for r in rows]
            png = plot_world(
                world,
                plot_dir / f"{world.name}.png",
                [r.trajectory for r in runs],
                labels,
                title=f"{world.name} — {spec.name}, "
                f"{sum(r.success for r in runs)}/{len(runs)} reached",
            )
            report["plots"].append(str(png))
    overall = world_summary(everything)
    overall.pop("waypoints_total")
    report["overall"] = overall
    if groups is not None:
        if len(groups) != len(worlds):
            raise ValueError(f"{len(groups)} groups for {len(worlds)} worlds")
        by_group: dict[str, list[FlightResult]] = {}
        for i, group in enumerate(groups):  # ``everything`` holds each world's episodes in turn
            by_group.setdefault(group, []).extend(everything[i * episodes : (i + 1) * episodes])
        report["groups"] = {}
        for group, runs in by_group.items():
            summary = world_summary(runs)
            summary.pop("waypoints_total")
            report["groups"][group] = summary
    return report
