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
import math
import pickle
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gt_tracking_env.model import N_ACTIONS
from gt_tracking_env.threads import set_torch_threads
from gt_tracking_env.validation import first_line

from .learned import LearnedPolicy

ACTOR_FORMAT = "gt-tracking-actor/1"
#: The most a torch file we read may unpack to: actor files and checkpoints are a few MB, and a
#: file must not make us allocate what it only claims.
MAX_UNPACKED_BYTES = 2**30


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


def ensemble_actor(actors: Sequence[Any]) -> tuple[Any, tuple[int, ...]]:
    """(network, hidden sizes): one actor whose logits are the mean of `actors`' logits (two or
    more networks of the same layer sizes), in the actor file's own form — their hidden layers
    side by side with block-diagonal weights, so each member's tanh layers stay intact and the
    last layer averages. ValueError naming the sizes when the members differ."""
    torch = _torch()
    members = [[m for m in a if isinstance(m, torch.nn.Linear)] for a in actors]
    sizes = [tuple(int(m.in_features) for m in member) for member in members]
    if len(actors) < 2 or len(set(sizes)) != 1:
        raise ValueError(f"an ensemble needs two or more actors of the same layer sizes, got {sizes}")
    k = len(actors)
    hidden = tuple(h * k for h in sizes[0][1:])
    out = make_actor(sizes[0][0], hidden)
    layers = [m for m in out if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for depth, layer in enumerate(layers):
            layer.weight.zero_()
            layer.bias.zero_()
            for j, member in enumerate(members):
                w, b = member[depth].weight, member[depth].bias
                cols = slice(j * w.shape[1], (j + 1) * w.shape[1]) if depth > 0 else slice(None)
                if depth < len(layers) - 1:  # member j's block
                    rows = slice(j * w.shape[0], (j + 1) * w.shape[0])
                    layer.weight[rows, cols] = w
                    layer.bias[rows] = b
                else:  # the logits: the members' mean
                    layer.weight[:, cols] += w / k
                    layer.bias += b / k
    out.eval()
    return out, hidden


def save_actor(path: str | Path, actor: Any, hidden: Sequence[int], meta: dict[str, Any]) -> Path:
    """Write an actor file atomically (see the module docstring)."""
    from .files import atomic_write

    torch = _torch()
    first = actor[0]
    data = {"format": ACTOR_FORMAT, "observation_size": int(first.in_features), "n_actions": N_ACTIONS,
            "hidden": [int(h) for h in hidden], "state_dict": {k: v.detach().clone() for k, v in actor.state_dict().items()},
            "meta": meta}
    buffer = io.BytesIO()
    torch.save(data, buffer)
    atomic_write(Path(path), buffer.getvalue())
    return Path(path)


def read_torch_file(path: str | Path) -> Any:
    """`torch.load(weights_only=True)` of a torch file (a zip archive) once the archive has
    been checked whole: at most `MAX_UNPACKED_BYTES` unpacked and every member passing its
    CRC check (torch's own reader checks none, so damaged bytes would load as weights). Raises
    ValueError, OSError or pickle's errors; the callers name the file."""
    torch = _torch()
    try:
        with zipfile.ZipFile(path) as archive:
            unpacked = sum(info.file_size for info in archive.infolist())
            if unpacked > MAX_UNPACKED_BYTES:
                raise ValueError(f"it claims {unpacked:,} bytes unpacked, more than the {MAX_UNPACKED_BYTES:,} "
                                 f"a torch file of ours can hold")
            damaged = archive.testzip()
    except zipfile.BadZipFile as err:
        raise ValueError(f"it is not a torch file (zip archive): {err}") from None
    if damaged is not None:
        raise ValueError(f"it is damaged: its member {damaged!r} fails its CRC check")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:  # not a torch file, or one holding more than plain values
        raise ValueError(first_line(err)) from None


def check_finite(value: Any, where: str = "") -> None:
    """ValueError naming the first tensor (or number) in `value` (nested dicts, lists, tuples)
    that is not finite, or a tensor that is not of a floating or integer type."""
    torch = _torch()
    if isinstance(value, torch.Tensor):
        if value.is_complex() or value.dtype == torch.bool:
            raise ValueError(f"{where or 'a tensor'} is of type {value.dtype}, not a real number type")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ValueError(f"{where or 'a tensor'} holds non-finite values (NaN or inf)")
    elif isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where or 'a number'} is {value}")
    elif isinstance(value, dict):
        for key, item in value.items():
            check_finite(item, f"{where}.{key}" if where else str(key))
    elif isinstance(value, (list, tuple)):
        for k, item in enumerate(value):
            check_finite(item, f"{where}[{k}]")


def actor_shapes(observation_size: int, hidden: Sequence[int]) -> dict[str, tuple[int, ...]]:
    """The state_dict of `make_actor(observation_size, hidden)` as names and shapes, without
    building it (a file's header is checked against its tensors before anything is allocated)."""
    sizes = [int(observation_size), *map(int, hidden), N_ACTIONS]
    shapes: dict[str, tuple[int, ...]] = {}
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        shapes[f"{2 * k}.weight"], shapes[f"{2 * k}.bias"] = (b, a), (b,)  # Tanh layers between
    return shapes


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"its {name} is {value!r}, not a positive integer")
    return value


def load_actor(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """(the actor in eval mode, the file's dict without the weights); ValueError (one line)
    for a missing file or anything that is not an intact actor file of this format: damaged
    bytes, a header its tensors do not match (checked before the network is built), weights
    that are not finite floats."""
    torch = _torch()
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"actor file {str(path)!r} does not exist")
    try:
        data = read_torch_file(path)
        if not isinstance(data, dict) or data.get("format") != ACTOR_FORMAT:
            raise ValueError(f"its format is not {ACTOR_FORMAT!r}")
        if data["n_actions"] != N_ACTIONS:
            raise ValueError(f"it has {data['n_actions']} actions, not {N_ACTIONS}")
        size = _positive_int(data["observation_size"], "observation_size")
        if not isinstance(data["hidden"], list) or not data["hidden"]:
            raise ValueError(f"its hidden is {data['hidden']!r}, not a list of layer sizes")
        hidden = [_positive_int(h, "hidden layer size") for h in data["hidden"]]
        state = data["state_dict"]
        expected = actor_shapes(size, hidden)
        if not isinstance(state, dict) or set(state) != set(expected):
            names = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"its weights are {names}, not the {sorted(expected)} of its header")
        for name, shape in expected.items():
            tensor = state[name]
            if not isinstance(tensor, torch.Tensor) or tuple(tensor.shape) != shape:
                found = tuple(tensor.shape) if isinstance(tensor, torch.Tensor) else type(tensor).__name__
                raise ValueError(f"its weight {name} has shape {found}, its header says {shape}")
            if not tensor.is_floating_point():
                raise ValueError(f"its weight {name} is of type {tensor.dtype}, not a floating-point type")
        check_finite(state, "weight")
        actor = make_actor(size, hidden)
        actor.load_state_dict(state)
    except (ValueError, KeyError, TypeError, RuntimeError, EOFError, OSError) as err:
        message = first_line(err)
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
        _torch()  # there, or a clear error
        if torch_threads is not None:
            set_torch_threads(torch_threads)
        actor, data = load_actor(path)
        n = data.get("meta", {}).get("n_robots") if isinstance(data.get("meta"), dict) else None
        n = n if isinstance(n, int) and not isinstance(n, bool) and n >= 1 else None
        return cls(ActorModel(actor), deterministic, label=f"actor:{path}", n_robots=n)
