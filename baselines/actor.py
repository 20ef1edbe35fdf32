"""A decentralised actor network in plain torch, the file it is saved in, and its policy.

`scripts/train_imitation.py` (behaviour cloning, DAgger) and `scripts/train_mappo.py` (PPO
fine-tuning, with a centralised critic or without) train an `MLPActor`: one network shared by
all robots that maps **one robot's own observation** to logits over its three turn rates. It
reads nothing else at execution time — unlike the game-theoretic controllers, which read the
whole game state.

An actor file (`.pt`) is a dict of plain values and tensors, read with
`torch.load(weights_only=True)`, so loading runs no code from it:
    format: ACTOR_FORMAT, observation_size, n_actions, hidden (list of ints),
    state_dict (the network's tensors), meta (a JSON-able dict: how it was trained).
Policy name: "actor:<path>" (see `baselines.policies.make_policy`).
"""

from __future__ import annotations

import io
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .learned import LearnedPolicy

ACTOR_FORMAT = "gt-tracking-actor/1"
N_ACTIONS = 3


def _torch():
    try:
        import torch
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ValueError("an actor network needs torch: pip install -e '.[train]'") from err
    return torch


def mlp(sizes: Sequence[int]):
    """Linear layers with tanh between them (none after the last)."""
    nn = _torch().nn
    layers: list[Any] = []
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if k < len(sizes) - 2:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


def parse_hidden(text: str) -> tuple[int, ...]:
    """"256,256" → (256, 256); ValueError naming the text unless positive integers."""
    try:
        hidden = tuple(int(x) for x in str(text).split(","))
    except ValueError:
        hidden = (0,)
    if not hidden or min(hidden) <= 0:
        raise ValueError(f"hidden layer sizes must be comma-separated positive integers, got {text!r}")
    return hidden


def make_actor(observation_size: int, hidden: Sequence[int]):
    """The actor: own observation (observation_size,) → logits (3,)."""
    return mlp([int(observation_size), *map(int, hidden), N_ACTIONS])


def save_actor(path: str | Path, actor: Any, hidden: Sequence[int], meta: dict[str, Any]) -> Path:
    """Write an actor file atomically (see the module docstring)."""
    from experiments.files import atomic_write

    torch = _torch()
    first = actor[0]
    data = {"format": ACTOR_FORMAT, "observation_size": int(first.in_features), "n_actions": N_ACTIONS,
            "hidden": [int(h) for h in hidden], "state_dict": {k: v.detach().clone() for k, v in actor.state_dict().items()},
            "meta": meta}
    buffer = io.BytesIO()
    torch.save(data, buffer)
    atomic_write(Path(path), buffer.getvalue())
    return Path(path)


def load_actor(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """(the actor in eval mode, the file's dict without the weights); ValueError (one line)
    for a missing file or anything that is not an actor file of this format."""
    torch = _torch()
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"actor file {str(path)!r} does not exist")
    try:
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as err:  # not a torch file, or one holding more than plain values
            raise ValueError(str(err).splitlines()[0]) from None
        if not isinstance(data, dict) or data.get("format") != ACTOR_FORMAT:
            raise ValueError(f"its format is not {ACTOR_FORMAT!r}")
        if int(data["n_actions"]) != N_ACTIONS:
            raise ValueError(f"it has {data['n_actions']} actions, not {N_ACTIONS}")
        actor = make_actor(int(data["observation_size"]), [int(h) for h in data["hidden"]])
        actor.load_state_dict(data["state_dict"])
    except (ValueError, KeyError, TypeError, RuntimeError, EOFError, OSError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(f"{str(path)!r} is not an actor file we can load: {message}") from None
    actor.eval()
    return actor, {k: v for k, v in data.items() if k != "state_dict"}


class ActorModel:
    """An actor behind the small part of SB3's model interface `LearnedPolicy` uses:
    `predict(observations, deterministic)` and the two spaces."""

    def __init__(self, actor: Any) -> None:
        from gymnasium import spaces

        self.actor = actor
        size = int(actor[0].in_features)
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_space = spaces.Discrete(N_ACTIONS)

    def predict(self, observations: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        torch = _torch()
        with torch.no_grad():
            logits = self.actor(torch.as_tensor(np.asarray(observations, dtype=np.float32)))
            if deterministic:
                actions = logits.argmax(dim=-1)
            else:
                actions = torch.distributions.Categorical(logits=logits).sample()
        return actions.numpy(), None


class ActorPolicy(LearnedPolicy):
    """A saved actor (`.pt`) behind the policy protocol; each robot acts on its own observation
    only. Deterministic (arg-max of the logits) by default."""

    name = "actor"

    @classmethod
    def load(cls, path: str | Path, deterministic: bool = True, torch_threads: int | None = 1) -> ActorPolicy:
        torch = _torch()
        if torch_threads is not None:
            torch.set_num_threads(torch_threads)
        actor, data = load_actor(path)
        n = data.get("meta", {}).get("n_robots") if isinstance(data.get("meta"), dict) else None
        n = n if isinstance(n, int) and not isinstance(n, bool) and n >= 1 else None
        return cls(ActorModel(actor), deterministic, label=f"actor:{path}", n_robots=n)
