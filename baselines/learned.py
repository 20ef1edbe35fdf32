"""A learned policy (a saved Stable-Baselines3 PPO model) behind the shared policy protocol.

One network is shared by all robots: `act` stacks the robots' observations into one batch and
calls `predict` once. Needs the `train` extra (torch, stable-baselines3).

Loading runs no code from the file. An SB3 zip holds a JSON `data` file, in which SB3 pickles
what JSON cannot hold (the spaces, the learning-rate and clip schedules, the policy class,
buffers), and the network weights as torch tensors. `read_ppo_zip` reads the JSON without
unpickling any of it, takes only plain values from it (the observation shape, the number of
actions, `net_arch`), and loads the weights with `torch.load(weights_only=True)`; a model
whose network needs anything else (a custom activation or policy class, which only pickle can
carry) is refused with its name. The observation *bounds* are not in the readable part, so
only the shape is checked against the env (the network does not use the bounds).
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

#: policy_kwargs a saved model may carry (plain JSON values only).
READABLE_POLICY_KWARGS = ("net_arch",)


class SavedModel:
    """What `read_ppo_zip` takes from a zip: plain values and tensors, never pickles."""

    def __init__(self, data: dict[str, Any], weights: dict[str, Any], optimizer: dict[str, Any] | None) -> None:
        self.data, self.weights, self.optimizer = data, weights, optimizer

    @property
    def num_timesteps(self) -> int:
        return int(self.data.get("num_timesteps", 0))

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return tuple(int(x) for x in self.data["observation_space"]["_shape"])

    @property
    def n_actions(self) -> int:
        return int(self.data["action_space"]["n"])

    @property
    def net_arch(self) -> Any:
        return self.data.get("policy_kwargs", {}).get("net_arch")


def read_ppo_zip(path: str | Path) -> SavedModel:
    """The readable parts of an SB3 PPO zip; ValueError (one line) for anything else."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"PPO model file {str(path)!r} does not exist")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 PPO zip (not a zip file)")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            missing = {"data", "policy.pth"} - names
            if missing:
                raise ValueError(f"it lacks {sorted(missing)}")
            data = json.loads(archive.read("data").decode())
            weights = torch.load(io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True)
            optimizer = None
            if "policy.optimizer.pth" in names:
                optimizer = torch.load(io.BytesIO(archive.read("policy.optimizer.pth")), map_location="cpu",
                                       weights_only=True)
        if not isinstance(data, dict) or not isinstance(weights, dict):
            raise ValueError("its data or weights are not of SB3's form")
        kwargs = data.get("policy_kwargs", {})
        if not isinstance(kwargs, dict) or ":serialized:" in kwargs:
            raise ValueError("its policy_kwargs can only be read by unpickling them, which is refused")
        extra = sorted(set(kwargs) - set(READABLE_POLICY_KWARGS))
        if extra:
            raise ValueError(f"its policy_kwargs {extra} can only be rebuilt by unpickling, which is refused")
        model = SavedModel(data, weights, optimizer)
        model.observation_shape, model.n_actions  # noqa: B018 - the readable fields must be there
    except (ValueError, KeyError, TypeError, RuntimeError, EOFError, zipfile.BadZipFile, UnicodeDecodeError,
            json.JSONDecodeError, OSError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 PPO zip we can load: {message}") from None
    return model


def load_policy_network(path: str | Path) -> Any:
    """The actor-critic network of a saved PPO model, rebuilt from plain values and weights."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    saved = read_ppo_zip(path)
    kwargs = {"net_arch": saved.net_arch} if saved.net_arch is not None else {}
    try:
        policy = ActorCriticPolicy(
            spaces.Box(-np.inf, np.inf, saved.observation_shape, np.float32), spaces.Discrete(saved.n_actions),
            lr_schedule=lambda _: 0.0, **kwargs,
        )
        policy.load_state_dict(saved.weights)
    except (RuntimeError, TypeError, ValueError) as err:
        message = str(err).splitlines()[0]
        raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 PPO zip we can load: {message}") from None
    policy.set_training_mode(False)
    policy.to(torch.device("cpu"))
    return policy


class LearnedPolicy:
    """Acts with a PPO model (or its network); deterministic (the mode of the action
    distribution) by default."""

    name = "ppo"

    def __init__(self, model: Any, deterministic: bool = True, label: str = "ppo") -> None:
        self.model = model
        self.deterministic = deterministic
        self.name = label
        self.info: dict[str, Any] = {}
        self._checked_env: int | None = None

    @classmethod
    def load(cls, path: str | Path, deterministic: bool = True, torch_threads: int | None = 1) -> LearnedPolicy:
        """Load a PPO zip without unpickling anything (see the module docstring); a missing
        file or anything that is not a loadable SB3 PPO zip raises ValueError.

        `torch_threads` (default 1) is set for the process: a batch of N observations is far
        too small for threads, which only contend with the envs (None leaves torch's default).
        """
        try:
            import stable_baselines3  # noqa: F401
            import torch
        except ImportError as err:  # pragma: no cover - depends on the install
            raise ValueError("loading a PPO model needs the train extra: pip install -e '.[train]'") from err
        if torch_threads is not None:
            torch.set_num_threads(torch_threads)
        return cls(load_policy_network(path), deterministic, label=f"ppo:{path}")

    def reset(self, seed: int | None = None) -> None:
        self.info = {}

    def _check_spaces(self, env: Any) -> None:
        base = env.unwrapped
        if self._checked_env == id(base):
            return
        mine = self.model.observation_space.shape
        theirs = base.observation_space(base.possible_agents[0]).shape
        if mine != theirs:
            raise ValueError(
                f"the model's observation space (shape {mine}) does not match the env's (shape {theirs}): "
                f"different N, obs_obstacles or layout?"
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
