"""The parts of PPO training on this env that are not PPO itself: vector envs, checkpoints a run
can resume from, evaluation on the paper scenario during training, and a progress bar.

`scripts/train_ppo.py` puts them together. A run folder holds `args.json`, `model.zip`,
`checkpoints/ppo_<timesteps>.zip`, `evaluations.csv`, `learning_curve.png`, `run.json` and
(when tensorboard is installed) `tensorboard/`. Needs the `train` extra.
"""

from __future__ import annotations

import functools
import io
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from tqdm.auto import tqdm

import gt_tracking_env
from baselines.learned import LearnedPolicy, SavedModel, read_ppo_zip
from gt_tracking_env import EnvConfig

from . import figures
from .files import atomic_write
from .metrics import TRAINING_METRICS
from . import run_records
from .run_records import CURVE, EVALUATIONS, read_evaluations, write_evaluations
from .vector import BatchedVecEnv, ParallelEnvVec, SubprocParallelEnvVec

CHECKPOINTS = "checkpoints"


def without_log_folder(model: Any) -> Any:
    """`model` (an SB3 algorithm) logging nowhere: without a logger of its own, SB3's `learn`
    makes an empty `SB3-<date>` folder in the system's temp folder at every run."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def make_vec_env(env_config: EnvConfig, n_envs: int, n_workers: int = 0, reward_scale: float = 1.0,
                 batched: bool = False) -> VecEnv:
    """`n_envs` copies of the env, each robot one slot, wrapped in SB3's `VecMonitor`.

    Args:
        env_config: the env's configuration.
        n_envs: env copies (slots = n_envs × n_robots).
        n_workers: 0 steps all copies in this process; k > 0 spreads them over k processes.
        reward_scale: factor on the rewards PPO sees.
        batched: the copies as the worlds of one batched env (`BatchedVecEnv`), stepped in one
            compiled call (no workers).
    """
    if batched:
        if n_workers:
            raise ValueError(f"a batched vec env steps in this process; n_workers must be 0, got {n_workers}")
        return VecMonitor(BatchedVecEnv(gt_tracking_env.batched_env(n_envs, **env_config.kwargs()), reward_scale))
    fns = [functools.partial(gt_tracking_env.parallel_env, **env_config.kwargs()) for _ in range(n_envs)]
    if n_workers:
        venv: VecEnv = SubprocParallelEnvVec(fns, n_workers=n_workers, reward_scale=reward_scale)
    else:
        venv = ParallelEnvVec(fns, reward_scale=reward_scale)
    return VecMonitor(venv)


# --- checkpoints -----------------------------------------------------------------------------


def checkpoint_path(out: Path, timesteps: int) -> Path:
    return Path(out) / CHECKPOINTS / f"ppo_{timesteps:010d}.zip"


def latest_checkpoint(out: Path) -> Path | None:
    """The checkpoint with the most timesteps in a run folder, or None."""
    found = sorted((Path(out) / CHECKPOINTS).glob("ppo_*.zip"))
    return found[-1] if found else None


def intact_checkpoint(out: Path) -> tuple[Path, SavedModel, list[tuple[Path, str]]] | None:
    """The newest checkpoint that reads back whole (as `read_ppo_zip` reads it: no pickle), with
    the damaged newer ones and why; None when no checkpoint is intact."""
    damaged = []
    for path in sorted((Path(out) / CHECKPOINTS).glob("ppo_*.zip"), reverse=True):
        try:
            saved = read_ppo_zip(path)
            if saved.optimizer is None:
                raise ValueError("it lacks the optimizer state")
            return path, saved, damaged
        except ValueError as err:
            damaged.append((path, str(err)))
    return None


def save_model(model: Any, path: Path) -> Path:
    """Save atomically (an interrupted save never leaves a half-written zip)."""
    buffer = io.BytesIO()
    model.save(buffer)
    atomic_write(path, buffer.getvalue())
    return path


class CheckpointEvery(BaseCallback):
    """Saves the model every `every` timesteps, keeping the newest `keep` checkpoints.

    Saves happen at the start of a rollout, right after a PPO update, so the saved
    parameters and `num_timesteps` agree and a resumed run repeats no update.
    """

    def __init__(self, out: Path, every: int, keep: int = 2) -> None:
        super().__init__()
        self.out, self.every, self.keep = Path(out), int(every), int(keep)
        self.last = 0

    def _on_training_start(self) -> None:
        self.last = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps - self.last >= self.every:
            self.save()

    def _on_training_end(self) -> None:
        if self.model.num_timesteps != self.last:
            self.save()  # so --resume with a larger --total-timesteps continues from the end

    def save(self) -> Path:
        path = save_model(self.model, checkpoint_path(self.out, self.model.num_timesteps))
        self.last = self.model.num_timesteps
        for old in sorted((self.out / CHECKPOINTS).glob("ppo_*.zip"))[: -self.keep]:
            old.unlink()
        return path

    def _on_step(self) -> bool:
        return True


# --- evaluation during training --------------------------------------------------------------


class PaperEvaluation(BaseCallback):
    """Every `every` timesteps (and at the start and end of training) evaluates the model on
    the paper scenario, appends a row to `evaluations.csv`, logs `eval/*` to SB3's logger
    (TensorBoard) and redraws `learning_curve.png`.

    Args:
        out: the run folder.
        every: timesteps between evaluations.
        env: the evaluation env (the paper scenario with the model's N, parameters and formation).
        seeds: jittered episodes besides the canonical one.
        references: baseline metrics drawn as horizontal lines (policy → metric → value).
        resume: keep the evaluations.csv rows up to the model's timesteps (else start anew).
    """

    def __init__(
        self, out: Path, every: int, env: EnvConfig, seeds: Sequence[int] = (), init_noise: float = 0.05,
        references: dict[str, dict[str, float]] | None = None, verbose: int = 0, resume: bool = False,
    ) -> None:
        super().__init__(verbose)
        self.out, self.every, self.resume = Path(out), int(every), resume
        self.kwargs = {"env": env, "seeds": tuple(seeds), "init_noise": init_noise}
        self.references = references or {}
        self.rows: list[dict[str, float]] = []
        self.last = -1

    def _on_training_start(self) -> None:
        # a resumed run keeps the rows up to its checkpoint; a new run starts a new record
        rows = read_evaluations(self.out / EVALUATIONS) if self.resume else []
        self.rows = [r for r in rows if r["timesteps"] <= self.model.num_timesteps]
        self.last = int(self.rows[-1]["timesteps"]) if self.rows else -1
        if not self.rows:
            self.evaluate()

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps - self.last >= self.every:
            self.evaluate()

    def _on_training_end(self) -> None:
        if self.model.num_timesteps != self.last:
            self.evaluate()

    def evaluate(self) -> dict[str, float]:
        start = time.perf_counter()
        policy = LearnedPolicy(self.model, deterministic=True)
        row = {"timesteps": float(self.model.num_timesteps), **run_records.evaluate_policy(policy, **self.kwargs)}
        row["eval_seconds"] = time.perf_counter() - start
        self.rows.append(row)
        self.last = self.model.num_timesteps
        for key in TRAINING_METRICS:
            self.logger.record(f"eval/{key}", row[key])
        write_evaluations(self.out / EVALUATIONS, self.rows)
        figures.learning_curve(self.rows, self.out / CURVE, self.references)
        if self.verbose:
            tqdm.write(f"eval @ {self.model.num_timesteps:,} steps: I_MAX {row['i_max_mean']:.2f}, "
                       f"formation err {row['formation_error_mean']:.3f} m, collisions {row['collisions_total']:.0f}")
        return row

    def _on_step(self) -> bool:
        return True


class ProgressBar(BaseCallback):
    """A tqdm bar over timesteps that starts where a resumed run left off."""

    def __init__(self, enabled: bool = True) -> None:
        super().__init__()
        self.enabled = enabled
        self.bar: Any = None

    def _on_training_start(self) -> None:
        total = self.locals["total_timesteps"]  # SB3 has added the timesteps already done
        self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step", disable=not self.enabled,
                        dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()
