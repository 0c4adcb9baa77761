"""The gymnasium environments: ``rmfcli/ObstacleAvoidance-v0`` and ``rmfcli/Tracking-v0``.

One ``step`` holds the commanded acceleration for a whole number of LiDAR periods (the
decision period), integrating PyBullet at the physics rate with the low-level controller in the
loop, then takes one LiDAR scan and builds the observation:

* obstacle avoidance, (30,) float32: [p_ref − p (3), −v (3), s_pc (N·K = 24)] (SPEC §3);
* tracking, (7,) float32: [p_ref − p (3), −v (3), s_te (1)].

The task is either a training stage / tracking session (random layouts, spawns and goals) or a
world (a bundled name, a YAML file or a ``World``) whose waypoints are flown in order.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError
from rmfcli.features import FeatureParams, odometry_features, tracking_error
from rmfcli.rewards import RewardParams, goal_reached, oa_reward, tracking_reward, with_stacks
from rmfcli.sim import course
from rmfcli.sim.lidar import BACKENDS, Lidar, LidarNoise
from rmfcli.sim.lidar_profiles import get_profile
from rmfcli.sim.mesh import world_extent
from rmfcli.sim.physics import PhysicsWorld
from rmfcli.sim.randomisation import NO_RANDOMISATION, EpisodeDraw, Randomisation
from rmfcli.sim.sensors import Reading, Sensor, SimulatedLidar
from rmfcli.sim.stages import (
    FLOOR_SIZE_M,
    LOW_GOAL_FRACTION,
    STAGES,
    TRACKING_DELTA_MAX_M,
    get_session,
    get_stage,
    random_layout,
    random_leg,
    random_spawn_goal,
)
from rmfcli.sim.vehicle import AccelerationController, VehicleParams
from rmfcli.sim.world import World

Task = Literal["oa", "tracking"]

# Training episodes end when the RMF leaves the arena by this much, or climbs above this.
OUT_OF_BOUNDS_MARGIN_M = 1.0
MAX_TRAINING_Z_M = 8.0
WORLD_BOUNDS_MARGIN_M = 5.0


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an environment; stored with every trained policy.

    Attributes:
        task: ``oa`` (obstacle avoidance) or ``tracking``.
        stage: training stage 1–4 (obstacle avoidance) or tracking session 1–2.
        world: a bundled world name or a YAML path to fly instead of a training stage.
        lidar_profile / lidar_backend / lidar_noise: the simulated sensor.
        features: the ``s_pc`` layout.
        physics_hz / lidar_hz / decision_hz: rates; physics_hz must be a multiple of lidar_hz
            and lidar_hz a multiple of decision_hz.
        episode_s: time limit of a training episode, seconds.
        epoch_steps: obstacles are re-shuffled every this many steps (the thesis' epoch).
        reward: overrides the stage's reward parameters when given.
        spawn_jitter_m: uniform jitter of a world's spawn per episode, metres (evaluation).
        accel_limit_mps2: |a| per axis, m/s² (a_max of §7.1).
        randomisation: force disturbance, action latency, LiDAR mounting (off by default).
        privileged_expert: label every step with the action of the expert that knows the
            world (``rmfcli.sim.planner``), as ``info["expert_action"]`` — for training only;
            the observation never holds it.
        time_limit_s: a world flight's time limit, seconds; None: 3 s per metre of its route,
            at least 60 s (``rmfcli.sim.course``).
    """

    task: Task = "oa"
    stage: int = 1
    world: str | None = None
    lidar_profile: str = "os1-64"
    lidar_backend: str = "open3d"
    lidar_noise: LidarNoise = field(default_factory=LidarNoise)
    features: FeatureParams = field(default_factory=FeatureParams)
    physics_hz: int = 240
    lidar_hz: int = 10
    decision_hz: int = 10
    episode_s: float = 30.0
    epoch_steps: int = 2000
    reward: RewardParams | None = None
    spawn_jitter_m: float = 0.0
    accel_limit_mps2: float = 1.0
    randomisation: Randomisation = field(default_factory=Randomisation)
    privileged_expert: bool = False
    time_limit_s: float | None = None

    def __post_init__(self) -> None:
        if self.task not in ("oa", "tracking"):
            raise ConfigError(f"unknown task {self.task!r}; tasks are oa, tracking")
        if self.world is None:
            (get_stage if self.task == "oa" else get_session)(self.stage)
        if self.lidar_backend not in BACKENDS:
            raise ConfigError(
                f"unknown LiDAR backend {self.lidar_backend!r}; known backends: {', '.join(BACKENDS)}"
            )
        get_profile(self.lidar_profile)
        for name in ("physics_hz", "lidar_hz", "decision_hz"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if self.physics_hz % self.lidar_hz:
            raise ConfigError(
                f"physics rate {self.physics_hz} Hz must be a multiple of the LiDAR rate {self.lidar_hz} Hz"
            )
        if self.lidar_hz % self.decision_hz:
            raise ConfigError(
                f"LiDAR rate {self.lidar_hz} Hz must be a multiple of the decision rate "
                f"{self.decision_hz} Hz: an action is held for a whole number of LiDAR periods"
            )
        if self.episode_s <= 0 or self.epoch_steps <= 0:
            raise ConfigError("episode_s and epoch_steps must be > 0")
        if self.spawn_jitter_m < 0:
            raise ConfigError(f"spawn jitter must be ≥ 0 m, got {self.spawn_jitter_m}")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ConfigError(f"time limit must be > 0 s, got {self.time_limit_s}")

    @property
    def observation_size(self) -> int:
        return 6 + (self.features.size if self.task == "oa" else 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        data = dict(data)
        data["lidar_noise"] = LidarNoise(**data.get("lidar_noise", {}))
        data["features"] = FeatureParams(**data.get("features", {}))
        data["randomisation"] = Randomisation(**data.get("randomisation", {}))
        if data.get("reward") is not None:
            reward = dict(data["reward"])
            for key in ("q", "r", "sigma_stack"):
                if key in reward:
                    reward[key] = tuple(reward[key])
            data["reward"] = RewardParams(**reward)
        return cls(**data)


class RmfEnv(gym.Env[npt.NDArray[np.float32], npt.NDArray[np.float32]]):
    """The RMF in a PyBullet world with a LiDAR. See the module docstring.

    Keyword arguments are the fields of ``EnvConfig`` (or pass ``config=``); ``world`` may also
    be a ``World``. ``sensor`` replaces the simulated LiDAR of ``config`` with another
    ``rmfcli.sim.sensors.Sensor`` (a replay's recorded scans); its ``s_pc`` layout must be
    ``config.features``.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012  (gymnasium declares it so)

    def __init__(
        self, config: EnvConfig | None = None, *, sensor: Sensor | None = None, **kwargs: Any
    ) -> None:
        world_obj: World | None = None
        if isinstance(kwargs.get("world"), World):
            world_obj = kwargs.pop("world")
            kwargs["world"] = world_obj.name
        if isinstance(kwargs.get("lidar_noise"), dict):
            kwargs["lidar_noise"] = LidarNoise(**kwargs["lidar_noise"])
        if isinstance(kwargs.get("features"), dict):
            kwargs["features"] = FeatureParams(**kwargs["features"])
        if isinstance(kwargs.get("randomisation"), dict):
            kwargs["randomisation"] = Randomisation(**kwargs["randomisation"])
        cfg = replace(config, **kwargs) if config is not None else EnvConfig(**kwargs)
        self.config = cfg
        if world_obj is None and cfg.world is not None:
            from rmfcli.sim.world_file import load_world

            world_obj = load_world(cfg.world)
        self._fixed_world = world_obj
        # A world flight ends as a failure this far outside everything the world holds.
        self._world_bounds = (np.full(3, -np.inf), np.full(3, np.inf))
        self._confined = world_obj is None and cfg.task == "oa" and get_stage(cfg.stage).confined
        if world_obj is not None and len(world_obj.waypoints) == 0:
            raise ConfigError(f"world {world_obj.name!r} has no waypoints to fly")

        if cfg.task == "oa":
            stage_reward = STAGES[4 if world_obj is not None else cfg.stage].reward
            self._delta_max_m = 0.0 if world_obj is not None else get_stage(cfg.stage).delta_max_m
        else:
            stage_reward = get_session(2 if world_obj is not None else cfg.stage)[1]
            self._delta_max_m = TRACKING_DELTA_MAX_M
        self.reward_params = with_stacks(cfg.reward or stage_reward, cfg.features.stacks)

        self.vehicle = VehicleParams()
        self._physics = PhysicsWorld(self.vehicle, physics_hz=cfg.physics_hz)
        self._controller = AccelerationController(
            self.vehicle, accel_limit_mps2=cfg.accel_limit_mps2
        )
        if sensor is None:
            sensor = SimulatedLidar(
                cfg.lidar_profile, cfg.lidar_backend, cfg.lidar_noise, cfg.features
            )
        elif sensor.features != cfg.features:
            raise ConfigError(
                f"the sensor's s_pc layout {sensor.features} is not the environment's "
                f"{cfg.features}"
            )
        self.sensor = sensor
        # The simulated LiDAR itself, where there is one (benchmarks time its casting).
        self.lidar: Lidar | None = sensor.lidar if isinstance(sensor, SimulatedLidar) else None
        self._substeps = cfg.physics_hz // cfg.decision_hz
        self.decision_dt_s = 1.0 / cfg.decision_hz

        n = cfg.observation_size
        low = np.full(n, -np.inf, dtype=np.float32)
        high = np.full(n, np.inf, dtype=np.float32)
        if cfg.task == "oa":
            low[6:] = 0.0
            high[6:] = cfg.features.max_range_m
        else:
            low[6] = 0.0
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

        self.world: World | None = None
        self._steps_since_shuffle = 0
        self._needs_shuffle = True
        self._waypoints = np.zeros((1, 3))
        self._waypoint_index = 0
        self._previous_waypoint = np.zeros(3)
        self._elapsed_steps = 0
        self._max_steps = 1
        self._reading = Reading(np.zeros(cfg.features.size, dtype=np.float32), np.inf)
        self._draw: EpisodeDraw = NO_RANDOMISATION
        self._previous_action = (0.0, 0.0, 0.0)
        self._grid: Any = None  # the privileged expert's passage grid of the current world
        self._expert: Any = None

    # ------------------------------------------------------------------------------ world
    def _set_world(self, world: World) -> None:
        """The one place obstacles change: physics and LiDAR always get the same record."""
        self._physics.set_world(world)
        self.sensor.set_world(world)
        self.world = world
        if self._fixed_world is not None or self._confined:
            lo, hi = world_extent(world)
            self._world_bounds = (lo - WORLD_BOUNDS_MARGIN_M, hi + WORLD_BOUNDS_MARGIN_M)
        if self.config.privileged_expert:
            from rmfcli.sim.planner import PassageGrid

            self._grid = PassageGrid.build(world)

    @property
    def waypoints(self) -> npt.NDArray[np.float64]:
        """(M, 3) the waypoints of this episode, metres, {w}."""
        return self._waypoints.copy()

    @property
    def goal(self) -> npt.NDArray[np.float64]:
        return np.asarray(self._waypoints[self._waypoint_index], dtype=np.float64)

    # ------------------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        cfg = self.config
        if self._fixed_world is not None:
            if self.world is not self._fixed_world:
                self._set_world(self._fixed_world)
            spawn = np.asarray(self._fixed_world.spawn, dtype=np.float64)
            if cfg.spawn_jitter_m > 0:
                spawn = spawn + rng.uniform(-cfg.spawn_jitter_m, cfg.spawn_jitter_m, 3)
            self._waypoints = self._fixed_world.waypoint_array()
            time_limit_s = cfg.time_limit_s or course.time_limit_s(spawn, self._waypoints)
        else:
            # A seed makes the episode reproducible, so it also draws the layout anew.
            if (
                seed is not None
                or self._needs_shuffle
                or self._steps_since_shuffle >= cfg.epoch_steps
            ):
                spec = get_stage(cfg.stage if cfg.task == "oa" else 1)
                self._set_world(random_layout(spec, rng))
                self._steps_since_shuffle = 0
                self._needs_shuffle = False
            assert self.world is not None
            if self._confined and self.world.waypoints:  # a generated world: legs of its route
                spawn, self._waypoints = random_leg(self.world, rng)
            else:
                low_goals = LOW_GOAL_FRACTION if (cfg.task == "oa" and cfg.stage == 1) else 0.0
                delta_max = STAGES[4].delta_max_m if self._confined else self._delta_max_m
                spawn, goal = random_spawn_goal(self.world, delta_max, rng, low_goals)
                self._waypoints = goal[None, :]
            time_limit_s = cfg.episode_s * len(self._waypoints)
        self._max_steps = max(1, round(time_limit_s * cfg.decision_hz))
        self._waypoint_index = 0
        self._previous_waypoint = spawn.copy()
        self._elapsed_steps = 0
        self._physics.reset_rmf(spawn)
        self._controller.yaw_rad = 0.0
        randomisation = cfg.randomisation
        self._draw = (
            randomisation.draw(rng, self._substeps) if randomisation.enabled else NO_RANDOMISATION
        )
        self._previous_action = (0.0, 0.0, 0.0)
        if cfg.privileged_expert:
            from rmfcli.sim.planner import PrivilegedExpert

            self._expert = PrivilegedExpert(self._grid, self._waypoints)
        self.sensor.reset()
        state = self._physics.state()
        self._sense(state.position, state.rotation_world_body)
        return self._observation(state.position, state.velocity), self._info(state, False, False)

    def step(
        self, action: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
        accel_cmd = (float(a[0]), float(a[1]), float(a[2]))
        physics = self._physics
        expert_action = self.expert_action() if self.config.privileged_expert else None
        draw = self._draw
        force = draw.force
        # A delayed command: the previous one is held for the first part of the period.
        held = min(draw.latency_substeps, self._substeps)
        contact = held > 0 and physics.fly(self._controller, self._previous_action, held, force)
        if not contact:
            contact = physics.fly(self._controller, accel_cmd, self._substeps - held, force)
        self._previous_action = accel_cmd
        draw.wander(self.np_random)
        state = physics.state()
        if self.world is not None and self.world.floor_size is not None and state.position[2] < 0.0:
            contact = True
        # An episode that leaves the arena (a training stage) or the world's extent can only
        # drift further; it ends as a failure — with the collision penalty, so returns stay
        # bounded — instead of flying on to the time limit.
        out_of_bounds = not contact and self._out_of_bounds(state.position)
        self._elapsed_steps += 1
        self._steps_since_shuffle += 1
        self._sense(state.position, state.rotation_world_body)
        # A contact ends the episode; a would-be collision (a recorded point too near, where
        # nothing physical is) is penalised and counted, and the flight goes on.
        collision = contact or self._reading.would_collide

        reached = near = False
        goal_error = self.goal - state.position
        is_last = self._waypoint_index == len(self._waypoints) - 1
        if self._fixed_world is not None:
            near = course.near(self.goal, state.position)
            reached = near and is_last and course.at_rest(state.velocity)
        elif not is_last:  # a confined-stage route: its waypoints are passed as a world's are
            near = course.near(self.goal, state.position)
        else:
            p = self.reward_params
            reached = goal_reached(goal_error, state.velocity, p.delta_r_m, p.delta_v_mps)
        s_odom = odometry_features(self.goal, state.position, state.velocity)
        if self.config.task == "oa":
            reward = oa_reward(
                s_odom,
                self._reading.s_pc,
                a,
                reached=reached,
                collision=collision or out_of_bounds,
                params=self.reward_params,
            )
        else:
            s_te = tracking_error(state.position, self._previous_waypoint, self.goal)
            reward = tracking_reward(
                s_odom,
                np.array([s_te]),
                a,
                reached=reached,
                collision=collision or out_of_bounds,
                params=self.reward_params,
            )
        if not is_last and near and not contact:
            self._previous_waypoint = self.goal.copy()
            self._waypoint_index += 1
        terminated = contact or reached or out_of_bounds
        truncated = not terminated and self._elapsed_steps >= self._max_steps
        obs = self._observation(state.position, state.velocity)
        info = self._info(state, collision, reached)
        info["out_of_bounds"] = out_of_bounds
        if expert_action is not None:
            info["expert_action"] = expert_action
        return obs, float(reward), terminated, truncated, info

    def expert_action(self) -> npt.NDArray[np.float32]:
        """(3,) the privileged expert's action from the true state now, m/s², {w}.

        Raises:
            ConfigError: when the environment was made without ``privileged_expert``.
        """
        if self._expert is None:
            raise ConfigError("this environment has no privileged expert (privileged_expert=False)")
        state = self._physics.state()
        return np.asarray(
            self._expert.action(state.position, state.velocity, self._waypoint_index),
            dtype=np.float32,
        )

    def _out_of_bounds(self, position: npt.NDArray[np.float64]) -> bool:
        if self._fixed_world is not None or self._confined:
            lo, hi = self._world_bounds
            return bool(np.any(position < lo) or np.any(position > hi))
        half = 0.5 * FLOOR_SIZE_M + OUT_OF_BOUNDS_MARGIN_M
        return bool(
            abs(position[0]) > half or abs(position[1]) > half or position[2] > MAX_TRAINING_Z_M
        )

    def close(self) -> None:
        self._physics.close()
        self.sensor.close()

    # ------------------------------------------------------------------------------ pieces
    def _sense(self, position: npt.NDArray[np.float64], rotation: npt.NDArray[np.float64]) -> None:
        draw = self._draw
        if draw is not NO_RANDOMISATION:  # the LiDAR where its (mis-)mounting puts it
            position = position + rotation @ draw.lidar_offset_body_m
            rotation = rotation @ draw.R_body_lidar
        time_s = self._elapsed_steps * self.decision_dt_s
        self._reading = self.sensor.sense(position, rotation, time_s, self.np_random)

    def _observation(
        self, position: npt.NDArray[np.float64], velocity: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float32]:
        s_odom = odometry_features(self.goal, position, velocity)
        if self.config.task == "oa":
            return np.concatenate([s_odom, self._reading.s_pc]).astype(np.float32)
        s_te = tracking_error(position, self._previous_waypoint, self.goal)
        return np.concatenate([s_odom, [s_te]]).astype(np.float32)

    def _info(self, state: Any, collision: bool, reached: bool) -> dict[str, Any]:
        return {
            "position": state.position.copy(),
            "velocity": state.velocity.copy(),
            "quaternion_xyzw": state.quaternion_xyzw.copy(),
            "goal": self.goal.copy(),
            "collision": bool(collision),
            "reached": bool(reached),
            "is_success": bool(reached),
            "min_distance": self._reading.min_distance_m,  # inf when nothing returned
            "waypoint_index": int(self._waypoint_index),
            "waypoints_reached": int(self._waypoint_index + (1 if reached else 0)),
            "time_s": self._elapsed_steps * self.decision_dt_s,
            **self._reading.info,
        }

    def lidar_points_body(self) -> npt.NDArray[np.float32]:
        """(H, 3) float32 hit points of the latest scan, metres, {b}."""
        return self.sensor.points_lidar()

    @property
    def features_ms(self) -> float:
        """Milliseconds the latest scan took to become ``s_pc`` (kept out of ``info``, which
        must be the same for the same seed and actions)."""
        return self._reading.features_ms

    @property
    def features(self) -> npt.NDArray[np.float32]:
        """``s_pc`` of the latest scan, (N·K,) metres (also present in obstacle-avoidance obs)."""
        return self._reading.s_pc.copy()
