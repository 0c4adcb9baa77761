"""Callbacks: progress bar and per-epoch statistics, and resumable checkpoints."""

from __future__ import annotations

import csv
import json
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from rmfcli.rl.config import EPOCH_STEPS

EPOCH_FIELDS = [
    "stage",
    "epoch",
    "step",
    "episodes",
    "mean_reward",
    "success_rate",
    "collision_rate",
    "actor_loss",
    "critic_loss",
    "steps_per_s",
]


class EpochStats(BaseCallback):
    """Every epoch (2,000 steps) one row of ``epochs.csv`` and the logger's custom scalars; a
    rich progress bar with steps/s, episode reward, success and collision rates.

    Args:
        csv_path: the epochs file (appended to, so resumed runs keep their history).
        stage: the stage being trained.
        stage_start: global step at which this stage started.
        stage_steps: RL steps of the stage.
        show_progress: draw the bar (off in tests and CI logs).
    """

    def __init__(
        self,
        csv_path: Path,
        stage: int,
        stage_start: int,
        stage_steps: int,
        show_progress: bool = True,
    ) -> None:
        super().__init__()
        self.csv_path = csv_path
        self.stage = stage
        self.stage_start = stage_start
        self.stage_steps = stage_steps
        self.show_progress = show_progress
        self._rewards: list[float] = []
        self._success: list[bool] = []
        self._collision: list[bool] = []
        self._recent: deque[tuple[float, bool, bool]] = deque(maxlen=100)
        self._epoch_t0 = time.perf_counter()
        self._epoch_step0 = 0
        self._progress: Any = None
        self._task: Any = None

    def _on_training_start(self) -> None:
        self._epoch_step0 = self.num_timesteps
        self._epoch_t0 = time.perf_counter()
        if self.show_progress:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn(f"stage {self.stage}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]:>6.0f} steps/s"),
                TextColumn("R {task.fields[reward]:>8.2f}"),
                TextColumn("success {task.fields[success]:>4.0%}"),
                TextColumn("collision {task.fields[collision]:>4.0%}"),
                TimeRemainingColumn(),
            )
            self._progress.start()
            self._task = self._progress.add_task(
                "train",
                total=self.stage_steps,
                completed=self.num_timesteps - self.stage_start,
                rate=0.0,
                reward=0.0,
                success=0.0,
                collision=0.0,
            )

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            episode = info.get("episode")
            if episode is not None:
                row = (
                    float(episode["r"]),
                    bool(info.get("is_success")),
                    bool(info.get("collision")),
                )
                self._recent.append(row)
                self._rewards.append(row[0])
                self._success.append(row[1])
                self._collision.append(row[2])
        if self.num_timesteps - self._epoch_step0 >= EPOCH_STEPS:
            self._end_epoch()
        if self._progress is not None and self.n_calls % 50 == 0:
            recent = np.array(self._recent, dtype=np.float64).reshape(-1, 3)
            elapsed = max(time.perf_counter() - self._epoch_t0, 1e-9)
            self._progress.update(
                self._task,
                completed=self.num_timesteps - self.stage_start,
                rate=(self.num_timesteps - self._epoch_step0) / elapsed,
                reward=float(recent[:, 0].mean()) if len(recent) else 0.0,
                success=float(recent[:, 1].mean()) if len(recent) else 0.0,
                collision=float(recent[:, 2].mean()) if len(recent) else 0.0,
            )
        return True

    def _losses(self) -> dict[str, float]:
        losses = dict(getattr(self.model, "last_losses", {}) or {})
        for key in ("actor_loss", "critic_loss"):
            value = self.model.logger.name_to_value.get(f"train/{key}")
            if key not in losses and value is not None:
                losses[key] = float(value)
        return losses

    def _end_epoch(self) -> None:
        elapsed = max(time.perf_counter() - self._epoch_t0, 1e-9)
        losses = self._losses()
        n = len(self._rewards)
        row = {
            "stage": self.stage,
            "epoch": (self.num_timesteps - self.stage_start) // EPOCH_STEPS,
            "step": self.num_timesteps,
            "episodes": n,
            "mean_reward": float(np.mean(self._rewards)) if n else float("nan"),
            "success_rate": float(np.mean(self._success)) if n else float("nan"),
            "collision_rate": float(np.mean(self._collision)) if n else float("nan"),
            "actor_loss": losses.get("actor_loss", float("nan")),
            "critic_loss": losses.get("critic_loss", float("nan")),
            "steps_per_s": (self.num_timesteps - self._epoch_step0) / elapsed,
        }
        new = not self.csv_path.exists()
        with self.csv_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=EPOCH_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)
        for key in ("mean_reward", "success_rate", "collision_rate", "steps_per_s"):
            self.logger.record(f"epoch/{key}", row[key])
        self.logger.dump(self.num_timesteps)
        self._rewards, self._success, self._collision = [], [], []
        self._epoch_step0 = self.num_timesteps
        self._epoch_t0 = time.perf_counter()

    def _on_training_end(self) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=self.num_timesteps - self.stage_start)
            self._progress.stop()


class Checkpoint(BaseCallback):
    """Every ``every`` steps: the model, its replay buffer and the run state, written
    atomically into ``<run>/checkpoint/`` so that ``--resume`` continues a killed run.
    """

    def __init__(self, run_dir: Path, every: int, state: dict[str, Any]) -> None:
        super().__init__()
        self.dir = run_dir / "checkpoint"
        self.every = every
        self.state = state
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last >= self.every:
            save_checkpoint(self.model, self.dir, self.state)
            self._last = self.num_timesteps
        return True


def save_checkpoint(model: Any, directory: Path, state: dict[str, Any]) -> None:
    """``model.zip``, ``buffer.pkl`` and ``state.json`` (``state`` and the step count) into
    ``directory``, swapped in whole (``rmfcli.outputs.swapped_folder``): a kill at any moment
    leaves the previous checkpoint or this one, never a model and a buffer of different steps.
    """
    from rmfcli.outputs import swapped_folder

    directory.parent.mkdir(parents=True, exist_ok=True)
    with swapped_folder(directory) as tmp:
        model.save(tmp / "model.zip")
        model.save_replay_buffer(tmp / "buffer.pkl")
        data = {**state, "num_timesteps": int(model.num_timesteps)}
        (tmp / "state.json").write_text(json.dumps(data, indent=2))
