"""TD3 with an expert term in the actor loss.

stable-baselines3 offers no hook (callback or otherwise) into the actor loss, so this subclass
overrides ``train`` and changes exactly one line of TD3's: the actor minimises

    −α / mean|Q| · Q₁(s, π(s)) + w · ‖π(s) − π_E(s)‖²

(TD3+BC, Fujimoto & Gu 2021, with the expert π_E queried on every sampled state rather than the
buffer's actions — the expert is a function of the observation, so it labels the learner's own
states as DAgger does). With w = 0 and α = 0 it is plain TD3 with the usual −Q loss. Measured
on a stage-1/2 prototype (MEASURED.md): plain TD3 fine-tuning of a cloned actor collapsed to
≈ 50 % success while the expert term held 98–100 %.

The privileged expert of the confined stage knows the world, which the observation does not
hold, so it cannot be queried on a sampled observation: the environment labels each state as
it is visited (``info["expert_action"]``), ``LabelledReplayBuffer`` keeps the label with the
transition, and the expert term uses the labels of the sampled batch (rows without one — a
carried-over stage-4 buffer — are left out of the term).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

ExpertFn = Callable[[np.ndarray], np.ndarray]
LABEL_KEY = "expert_action"


class LabelledReplayBuffer(ReplayBuffer):
    """A replay buffer that also keeps ``info["expert_action"]`` of each transition: the
    privileged expert's (3,) action at the transition's observation; NaN where there is none.

    After ``sample``, ``last_labels`` holds the batch's labels (B, 3) float32.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.labels = np.full((self.buffer_size, self.n_envs, 3), np.nan, dtype=np.float32)
        self.last_labels = np.zeros((0, 3), dtype=np.float32)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        self.labels[self.pos] = np.nan
        for i, info in enumerate(infos):
            if LABEL_KEY in info:
                self.labels[self.pos, i] = info[LABEL_KEY]
        super().add(obs, next_obs, action, reward, done, infos)

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "labels"):
            self.labels[:] = np.nan

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> ReplayBufferSamples:
        # ReplayBuffer._get_samples with the environment indices kept for the labels.
        envs = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        self.last_labels = self.labels[batch_inds, envs]
        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, envs, :]
        else:
            next_obs = self.next_observations[batch_inds, envs, :]
        data = (
            self._normalize_obs(self.observations[batch_inds, envs, :], env),
            self.actions[batch_inds, envs, :],
            self._normalize_obs(next_obs, env),
            (self.dones[batch_inds, envs] * (1 - self.timeouts[batch_inds, envs])).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, envs].reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))


class ExpertRegularizedTD3(TD3):
    """TD3 whose actor loss also pulls towards an expert; see the module docstring.

    Extra keyword arguments:
        expert: observation batch (B, obs) → expert action batch (B, 3), numpy; None = the
            labels of a ``LabelledReplayBuffer`` where it holds some, else no term.
        expert_weight: w.
        q_weight: α; 0 keeps TD3's plain −Q loss.
    """

    def __init__(
        self,
        *args: Any,
        expert: ExpertFn | None = None,
        expert_weight: float = 0.0,
        q_weight: float = 0.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.expert = expert
        self.expert_weight = expert_weight
        self.q_weight = q_weight
        self.last_losses: dict[str, float] = {}

    def _excluded_save_params(self) -> list[str]:
        # The expert is rebuilt from the config on load; it need not be pickled.
        return [*super()._excluded_save_params(), "expert"]

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses, expert_losses = [], [], []
        use_expert = self.expert_weight > 0
        for _ in range(gradient_steps):
            self._n_updates += 1
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            with th.no_grad():
                noise = replay_data.actions.clone().data.normal_(0, self.target_policy_noise)
                noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (self.actor_target(replay_data.next_observations) + noise).clamp(
                    -1, 1
                )
                next_q = th.cat(
                    self.critic_target(replay_data.next_observations, next_actions), dim=1
                )
                next_q, _ = th.min(next_q, dim=1, keepdim=True)
                target_q = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q
            current_q = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = sum(F.mse_loss(q, target_q) for q in current_q)
            assert isinstance(critic_loss, th.Tensor)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:
                pi = self.actor(replay_data.observations)
                q = self.critic.q1_forward(replay_data.observations, pi)
                if self.q_weight > 0:
                    lam = self.q_weight / q.abs().mean().detach().clamp(min=1e-6)
                    actor_loss = -lam * q.mean()
                else:
                    actor_loss = -q.mean()
                target, rows = (
                    self._expert_targets(replay_data.observations) if use_expert else (None, None)
                )
                if target is not None and rows is not None:
                    expert_loss = F.mse_loss(pi[rows], target[rows])
                    expert_losses.append(expert_loss.item())
                    actor_loss = actor_loss + self.expert_weight * expert_loss
                actor_losses.append(actor_loss.item())
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(
                    self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0
                )
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.last_losses = {"critic_loss": float(np.mean(critic_losses))}
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
            self.last_losses["actor_loss"] = float(np.mean(actor_losses))
        if expert_losses:
            self.logger.record("train/expert_loss", np.mean(expert_losses))
            self.last_losses["expert_loss"] = float(np.mean(expert_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))

    def _expert_targets(self, observations: th.Tensor) -> tuple[th.Tensor | None, th.Tensor | None]:
        """The expert's actions on the sampled batch and the rows that have one."""
        if self.expert is not None:
            target = th.as_tensor(self.expert(observations.cpu().numpy()), dtype=th.float32)
            return target, th.ones(len(target), dtype=th.bool)
        labels = getattr(self.replay_buffer, "last_labels", None)
        if labels is None or not len(labels):
            return None, None
        rows = np.isfinite(labels).all(axis=1)
        if not rows.any():
            return None, None
        return th.as_tensor(np.nan_to_num(labels)), th.as_tensor(rows)
