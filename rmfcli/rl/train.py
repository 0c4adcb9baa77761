"""A training run: stages in order, each warm-started from the last, resumable, exported.

Run folder layout::

    <out>/config.yaml          the fully resolved TrainConfig
    <out>/epochs.csv           one row per 2,000-step epoch (all stages)
    <out>/logs/                stable-baselines3 CSV and TensorBoard logs
    <out>/checkpoint/          model.zip, buffer.pkl, state.json (the latest; for --resume)
    <out>/stage-N/policy.pt    the TorchScript policy after stage N
    <out>/stage-N/eval.json    its deterministic evaluation
    <out>/policy.pt            the last stage's policy
    <out>/curves.png           learning curves
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rmfcli.errors import ConfigError, PolicyError
from rmfcli.layer.settings import LayerSettings
from rmfcli.rl.config import TrainConfig, config_from_dict

Log = Callable[[str], None]


@dataclass
class StageResult:
    controller: str
    stage: int
    steps: int
    wall_s: float
    evaluation: dict[str, Any]
    policy_path: Path


def _stage_word(cfg: TrainConfig) -> str:
    return "stage" if cfg.controller == "oa" else "session"


def resolved_config(cfg: TrainConfig) -> dict[str, Any]:
    """The config plus what each stage resolves to (steps, epochs, δ_max, reward): what
    ``--print-config`` shows and what a run writes to ``config.yaml``."""
    from rmfcli.rl.factory import env_config
    from rmfcli.sim.stages import STAGES, TRACKING_DELTA_MAX_M, TRACKING_SESSIONS

    out = cfg.to_dict()
    resolved: dict[str, Any] = {}
    for stage in cfg.stages:
        env_cfg = env_config(cfg, stage)
        reward = env_cfg.reward.to_dict() if env_cfg.reward else {}
        reward = {k: (list(v) if isinstance(v, tuple) else v) for k, v in reward.items()}
        if cfg.controller == "oa":
            epochs, delta_max = STAGES[stage].epochs, STAGES[stage].delta_max_m
        else:
            epochs, delta_max = TRACKING_SESSIONS[stage][0], TRACKING_DELTA_MAX_M
        steps = cfg.stage_steps(stage)
        resolved[f"{_stage_word(cfg)} {stage}"] = {
            "steps": steps,
            "epochs": steps / 2000.0 if cfg.steps or cfg.steps_per_stage else epochs,
            "thesis_epochs": epochs,
            "delta_max_m": delta_max,
            "episode_s": env_cfg.episode_s,
            "decision_hz": env_cfg.decision_hz,
            "reward": reward,
        }
    out["resolved"] = resolved
    return out


def _export(model: Any, cfg: TrainConfig, env_cfg: Any, stage: int, path: Path) -> Path:
    from rmfcli.rl.networks import export_actor
    from rmfcli.rl.policy_file import policy_metadata, save_policy

    module = export_actor(model.actor)
    meta = policy_metadata(
        task=cfg.controller,
        features=env_cfg.features,
        lidar_profile=env_cfg.lidar_profile,
        decision_hz=env_cfg.decision_hz,
        action_scale_mps2=env_cfg.accel_limit_mps2,
        observation_size=env_cfg.observation_size,
        preset=cfg.preset,
        stage=stage,
        steps=int(model.num_timesteps),
        seed=cfg.seed,
        extra={
            "controller": cfg.controller,
            "algo": cfg.algo.name,
            "lidar_noise": cfg.lidar_noise,
            "safety_layer": _pinned(stage_layer(cfg, stage)),
        },
    )
    return save_policy(module, meta, path)


def _init_policy(path: Path, cfg: TrainConfig, env_cfg: Any) -> Any:
    """The ``--init`` policy, loaded and checked against the controller being trained — its
    task, features and network — before anything is written (a refused ``--init`` leaves no
    run folder)."""
    from rmfcli.rl.policy_file import load_policy

    if not path.is_file():
        raise PolicyError(f"--init {path}: no such policy file")
    policy = load_policy(path)
    policy.check_compatible(
        cfg.controller,
        env_cfg.features if cfg.controller == "oa" else None,
        source=f"the {cfg.controller} controller being trained",
    )
    _check_actor_fits(policy, path, cfg, env_cfg)
    return policy


def _actor_parts(policy: Any, path: Path | None) -> tuple[dict[str, Any], Any]:
    """The actor network's weights and the normaliser's ``inv_scale`` of a policy exported by
    ``rmfcli train`` (``rl.networks.ExportedActor``).

    Raises:
        PolicyError: a TorchScript module of another shape (rmfcli metadata on a module that
            is no ``ExportedActor``: no ``mu`` network or no normaliser scale).
    """
    import torch

    try:
        state = dict(policy.module.mu.state_dict())
        inv_scale = policy.module.normalizer.inv_scale
    except (AttributeError, RuntimeError):  # TorchScript raises either for a missing attribute
        inv_scale = None
    if not isinstance(inv_scale, torch.Tensor):
        raise PolicyError(
            f"--init {path}: not an actor exported by `rmfcli train` (no mu network and "
            "normalizer in the module); give the policy.pt of an rmfcli run"
        )
    return state, inv_scale


def _layers(shapes: dict[str, tuple[int, ...]]) -> str:
    """``30 → 128 → 128 → 3`` from a ``nn.Sequential`` MLP's weight shapes."""
    weights = [shape for key, shape in shapes.items() if key.endswith("weight") and len(shape) == 2]
    return " → ".join(str(n) for n in [weights[0][1], *(w[0] for w in weights)]) if weights else "?"


def _check_actor_fits(policy: Any, path: Path, cfg: TrainConfig, env_cfg: Any) -> None:
    """Refuse an ``--init`` actor whose network is not the one this preset builds (the
    stable-baselines3 actor MLP of ``cfg.algo.net_arch``): compared by shapes, layer by layer."""
    import torch
    from stable_baselines3.common.torch_layers import create_mlp

    state, inv_scale = _actor_parts(policy, path)
    size = int(env_cfg.observation_size)
    layers = create_mlp(size, 3, list(cfg.algo.net_arch), torch.nn.ReLU, squash_output=True)
    want = {k: tuple(v.shape) for k, v in torch.nn.Sequential(*layers).state_dict().items()}
    have = {k: tuple(v.shape) for k, v in state.items()}
    if have != want or tuple(inv_scale.shape) != (size,):
        raise PolicyError(
            f"--init {path}: its actor network ({_layers(have)}) does not fit this preset's "
            f"({_layers(want)}); train with the preset it came from, or without --init"
        )


def _init_from_policy(model: Any, policy: Any, path: Path | None) -> None:
    """Copy a loaded policy's actor weights into ``model`` (actor and its target)."""
    import torch

    state, inv_scale = _actor_parts(policy, path)
    try:
        model.actor.mu.load_state_dict(state)
        model.actor_target.mu.load_state_dict(state)
    except RuntimeError as err:
        raise PolicyError(
            f"{path}: its network does not fit this preset's ({err.__class__.__name__})"
        ) from None
    with torch.no_grad():
        model.actor.features_extractor.inv_scale.copy_(inv_scale)


def expert_actions(venv: Any, expert: Any, obs: np.ndarray) -> np.ndarray:
    """(n_envs, 3) the expert's actions now: a function of the observation, or — ``expert`` None —
    the privileged expert inside each environment, which knows its world."""
    if expert is not None:
        return np.asarray(expert(obs), dtype=np.float32)
    return np.stack(venv.env_method("expert_action")).astype(np.float32)


def stage_layer(cfg: TrainConfig, stage: int) -> LayerSettings | None:
    """The layer ``stage`` learns behind and its policy flies behind
    (``ConfinedConfig.safety_filter``, resolved): the confined stage's, no other."""
    from rmfcli.layer.settings import LayerSettings
    from rmfcli.sim.stages import get_stage

    confined = cfg.controller == "oa" and get_stage(stage).confined
    if not confined or cfg.confined.safety_filter is None:
        return None
    return LayerSettings.from_legacy(cfg.confined.safety_filter)


def _pinned(layer: LayerSettings | None) -> dict[str, Any] | None:
    return layer.to_dict() if layer is not None else None


def stage_q_weight(cfg: TrainConfig, stage: int) -> float:
    """α of the actor's Q term in ``stage``: the confined stage's own where it has one."""
    from rmfcli.sim.stages import get_stage

    confined = cfg.controller == "oa" and get_stage(stage).confined
    if confined and cfg.confined.q_weight is not None:
        return cfg.confined.q_weight
    return cfg.algo.q_weight


def collect_demonstrations(
    venv: Any, model: Any, expert: Any, steps: int, noise_std: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Fly the expert (with noise on its actions) for ``steps`` transitions into the model's
    replay buffer; returns the visited observations and the expert's noise-free actions there,
    for behaviour cloning."""
    obs = venv.reset()
    visited, labels = [], []
    n = venv.num_envs
    for _ in range(max(1, steps // n)):
        clean = expert_actions(venv, expert, obs)
        labels.append(clean)
        action = np.clip(clean + rng.normal(0.0, noise_std, (n, 3)), -1.0, 1.0).astype(np.float32)
        next_obs, rewards, dones, infos = venv.step(action)
        real_next = next_obs.copy()
        for i, done in enumerate(dones):
            if done and "terminal_observation" in infos[i]:
                real_next[i] = infos[i]["terminal_observation"]
        model.replay_buffer.add(obs, real_next, action, rewards, dones, infos)
        visited.append(obs)
        obs = next_obs
    return np.concatenate(visited), np.concatenate(labels)


def behaviour_clone(
    model: Any, actions: np.ndarray, observations: np.ndarray, epochs: int, seed: int
) -> float:
    """Supervised regression of the actor onto the expert's (noise-free) ``actions`` at
    ``observations``; final MSE."""
    import torch
    from torch.nn import functional as F

    if epochs <= 0 or not len(observations):
        return float("nan")
    targets = torch.as_tensor(actions, dtype=torch.float32)
    obs = torch.as_tensor(observations, dtype=torch.float32)
    actor = model.actor
    optim = torch.optim.Adam(actor.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(seed)
    loss = torch.tensor(float("nan"))
    actor.set_training_mode(True)
    for _ in range(epochs):
        perm = torch.randperm(len(obs), generator=gen)
        for i in range(0, len(obs), 256):
            idx = perm[i : i + 256]
            loss = F.mse_loss(actor(obs[idx]), targets[idx])
            optim.zero_grad()
            loss.backward()
            optim.step()
    model.actor_target.load_state_dict(model.actor.state_dict())
    return float(loss.item())


def _load_run(out: Path) -> tuple[TrainConfig, dict[str, Any]]:
    cfg_path, state_path = out / "config.yaml", out / "checkpoint" / "state.json"
    if not cfg_path.is_file():
        raise ConfigError(
            f"--resume {out}: not a training run (no config.yaml); start one with --out"
        )
    if not state_path.is_file():
        raise ConfigError(
            f"--resume {out}: the run has no checkpoint yet; start it again with --out"
        )
    try:
        data = yaml.safe_load(cfg_path.read_text())
        data.pop("resolved", None)
        cfg = config_from_dict(data)
        state = json.loads(state_path.read_text())
    except ConfigError as err:  # a value out of its limits (rmfcli.limits), an unknown key
        raise ConfigError(f"--resume {out}: {cfg_path.name}: {err}") from None
    except (yaml.YAMLError, json.JSONDecodeError, AttributeError, TypeError, ValueError) as err:
        raise ConfigError(
            f"--resume {out}: unreadable run files ({err.__class__.__name__})"
        ) from None
    return cfg, state


def train(
    cfg: TrainConfig | None,
    out: Path,
    *,
    resume: bool = False,
    init_policy: Path | None = None,
    log: Log = print,
    show_progress: bool = True,
) -> list[StageResult]:
    """Run (or resume) a training run into ``out``; see the module docstring."""
    import torch
    from stable_baselines3.common.logger import configure

    from rmfcli.outputs import atomic_path, write_json, write_text
    from rmfcli.provenance import provenance, sha256_of
    from rmfcli.rl.callbacks import Checkpoint, EpochStats, save_checkpoint
    from rmfcli.rl.curves import plot_curves
    from rmfcli.rl.evaluation import evaluate
    from rmfcli.rl.factory import env_config, load_model, make_expert, make_model, make_vec_env

    torch.set_num_threads(1)
    state: dict[str, Any] = {}
    if resume:
        cfg, state = _load_run(out)
        log(
            f"resuming {out} at step {state['num_timesteps']} ({_stage_word(cfg)} {state['stage']})"
        )
    elif cfg is None:
        raise ConfigError("a configuration or --resume is needed")
    # Before anything is written: a bad --init must not leave a run folder behind.
    init = _init_policy(init_policy, cfg, env_config(cfg, cfg.stages[0])) if init_policy else None
    created = False
    if not resume:
        created = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
        if (out / "checkpoint" / "state.json").exists():
            raise ConfigError(
                f"{out} already holds a run; --resume {out} to continue it, or choose another --out"
            )
        write_text(out / "config.yaml", yaml.safe_dump(resolved_config(cfg), sort_keys=False))
    try:
        logger = configure(str(out / "logs"), ["csv", "tensorboard"])
        results: list[StageResult] = []
        model: Any = None
        done_stages = set(state.get("done_stages", []))
        for index, stage in enumerate(cfg.stages):
            if stage in done_stages and resume:
                continue
            word = _stage_word(cfg)
            env_cfg = env_config(cfg, stage)
            venv = make_vec_env(
                env_cfg,
                cfg.num_envs,
                seed=cfg.seed + 7919 * index,
                layer=stage_layer(cfg, stage),
            )
            expert = make_expert(cfg, env_cfg)
            stage_steps = cfg.stage_steps(stage)
            t0 = time.perf_counter()
            fresh_stage = True
            if resume and model is None:
                # The checkpoint holds the latest model: mid-way through this stage, or the end of
                # the previous one.
                ckpt = out / "checkpoint"
                model = load_model(cfg, str(ckpt / "model.zip"), venv, expert)
                model.load_replay_buffer(ckpt / "buffer.pkl")
                if state.get("stage") == stage:
                    fresh_stage = False
                    stage_start = int(state["stage_start"])
            elif model is None:
                model = make_model(cfg, env_cfg, venv, expert)
                if init is not None:
                    _init_from_policy(model, init, init_policy)
            else:
                model.set_env(venv)
            if hasattr(model, "expert"):  # also on --resume: the expert is not pickled
                model.expert = expert
                model.q_weight = stage_q_weight(cfg, stage)
            if fresh_stage:
                if index > 0 and not cfg.keep_buffer:
                    model.replay_buffer.reset()
                model.set_logger(logger)
                stage_start = int(model.num_timesteps)
                if cfg.expert.demo_steps > 0:
                    rng = np.random.default_rng(cfg.seed + 31 * stage)
                    visited, labels = collect_demonstrations(
                        venv, model, expert, cfg.expert.demo_steps, cfg.expert.demo_noise_std, rng
                    )
                    mse = behaviour_clone(
                        model, labels, visited, cfg.expert.bc_epochs, cfg.seed + stage
                    )
                    log(
                        f"{word} {stage}: {len(visited)} expert transitions, behaviour cloning MSE {mse:.4f}"
                    )
                    if cfg.expert.critic_warmup_updates > 0:
                        model.train(
                            gradient_steps=cfg.expert.critic_warmup_updates,
                            batch_size=cfg.algo.batch_size,
                        )
            model.set_logger(logger)
            run_state = {
                "stage": stage,
                "stage_start": stage_start,
                "done_stages": sorted(done_stages),
            }
            remaining = stage_start + stage_steps - int(model.num_timesteps)
            if remaining > 0:
                callbacks = [
                    EpochStats(out / "epochs.csv", stage, stage_start, stage_steps, show_progress),
                    Checkpoint(out, cfg.checkpoint_steps, run_state),
                ]
                model.learn(
                    total_timesteps=remaining,
                    callback=callbacks,
                    reset_num_timesteps=False,
                    log_interval=None,
                )
            wall = time.perf_counter() - t0
            stage_dir = out / f"stage-{stage}"
            policy_path = _export(model, cfg, env_cfg, stage, stage_dir / "policy.pt")
            evaluation: dict[str, Any] = {}
            if cfg.eval_episodes > 0:
                from rmfcli.evaluate import TASKS, controller_spec

                # The exported file, flown as every later flight flies it (its safety filter).
                flown = controller_spec(policy_path, None, tasks=TASKS).make()
                evaluation = evaluate(flown, env_cfg, cfg.eval_episodes, seed=cfg.seed)
            evaluation.update(
                {
                    "stage": stage,
                    "steps": stage_steps,
                    "wall_s": wall,
                    "global_step": int(model.num_timesteps),
                    "provenance": provenance(
                        policy=policy_path,
                        layer=_pinned(stage_layer(cfg, stage)),
                        seed=cfg.seed,
                        lidar_noise=env_cfg.lidar_noise.to_dict(),
                        init=None if init_policy is None else str(init_policy),
                        init_sha256=None if init_policy is None else sha256_of(init_policy),
                    ),
                }
            )
            write_json(stage_dir / "eval.json", evaluation)
            done_stages.add(stage)
            save_checkpoint(
                model, out / "checkpoint", {**run_state, "done_stages": sorted(done_stages)}
            )
            venv.close()
            if cfg.eval_episodes > 0:
                log(
                    f"{word} {stage}: {stage_steps} steps in {wall / 60:.1f} min; evaluation over "
                    f"{evaluation['episodes']} episodes: success {evaluation['success_rate']:.0%}, "
                    f"collisions {evaluation['collision_rate']:.0%}"
                )
            results.append(
                StageResult(cfg.controller, stage, stage_steps, wall, evaluation, policy_path)
            )
            with atomic_path(out / "policy.pt") as tmp:
                shutil.copyfile(policy_path, tmp)
            plot_curves(
                out / "epochs.csv",
                out / "curves.png",
                title=f"{cfg.preset} preset, {cfg.controller}",
            )
        return results
    except BaseException:
        # Stopped (SIGINT, SIGTERM, an error) before its first checkpoint: the folder holds
        # nothing to resume from, so none is left behind.
        if created and not (out / "checkpoint" / "state.json").exists():
            shutil.rmtree(out, ignore_errors=True)
        raise
