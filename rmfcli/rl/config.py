"""Training configuration: typed, frozen sections, two presets, YAML in and out.

``thesis`` reproduces the thesis exactly (Tables 7.1/7.2/7.4/7.5, Eq. 7.1/7.2: DDPG, 2 × 64
ReLU, tanh, Adam, lr 1e-5, batch 32, γ 0.99, τ 0.001, N(0, 0.1²) noise, epochs of 2,000 steps).
``default`` keeps the thesis' observation, action and reward *structure* and learns from the
vortex-field expert (``controllers.VORTEX_FIELD``; docs/training.md says why and what was
measured).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

import yaml

from rmfcli import limits
from rmfcli.errors import ConfigError

Preset = Literal["default", "thesis"]
Controller = Literal["oa", "tracking"]
EPOCH_STEPS = 2000


@dataclass(frozen=True)
class AlgoConfig:
    """The learner (stable-baselines3).

    Attributes:
        name: ``ddpg`` (the thesis) or ``td3`` (with an optional expert term, below).
        learning_rate: Adam step size of actor and critic.
        batch_size / gamma / tau: the usual.
        buffer_size: replay transitions kept.
        learning_starts: transitions collected before the first update.
        action_noise_std: σ of the Gaussian exploration noise.
        net_arch: hidden layers of actor and critic (ReLU; the actor ends in tanh).
        n_steps: multi-step returns.
        policy_delay / target_policy_noise: TD3's; DDPG uses 1 and 0.
        expert_weight: weight of the expert term ‖π(s) − π_E(s)‖² in the actor loss; 0 = none.
        q_weight: α of TD3+BC: the Q term is scaled by α / mean|Q|.
    """

    name: Literal["ddpg", "td3"] = "td3"
    learning_rate: float = 1e-3
    batch_size: int = 256
    gamma: float = 0.98
    tau: float = 0.005
    buffer_size: int = 300_000
    learning_starts: int = 1000
    action_noise_std: float = 0.1
    net_arch: tuple[int, ...] = (128, 128)
    n_steps: int = 1
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    expert_weight: float = 1.0
    q_weight: float = 0.25

    def __post_init__(self) -> None:
        limits.check_fields("algo.", self, limits.ALGO)
        arch = self.net_arch
        if not isinstance(arch, tuple) or not 1 <= len(arch) <= limits.MAX_LAYERS:
            shown = f"{arch!r}"[:60]
            raise ConfigError(
                f"algo.net_arch must be 1 … {limits.MAX_LAYERS} hidden layer widths, got {shown}"
            )
        for width in arch:
            limits.LAYER_WIDTH.check("algo.net_arch's widths", width)


@dataclass(frozen=True)
class ExpertConfig:
    """Demonstrations from the non-learned expert, before reinforcement learning.

    Attributes:
        demo_steps: expert transitions collected per stage (into the replay buffer); 0 = none.
        demo_noise_std: σ of noise added to the expert's actions while collecting, so that the
            demonstrations also show how to recover.
        bc_epochs: epochs of supervised behaviour cloning of the actor on them.
        critic_warmup_updates: learner updates on the demonstrations before flying.
    """

    demo_steps: int = 10_000
    demo_noise_std: float = 0.3
    bc_epochs: int = 30
    critic_warmup_updates: int = 2000

    def __post_init__(self) -> None:
        limits.check_fields("expert.", self, limits.EXPERT)


@dataclass(frozen=True)
class RewardScale:
    """Rescaling of the thesis' reward terms (Eq. 6.8–6.10), structure unchanged.

    Attributes:
        dense: factor on r_quad + r_obst (and r_te).
        goal: factor on r_goal.
        collision: factor on r_collision.
    """

    dense: float = 0.1
    goal: float = 1.0
    collision: float = 10.0

    def __post_init__(self) -> None:
        limits.check_fields("reward_scale.", self, limits.REWARD_SCALE)


@dataclass(frozen=True)
class ConfinedConfig:
    """What the confined-space stage (5) adds: the privileged expert and domain randomisation.

    Attributes:
        privileged_expert: learn from the expert that knows the world (a shortest path on a
            voxel grid followed by a tracking law) instead of the vortex field.
        lidar_noise: ``LidarNoise`` fields for this stage (over ``TrainConfig.lidar_noise``).
        randomisation: ``Randomisation`` fields (force disturbance, action latency, LiDAR
            mounting) for this stage.
        q_weight: α of the actor's Q term in this stage (None: ``algo.q_weight``). The
            privileged expert is right where the critic, fitting sparse goals in cluttered
            rock, is not yet: a small α leaves the expert term in charge (DAgger).
        safety_filter: ``SafetyParams`` fields of the LiDAR safety filter
            (``rmfcli.layer.filter``) the policy learns behind in this stage, over the code's
            defaults ({} = the defaults; None = none), and ``detour`` (true or false: whether
            flight adds the detour). The policy file pins the layer resolved
            (``rmfcli.layer.settings``), so every later flight applies exactly it.
    """

    privileged_expert: bool = True
    lidar_noise: dict[str, float] = field(default_factory=dict)
    randomisation: dict[str, float] = field(default_factory=dict)
    q_weight: float | None = None
    safety_filter: dict[str, float] | None = None

    def __post_init__(self) -> None:
        from rmfcli.sim.lidar import LidarNoise
        from rmfcli.sim.randomisation import Randomisation

        if self.q_weight is not None:
            limits.WEIGHT.check("confined.q_weight", self.q_weight)
        _fields_of(LidarNoise, self.lidar_noise, "confined.lidar_noise")
        _fields_of(Randomisation, self.randomisation, "confined.randomisation")
        if self.safety_filter is not None:
            from rmfcli.layer.settings import LayerSettings

            LayerSettings.from_legacy(self.safety_filter)  # refuses unknown or bad settings


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run.

    Attributes:
        preset: ``default`` or ``thesis``.
        controller: ``oa`` (obstacle avoidance) or ``tracking``.
        stages: the stages (or tracking sessions) to run, in order.
        steps: reinforcement-learning steps per stage; None = the stage's thesis epochs × 2,000.
        seed: seeds the environments, the learner and the evaluation.
        num_envs: environments stepped in parallel (subprocesses when > 1).
        eval_episodes: deterministic evaluation episodes after each stage.
        checkpoint_steps: a resumable checkpoint every this many steps.
        keep_buffer: carry the replay buffer from one stage to the next (§5.3.1).
        lidar_profile: simulated sensor during training.
        features: ``FeatureParams`` fields of the ``s_pc`` layout ({} = the thesis' 8 × 3 over
            ±22.5°); e.g. the wide field's {elevation_min_deg: -45, elevation_max_deg: 45}.
        lidar_noise: ``LidarNoise`` fields (range_std_m, dropout_prob, spurious_prob,
            spurious_max_range_m) for training with corrupted scans (thesis §8.5); {} = clean.
        algo / expert / reward_scale: see their sections.
    """

    preset: Preset = "default"
    controller: Controller = "oa"
    stages: tuple[int, ...] = (1,)
    steps: int | None = None
    seed: int = 0
    num_envs: int = 1
    eval_episodes: int = 100
    checkpoint_steps: int = 10_000
    keep_buffer: bool = True
    lidar_profile: str = "os1-64"
    features: dict[str, Any] = field(default_factory=dict)
    lidar_noise: dict[str, float] = field(default_factory=dict)
    steps_per_stage: dict[int, int] = field(default_factory=dict)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    reward_scale: RewardScale = field(default_factory=RewardScale)
    confined: ConfinedConfig = field(default_factory=ConfinedConfig)

    def __post_init__(self) -> None:
        valid = (1, 2, 3, 4, 5) if self.controller == "oa" else (1, 2)
        word = "stage" if self.controller == "oa" else "session"
        for s in self.stages:
            if s not in valid:
                raise ConfigError(
                    f"unknown {word} {s!r} for the {self.controller} controller; "
                    f"{word}s are {', '.join(map(str, valid))}"
                )
        limits.check_fields("", self, limits.TRAIN)
        for stage, steps in self.steps_per_stage.items():
            limits.STEPS.check(f"steps_per_stage.{stage}", steps)
        from rmfcli.features import FeatureParams
        from rmfcli.sim.lidar import LidarNoise

        _fields_of(FeatureParams, self.features, "features")
        _fields_of(LidarNoise, self.lidar_noise, "lidar_noise")

    def stage_steps(self, stage: int) -> int:
        """RL steps of ``stage``: --steps, else the preset's per-stage budget."""
        if self.steps is not None:
            return self.steps
        if stage in self.steps_per_stage:
            return self.steps_per_stage[stage]
        from rmfcli.sim.stages import STAGES, TRACKING_SESSIONS

        epochs = STAGES[stage].epochs if self.controller == "oa" else TRACKING_SESSIONS[stage][0]
        return epochs * EPOCH_STEPS

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["stages"] = list(self.stages)
        d["algo"]["net_arch"] = list(self.algo.net_arch)
        return d

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def _fields_of(cls: type, data: Any, where: str) -> Any:
    """``cls(**data)`` — a settings class whose own checks refuse bad values — for a mapping
    of the config that holds its fields; what is no such mapping, or names no field of it, is
    a ``ConfigError`` naming ``where``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping of settings, got {data!r}"[:160])
    known = {f.name for f in fields(cls)}
    unknown = sorted(map(str, set(data) - known))
    if unknown:
        raise ConfigError(
            f"unknown key(s) {', '.join(unknown)} in {where}; known: {', '.join(sorted(known))}"
        )
    try:
        return cls(**data)
    except ConfigError as err:  # "sectors must be …" → "features.sectors must be …"
        message = str(err)
        named = message.split(" ", 1)[0] in known
        raise ConfigError(f"{where}.{message}" if named else f"{where}: {message}") from None
    except (TypeError, ValueError, OverflowError) as err:  # a value of the wrong kind
        raise ConfigError(f"{where}: {err}") from None


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    known = {f.name for f in fields(cls)}
    unknown = set(data) - known
    if unknown:
        raise ConfigError(
            f"unknown key(s) {', '.join(sorted(unknown))} in {where}; known: {', '.join(sorted(known))}"
        )
    return cls(**data)


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """The inverse of ``TrainConfig.to_dict``; unknown keys (nested too) are refused."""
    data = dict(data)
    sections = {
        "algo": AlgoConfig,
        "expert": ExpertConfig,
        "reward_scale": RewardScale,
        "confined": ConfinedConfig,
    }
    for key, cls in sections.items():
        if key in data:
            section = dict(data[key] or {})
            if "net_arch" in section:
                section["net_arch"] = tuple(section["net_arch"])
            data[key] = _build(cls, section, f"config section {key!r}")
    if "stages" in data:
        data["stages"] = tuple(data["stages"])
    if "steps_per_stage" in data:
        # Keys are stage numbers (YAML may give them as text); the values' limits are the
        # config's own check.
        data["steps_per_stage"] = {
            int(k) if isinstance(k, str) and k.isdigit() else k: v
            for k, v in (data["steps_per_stage"] or {}).items()
        }
    cfg: TrainConfig = _build(TrainConfig, data, "the config")
    return cfg


# The randomisation a real flight needs (issue 10; docs/training.md measures each part): the
# noise the shipped policy is checked against, a push of up to 0.3 N (6 % of the weight) that
# wanders, up to one decision of latency, the LiDAR up to 3 cm and 2° off its nominal mount.
DEFAULT_CONFINED = ConfinedConfig(
    privileged_expert=True,
    q_weight=0.05,
    lidar_noise={"range_std_m": 0.02, "dropout_prob": 0.05, "spurious_prob": 0.0002},
    randomisation={
        "force_max_n": 0.3,
        "force_walk_n": 0.02,
        "latency_max": 1.0,
        "mount_offset_max_m": 0.03,
        "mount_tilt_max_deg": 2.0,
    },
    # The policy learns behind the filter it will fly behind (docs/training.md).
    safety_filter={},
)


def preset_config(
    preset: str, controller: Controller, stages: tuple[int, ...], **overrides: Any
) -> TrainConfig:
    """The resolved configuration of ``preset`` for ``controller`` and ``stages``."""
    if preset == "thesis":
        base = TrainConfig(
            preset="thesis",
            controller=controller,
            stages=stages,
            algo=AlgoConfig(
                name="ddpg",
                learning_rate=1e-5,
                batch_size=32,
                gamma=0.99,
                tau=0.001,
                buffer_size=1_000_000,
                learning_starts=100,
                action_noise_std=0.1,
                net_arch=(64, 64),
                n_steps=1,
                policy_delay=1,
                target_policy_noise=0.0,
                expert_weight=0.0,
                q_weight=0.0,
            ),
            expert=ExpertConfig(demo_steps=0, bc_epochs=0, critic_warmup_updates=0),
            reward_scale=RewardScale(dense=1.0, goal=1.0, collision=1.0),
            keep_buffer=False,
            # The thesis learns from nothing but its reward, in confined space too.
            confined=ConfinedConfig(privileged_expert=False),
        )
    elif preset == "default":
        budget = (
            {1: 20_000, 2: 30_000, 3: 30_000, 4: 30_000, 5: 60_000}
            if controller == "oa"
            else {1: 20_000, 2: 20_000}
        )
        base = TrainConfig(
            preset="default",
            controller=controller,
            stages=stages,
            steps_per_stage=budget,
            confined=DEFAULT_CONFINED,
        )
    else:
        raise ConfigError(f"unknown preset {preset!r}; presets are default, thesis")
    try:
        return replace(base, **{k: v for k, v in overrides.items() if v is not None})
    except TypeError as err:
        raise ConfigError(str(err)) from None
