"""A learned policy (a saved Stable-Baselines3 PPO model) behind the shared policy protocol.

One network is shared by all robots: `act` stacks the robots' observations into one batch and
calls `predict` once. Needs the `train` extra (torch, stable-baselines3).
"""

from __future__ import annotations

import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


class LearnedPolicy:
    """Acts with a PPO model; deterministic (the mode of the action distribution) by default."""

    name = "ppo"

    def __init__(self, model: Any, deterministic: bool = True, label: str = "ppo") -> None:
        self.model = model
        self.deterministic = deterministic
        self.name = label
        self.info: dict[str, Any] = {}
        self._checked_env: int | None = None

    @classmethod
    def load(cls, path: str | Path, deterministic: bool = True, torch_threads: int | None = 1) -> LearnedPolicy:
        """Load a PPO zip; a missing file or anything that is not an SB3 PPO zip raises ValueError.

        `torch_threads` (default 1) is set for the process: a batch of N observations is far
        too small for threads, which only contend with the envs (None leaves torch's default).
        """
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"PPO model file {str(path)!r} does not exist")
        if not zipfile.is_zipfile(path):
            raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 PPO zip (not a zip file)")
        try:
            from stable_baselines3 import PPO
        except ImportError as err:  # pragma: no cover - depends on the install
            raise ValueError("loading a PPO model needs the train extra: pip install -e '.[train]'") from err
        if torch_threads is not None:
            import torch

            torch.set_num_threads(torch_threads)
        try:
            model = PPO.load(path, device="cpu")
        except Exception as err:
            raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 PPO zip: {err}") from None
        return cls(model, deterministic, label=f"ppo:{path}")

    def reset(self, seed: int | None = None) -> None:
        self.info = {}

    def _check_spaces(self, env: Any) -> None:
        base = env.unwrapped
        if self._checked_env == id(base):
            return
        mine = self.model.observation_space
        theirs = base.observation_space(base.possible_agents[0])
        if mine.shape != theirs.shape or not (np.allclose(mine.low, theirs.low) and np.allclose(mine.high, theirs.high)):
            raise ValueError(
                f"the model's observation space (shape {mine.shape}, bounds {float(mine.low.min())}.."
                f"{float(mine.high.max())}) does not match the env's (shape {theirs.shape}, bounds "
                f"{float(theirs.low.min())}..{float(theirs.high.max())}): different N, obs_obstacles or layout?"
            )
        if getattr(self.model.action_space, "n", None) != 3:
            raise ValueError(f"the model's action space {self.model.action_space} is not Discrete(3)")
        self._checked_env = id(base)

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        self._check_spaces(env)
        agents = list(env.unwrapped.possible_agents)
        batch = np.stack([observations[a] for a in agents])
        actions, _ = self.model.predict(batch, deterministic=self.deterministic)
        self.info = {
            "mode": "learned", "leader": None, "messages": 0, "regret": None, "costs": None,
            "decision_time": time.perf_counter() - start,
        }
        return {a: int(x) for a, x in zip(agents, np.asarray(actions).ravel())}
