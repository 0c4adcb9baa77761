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
from rmfcli.layer.settings import LayerSettings, PilotLimits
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
    layer: LayerSettings | None = None
    policy_path: Path | None = None
    variant: str | None = None

    @property
    def layer_dict(self) -> dict[str, Any] | None:
        """The resolved layer settings as reports write them (None: flown bare)."""
        return self.layer.to_dict() if self.layer is not None else None

    def provenance(self, seed: int | None, lidar_noise: dict[str, Any] | None) -> dict[str, Any]:
        """The report's ``provenance`` block for flights of this spec (``rmfcli.provenance``)."""
        from rmfcli.provenance import provenance

        return provenance(
            policy=self.policy_path,
            layer=self.layer_dict,
            seed=seed,
            lidar_noise=lidar_noise,
            controller=self.name,
            variant=self.variant,
        )


# ``--safety-filter``: as the policy file says (baselines: none), always, never.
SAFETY_MODES = ("auto", "on", "off")

# Not a baseline: the expert that knows the world (rmfcli.sim.planner), flown to show what
# the confined stage teaches — a ceiling, not a competitor (it reads no LiDAR at all).
PRIVILEGED_EXPERT = "privileged-expert"


def controller_spec(
    policy_path: Path | None,
    baseline: str | None,
    tasks: Sequence[str] = ("oa",),
    feature_overrides: dict[str, Any] | None = None,
    safety_filter: str = "auto",
    safety_set: Sequence[str] = (),
    sensor_elevation_max_deg: float | None = None,
) -> ControllerSpec:
    """The controller of ``--policy FILE`` or ``--controller NAME`` (``controllers.BASELINES``).

    A policy's task comes from its metadata and must be one of ``tasks``: ``evaluate`` flies
    both (``TASKS``); replay and demo feed LiDAR features and take ``oa`` only.
    ``feature_overrides`` (``FeatureParams`` fields: ``replay --sectors`` …) change the
    feature layout: a baseline is built on the changed layout; a policy must have been trained
    on it. ``safety_filter`` (``SAFETY_MODES``) puts the controller behind the LiDAR safety
    filter (``rmfcli.safety``): ``auto`` as the policy file says (a policy that learned behind
    it flies behind it; a baseline flies bare, as designed), ``on`` with the policy's settings
    or the defaults, ``off`` never. ``safety_set`` (``--safety-set KEY=VALUE``) changes
    settings of that layer for this run (``LayerSettings.with_overrides``).
    ``sensor_elevation_max_deg``: the upper edge of the sensor's vertical field, degrees, where
    the sensor is not the policy's own (a recording); a policy bundle flies the variant for it
    (``rmfcli.rl.policy_file.choose_variant``).

    Raises:
        PolicyError: a missing or foreign policy file, a policy of a task not in ``tasks``, a
            policy trained on other features than the overrides ask for.
        ConfigError: both or neither given; an unknown safety mode; a bad ``safety_set``,
            or one given with the layer off.
    """
    from rmfcli.controllers import BASELINES, PotentialFieldController, baseline_gains

    if safety_filter not in SAFETY_MODES:
        raise ConfigError(
            f"unknown safety filter mode {safety_filter!r}; modes are {', '.join(SAFETY_MODES)}"
        )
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
        layer = _layer(None, safety_filter, safety_set)
        return ControllerSpec(
            name,
            _behind_layer(make, features, layer, PilotLimits()),
            features=features,
            layer=layer,
        )
    from rmfcli.rl.policy_file import choose_variant, layer_of, load_policy

    policy = choose_variant(load_policy(policy_path), sensor_elevation_max_deg)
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
    layer = _layer(layer_of(meta, str(policy_path)), safety_filter, safety_set)
    return ControllerSpec(
        name=str(policy_path),
        make=_behind_layer(lambda: policy, policy.features, layer, PilotLimits.of_policy(meta)),
        task=cast("Task", policy.task),
        features=policy.features,
        lidar_profile=str(meta.get("lidar_profile", "os1-64")),
        decision_hz=int(meta.get("decision_hz", 10)),
        layer=layer,
        policy_path=Path(policy_path),
        variant=policy.variant,
    )


def _layer(
    pinned: LayerSettings | None, mode: str, safety_set: Sequence[str]
) -> LayerSettings | None:
    """The layer a controller flies behind: ``auto`` the pinned one (a baseline has none),
    ``on`` the pinned one or today's defaults, ``off`` none; ``safety_set`` over it."""
    layer = {
        "auto": pinned,
        "on": pinned if pinned is not None else LayerSettings(),
        "off": None,
    }[mode]
    if safety_set:
        if layer is None:
            raise ConfigError(
                "--safety-set changes the safety layer, but this controller flies without one "
                "(add --safety-filter on)"
            )
        layer = layer.with_overrides(safety_set)
    return layer


def _behind_layer(
    make: Callable[[], Controller],
    features: FeatureParams,
    layer: LayerSettings | None,
    limits: PilotLimits,
) -> Callable[[], Controller]:
    """``make``, or a maker of its controller behind ``layer`` (``rmfcli.layer.pilot``)."""
    if layer is None:
        return make
    from rmfcli.layer.pilot import FilteredController

    return lambda: FilteredController(make(), features, layer, limits)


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
    # An episode that gave no result (``failed_flight``) has no path: NaN, left out.
    deviations = [r.max_path_deviation_m for r in runs if math.isfinite(r.max_path_deviation_m)]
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
        "max_path_deviation": round(max(deviations), 4) if deviations else None,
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


@dataclass(frozen=True)
class ControllerSource:
    """How a worker process makes the controller a ``ControllerSpec`` describes: a loaded
    policy cannot be pickled (TorchScript), so the policy file's bytes travel instead — to
    local workers and to every machine of a Ray cluster alike, which need not share a disk.

    Attributes:
        name: the report's name of the controller (the spec's, the policy's path as given).
        policy: the policy file's content; None for a baseline.
        baseline: the ``--controller`` name; None for a policy.
        tasks: the policy tasks the command accepts (``controller_spec``).
        safety_filter: ``controller_spec``'s mode (``SAFETY_MODES``).
        safety_set: ``controller_spec``'s layer overrides.
        sensor_elevation_max_deg: ``controller_spec``'s (a bundle's variant).
        factory: instead of the above, a picklable function making the spec (tests).
    """

    name: str
    policy: bytes | None = None
    baseline: str | None = None
    tasks: tuple[str, ...] = TASKS
    safety_filter: str = "auto"
    safety_set: tuple[str, ...] = ()
    sensor_elevation_max_deg: float | None = None
    factory: Callable[[], ControllerSpec] | None = None

    @classmethod
    def of(
        cls,
        policy_path: Path | None,
        baseline: str | None,
        tasks: Sequence[str] = TASKS,
        safety_filter: str = "auto",
        safety_set: Sequence[str] = (),
    ) -> ControllerSource:
        """The source of ``controller_spec(policy_path, baseline, tasks, safety_filter=…,
        safety_set=…)``."""
        if policy_path is not None:
            data = Path(policy_path).read_bytes()
            return cls(str(policy_path), data, None, tuple(tasks), safety_filter, tuple(safety_set))
        return cls(str(baseline), None, baseline, tuple(tasks), safety_filter, tuple(safety_set))

    def spec(self) -> ControllerSpec:
        """The spec, built once per process (loading a policy takes a trial forward pass)."""
        return _built_spec(self)


@functools.lru_cache(maxsize=4)
def _built_spec(source: ControllerSource) -> ControllerSpec:
    if source.factory is not None:
        return source.factory()
    if source.policy is None:
        return controller_spec(
            None,
            source.baseline,
            tasks=source.tasks,
            safety_filter=source.safety_filter,
            safety_set=source.safety_set,
        )
    import tempfile

    # load_policy reads a file; the bytes are written to a private one and loaded at once.
    with tempfile.TemporaryDirectory(prefix="rmfcli-policy-") as folder:
        path = Path(folder) / "policy.pt"
        path.write_bytes(source.policy)
        spec = controller_spec(
            path,
            None,
            tasks=source.tasks,
            safety_filter=source.safety_filter,
            safety_set=source.safety_set,
            sensor_elevation_max_deg=source.sensor_elevation_max_deg,
        )
    # The report names the file given and its bytes, not the private copy.
    return replace(spec, name=source.name, policy_path=Path(source.name))


@dataclass(frozen=True)
class EvaluationJob:
    """What every episode of one evaluation shares (sent once to each worker).

    Attributes:
        token: tells this evaluation's cached environments from another's in a long-lived
            (Ray) worker.
        worlds: the worlds as flown (collision-free waypoints already inserted).
        source: the controller.
        lidar_noise / spawn_jitter_m: as ``evaluate``'s.
    """

    token: str
    worlds: tuple[World, ...]
    source: ControllerSource
    lidar_noise: LidarNoise
    spawn_jitter_m: float


@dataclass(frozen=True)
class Episode:
    """One task: episode ``episode`` (seed ``seed``) of world ``world`` (an index)."""

    world: int
    episode: int
    seed: int


# Per process: the environment (and controller) of the world flown last. Episodes are handed
# out world by world, so a worker mostly flies one world after another and builds each
# environment (PyBullet, the Embree scene) once, as the sequential loop does; one is kept, so
# a 63-world suite does not hold 63 simulators.
_ENV_CACHE: dict[tuple[str, int], tuple[Any, Controller]] = {}


def _environment(job: EvaluationJob, world_index: int) -> tuple[Any, Controller]:
    key = (job.token, world_index)
    if key not in _ENV_CACHE:
        release_environments()
        from rmfcli.sim.env import RmfEnv

        spec = job.source.spec()
        env = RmfEnv(
            task=spec.task,
            world=job.worlds[world_index],
            spawn_jitter_m=job.spawn_jitter_m,
            lidar_noise=job.lidar_noise,
            features=spec.features,
            lidar_profile=spec.lidar_profile,
            decision_hz=spec.decision_hz,
            privileged_expert=spec.privileged,
        )
        controller = (lambda _obs, env=env: env.expert_action()) if spec.privileged else spec.make()
        _ENV_CACHE[key] = (env, controller)
    return _ENV_CACHE[key]


def release_environments() -> None:
    """Close the cached environments of this process."""
    while _ENV_CACHE:
        env, _ = _ENV_CACHE.popitem()[1]
        env.close()


def _reference(world: World) -> np.ndarray:
    return np.vstack([np.asarray(world.spawn)[None], world.waypoint_array()])


def fly_task(job: EvaluationJob, episode: Episode, recorder: Any = None) -> FlightResult:
    """Fly one episode of ``job`` (in whichever process runs it): the same environment, seed
    and controller reset as the sequential loop, so the result does not depend on where, or
    after which other episodes, it was flown."""
    env, controller = _environment(job, episode.world)
    world = job.worlds[episode.world]
    return fly_episode(
        env, controller, seed=episode.seed, recorder=recorder, reference_path=_reference(world)
    )


def _flown_as(spec: ControllerSpec) -> tuple[Any, ...]:
    """What of a spec decides how its episodes fly (all but the controller object)."""
    return tuple(getattr(spec, f) for f in ControllerSpec.__dataclass_fields__ if f != "make")


def failed_flight(world: World, message: str) -> FlightResult:
    """The record of an episode that gave no result (its worker died, or something other
    than the controller raised): an ``error`` outcome, counted like any other episode."""
    return FlightResult(
        success=False,
        collision=False,
        waypoints_reached=0,
        waypoints_total=len(world.waypoints),
        time_s=math.nan,
        path_length_m=math.nan,
        min_clearance_m=math.inf,
        decision_ms=math.nan,
        reward=math.nan,
        trajectory=np.asarray(world.spawn, dtype=np.float64)[None],
        error=message,
    )


def _fly_recorded(
    job: EvaluationJob,
    episode: Episode,
    path: Path,
    spec: ControllerSpec,
    cloud_every: int | None,
    recordings: list[str],
) -> FlightResult:
    """An episode flown in this process with a recording (a local file)."""
    from rmfcli.sim.mesh import world_mesh
    from rmfcli.viz.rerun_log import make_recorder

    world = job.worlds[episode.world]
    recorder = make_recorder(
        path,
        application=f"rmfcli-evaluate-{world.name}",
        features=spec.features,
        **({"cloud_every": cloud_every} if cloud_every else {}),
    )
    ok = False
    try:
        recorder.log_world_mesh(*world_mesh(world))
        recorder.log_waypoints(world.waypoint_array())
        recorder.log_reference_path(_reference(world))
        result = fly_task(job, episode, recorder)
        ok = True
    finally:
        written = recorder.close(ok=ok)
        if written is not None:
            recordings.append(str(written))
    return result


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
    workers: int = 1,
    ray_address: str | None = None,
    source: ControllerSource | None = None,
) -> dict[str, Any]:
    """Fly ``episodes`` episodes through each world; the report (the ``--json`` content).

    With ``collision_free`` (forced for a tracking policy, ``uses_collision_free_waypoints``)
    each world flies its collision-free waypoints, every leg at least ``waypoint_clearance_m``
    from any solid; all worlds are planned before the first flight, so a world without such a
    route fails at once (``WorldError``). Path deviation is then measured to the flown route.

    With ``record``, the first episode of each world is recorded (see ``record_path_for``),
    in this process. With ``plot_dir``, a top view per world with every episode's trajectory
    is written there. ``cloud_every`` sets the recording's LiDAR rate
    (``rerun_log.DEFAULT_CLOUD_EVERY``). ``groups`` names a group per world (a suite's kind
    and difficulty, ``rmfcli.suites``); the report then also sums the episodes of each group
    under ``"groups"``.

    Episodes are independent tasks (``rmfcli.parallel.run_tasks``): ``workers`` local
    processes, or Ray at ``ray_address``; ``source`` (how a worker makes the controller) is
    then needed. The report is the same however they ran, timings (``decision_ms``) aside. An
    episode that gave no result (its worker died) is an ``error`` run saying so.
    ``progress(world, done, total)`` is called before the first and after every episode.

    Returns:
        ``{"controller", "task", "waypoint_set", "waypoint_clearance_m", "episodes", "seed",
        "spawn_jitter_m", "lidar_noise", "worlds": {NAME: {summary..., "waypoint_set",
        "waypoints_inserted", "runs": [...]}}, "overall": {...}, "recordings", "plots"}``;
        ``waypoint_set`` is ``"world"`` or ``"collision-free"``.
    """
    import uuid

    from rmfcli.parallel import Done, Failure, run_tasks
    from rmfcli.sim.world_plot import plot_world

    if episodes < 1:
        raise ConfigError(f"--episodes must be ≥ 1, got {episodes}")
    parallel = workers != 1 or ray_address is not None
    if parallel and source is None:
        raise ValueError("parallel evaluation needs the ControllerSource of the spec")
    if parallel and source is not None and _flown_as(source.spec()) != _flown_as(spec):
        # The workers would fly another controller than the report names (a safety-filter
        # mode or feature override given to controller_spec but not to the source).
        raise ValueError(f"the ControllerSource of {source.name} does not make the spec given")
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
        "safety_layer": spec.layer_dict,
        "provenance": spec.provenance(seed, noise.to_dict()),
        "worlds": {},
        "recordings": [],
        "plots": [],
    }
    # In this process the spec given is the controller (a caller's own controller works too);
    # workers rebuild it from ``source``.
    job = EvaluationJob(
        uuid.uuid4().hex,
        tuple(flown_worlds),
        source if parallel and source else ControllerSource(spec.name, factory=lambda: spec),
        noise,
        spawn_jitter_m,
    )
    tasks = [Episode(w, i, seed + i) for w in range(len(flown_worlds)) for i in range(episodes)]
    results: dict[int, FlightResult] = {}

    def keep(k: int, outcome: FlightResult | Failure) -> None:
        world = flown_worlds[tasks[k].world]
        if isinstance(outcome, Failure):
            outcome = failed_flight(world, outcome.message)
        results[k] = outcome
        if progress is not None:
            progress(world.name, len(results), len(tasks))

    if progress is not None:
        progress(flown_worlds[0].name if flown_worlds else "", 0, len(tasks))
    try:
        # Recorded episodes (the first of each world) write a local file: flown here.
        for k, task in enumerate(tasks):
            if record is not None and task.episode == 0:
                name = flown_worlds[task.world].name
                path = record_path_for(record, name, len(worlds) > 1)
                keep(k, _fly_recorded(job, task, path, spec, cloud_every, report["recordings"]))
        rest = [k for k in range(len(tasks)) if k not in results]

        def finished(d: Done[FlightResult]) -> None:
            keep(rest[d.index], d.outcome)

        run_tasks(
            fly_task,
            job,
            [tasks[k] for k in rest],
            workers=workers,
            ray_address=ray_address,
            on_done=finished,
        )
    finally:
        release_environments()
    everything: list[FlightResult] = [results[k] for k in range(len(tasks))]
    for w, (original, world) in enumerate(zip(worlds, flown_worlds, strict=True)):
        runs = everything[w * episodes : (w + 1) * episodes]
        rows = [_run_dict(r, seed + i) for i, r in enumerate(runs)]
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
