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

from gt_tracking_env.threads import set_torch_threads
from gt_tracking_env.validation import first_line

from .contract import Policy, policy_info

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
        from .actor import check_finite

        check_finite(weights, "weight")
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
        message = first_line(err)
        raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 PPO zip we can load: {message}") from None
    return model


class _NoOptimizer:
    """What an inference-only network is built with in place of SB3's Adam: constructing any
    torch optimizer imports torch._dynamo (1.1 s measured, 2026-12-22) for nothing here."""

    def __init__(self, params: Any, lr: float = 0.0, **kwargs: Any) -> None:
        pass


def load_policy_network(path: str | Path) -> Any:
    """The actor-critic network of a saved PPO model, rebuilt from plain values and weights
    (for inference: without an optimizer)."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    saved = read_ppo_zip(path)
    kwargs = {"net_arch": saved.net_arch} if saved.net_arch is not None else {}
    try:
        policy = ActorCriticPolicy(
            spaces.Box(-np.inf, np.inf, saved.observation_shape, np.float32), spaces.Discrete(saved.n_actions),
            lr_schedule=lambda _: 0.0, optimizer_class=_NoOptimizer, **kwargs,
        )
        policy.load_state_dict(saved.weights)
    except (RuntimeError, TypeError, ValueError) as err:
        message = first_line(err)
        raise ValueError(f"{str(path)!r} is not a Stable-Baselines3 PPO zip we can load: {message}") from None
    policy.set_training_mode(False)
    policy.to(torch.device("cpu"))
    return policy


def trained_team_size(path: str | Path) -> int | None:
    """The `n_robots` a saved model's training arguments name — `<name>.args.json` beside
    `<name>.zip` (the shipped models) or the run folder's `args.json` — or None when no such
    file says it (the model is then checked by its observation size only)."""
    import json

    path = Path(path)
    for candidate in (path.with_suffix(".args.json"), path.parent / "args.json"):
        try:
            args = json.loads(candidate.read_text())
        except (OSError, ValueError):
            continue
        n = args.get("n_robots", (args.get("env") or {}).get("n_robots") if isinstance(args.get("env"), dict) else None)
        if isinstance(n, int) and not isinstance(n, bool) and n >= 1:
            return n
    return None


def learned_info(start: float) -> dict[str, Any]:
    """The contract's `info` for a learned policy: no game, no messages, the decision time."""
    return policy_info("learned", time.perf_counter() - start)


class LearnedPolicy(Policy):
    """Acts with a PPO model (or its network); deterministic (the mode of the action
    distribution) by default. Stateless: `act_worlds` decides any stack of observations."""

    name = "ppo"
    stateless = True

    def __init__(self, model: Any, deterministic: bool = True, label: str = "ppo",
                 n_robots: int | None = None) -> None:
        super().__init__()
        self.model = model
        self.deterministic = deterministic
        self.name = label
        #: The team size the model was trained at, when its files say, checked against the env's:
        #: two configs can give observations of one size laid out differently (N = 3 with 4
        #: obstacles observed and N = 6 with 2 are both 29 long).
        self.n_robots = n_robots
        self.info: dict[str, Any] = {}
        self._checked_env: int | None = None
        #: The model is a network `load` built (in eval mode, on the CPU): `act_worlds` runs its
        #: forward pass without `predict`'s per-call mode switch and checks (1.1 s of 3.4 s in
        #: one demo batch's 5,502 calls, measured) — the same distribution, the same actions.
        self._own_network = False

    @classmethod
    def load(cls, path: str | Path, deterministic: bool = True, torch_threads: int | None = 1) -> LearnedPolicy:
        """Load a PPO zip without unpickling anything (see the module docstring); a missing
        file or anything that is not a loadable SB3 PPO zip raises ValueError.

        `torch_threads` (default 1) is set for the process: a batch of N observations is far
        too small for threads, which only contend with the envs (None leaves torch's default).
        """
        try:
            import stable_baselines3  # noqa: F401
            import torch  # noqa: F401 - the train extra's check
        except ImportError as err:  # pragma: no cover - depends on the install
            raise ValueError("loading a PPO model needs the train extra: pip install -e '.[train]'") from err
        if torch_threads is not None:
            set_torch_threads(torch_threads)
        policy = cls(load_policy_network(path), deterministic, label=f"ppo:{path}", n_robots=trained_team_size(path))
        policy._own_network = True
        return policy

    def reset(self, seed: int | None = None) -> None:
        self.info = {}

    def check_env(self, env: Any) -> None:
        """Refuse an env whose observations or team size the model was not trained on."""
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
        n = len(base.possible_agents)
        if self.n_robots is not None and self.n_robots != n:
            raise ValueError(f"{self.name} was trained with N={self.n_robots} robots; the env has N={n} (its "
                             f"observations have the same size {theirs} but another layout)")
        if getattr(self.model.action_space, "n", None) != 3:
            raise ValueError(f"the model's action space {self.model.action_space} is not Discrete(3)")
        self._checked_env = id(base)

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        self.check_env(env)
        agents = list(env.unwrapped.possible_agents)
        actions = self.act_worlds(np.stack([observations[a] for a in agents]))
        self.info = learned_info(start)
        return {a: int(x) for a, x in zip(agents, actions)}

    def act_worlds(self, observations: np.ndarray) -> np.ndarray:
        """Actions (M,) for observations (M, D) of any robots of any worlds, in one pass."""
        if self._own_network:
            import torch

            with torch.no_grad():
                distribution = self.model.get_distribution(torch.as_tensor(np.asarray(observations)))
                return distribution.get_actions(deterministic=self.deterministic).numpy().ravel()
        actions, _ = self.model.predict(np.asarray(observations), deterministic=self.deterministic)
        return np.asarray(actions).ravel()


# --- RLlib ----------------------------------------------------------------------------------

#: Where `scripts/train_rllib.py` keeps the shared policy's weights inside a checkpoint.
RLLIB_MODULE_STATE = Path("learner_group", "learner", "rl_module", "shared", "module_state.pkl")


class _ArrayFromPickle:
    """What numpy's pickled-array constructors return while an RLlib module state is read: the
    array is made only once its state has been checked (a real-number dtype, data that is
    there, no more bytes in all than the file holds), so a file can claim no allocation it
    does not carry. `array` is the result."""

    budget = 0  # bytes the arrays may still take (`_array_readers` sets the file's size)

    def __init__(self, *_: Any) -> None:
        self.array: np.ndarray | None = None

    @classmethod
    def make(cls, shape: Any, dtype: Any, data: Any, fortran: bool = False) -> np.ndarray:
        if not isinstance(dtype, np.dtype) or dtype.hasobject or dtype.kind not in "biuf":
            raise ValueError(f"an array of type {dtype!r} (only real numbers are read)")
        if not isinstance(shape, tuple) or not all(isinstance(d, int) and d >= 0 for d in shape):
            raise ValueError(f"an array of shape {shape!r}")
        if not isinstance(data, (bytes, bytearray)):
            raise ValueError(f"an array whose data is a {type(data).__name__}, not bytes")
        size = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if size != len(data):
            raise ValueError(f"an array of shape {shape} {dtype} ({size:,} bytes) with {len(data):,} bytes of data")
        if size > cls.budget:
            raise ValueError(f"arrays of more bytes than the file holds ({size:,} more, {cls.budget:,} left)")
        cls.budget -= size
        return np.frombuffer(data, dtype).reshape(shape, order="F" if fortran else "C").copy()

    def __setstate__(self, state: Any) -> None:  # ndarray's pickled state, checked before use
        if not isinstance(state, tuple) or len(state) != 5:
            raise ValueError("an array state of another form")
        _version, shape, dtype, fortran, data = state
        self.array = self.make(shape, dtype, data, bool(fortran))


#: The only globals an RLlib module-state file may name: an ordered dict of numpy arrays.
_RLLIB_STATE_GLOBALS = {
    ("collections", "OrderedDict"), ("numpy", "dtype"), ("numpy", "ndarray"),
    ("numpy._core.numeric", "_frombuffer"), ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "_reconstruct"),
}


def _array_readers(budget: int) -> dict[str, Any]:
    """What each admitted global stands for while one file is read: the array constructors
    check before they allocate (`_ArrayFromPickle`), with `budget` bytes for all arrays."""
    arrays = type("ArraysOfOneFile", (_ArrayFromPickle,), {"budget": budget})

    def from_buffer(data: Any, dtype: Any, shape: Any, order: str = "C") -> np.ndarray:  # protocol 5
        return arrays.make(shape, dtype, data, order == "F")

    return {"OrderedDict": dict, "dtype": np.dtype, "ndarray": np.ndarray, "_frombuffer": from_buffer,
            "_reconstruct": arrays}


def read_rllib_weights(checkpoint: str | Path) -> dict[str, np.ndarray]:
    """The shared policy's weights in an RLlib checkpoint of `scripts/train_rllib.py`, read by
    an unpickler that admits numpy arrays of real numbers in an ordered dict and nothing else
    (an RLlib checkpoint is otherwise pickles, which we never load for evaluation). Each array
    is checked before it is made (`_ArrayFromPickle`) and must be finite."""
    import pickle

    path = Path(checkpoint) / RLLIB_MODULE_STATE
    if not path.is_file():
        raise ValueError(f"{str(checkpoint)!r} is not an RLlib checkpoint of scripts/train_rllib.py (no {RLLIB_MODULE_STATE})")

    readers = _array_readers(path.stat().st_size)  # a file's arrays cannot hold more bytes than it

    class WeightsOnly(pickle.Unpickler):
        def find_class(self, module: str, name: str) -> Any:
            if (module, name) not in _RLLIB_STATE_GLOBALS:
                raise pickle.UnpicklingError(f"refused to load {module}.{name}")
            return readers[name]

    try:
        with open(path, "rb") as f:
            state = WeightsOnly(f).load()
        if not isinstance(state, dict):
            raise ValueError("not a dict of arrays")
        state = {k: v.array if isinstance(v, _ArrayFromPickle) else v for k, v in state.items()}
        for key, array in state.items():
            if not isinstance(key, str) or not isinstance(array, np.ndarray):
                raise ValueError(f"its entry {key!r} is not a named array")
            if array.dtype.kind == "f" and not np.isfinite(array).all():
                raise ValueError(f"its weight {key!r} holds non-finite values (NaN or inf)")
    except (pickle.UnpicklingError, ValueError, EOFError, AttributeError, TypeError, IndexError, KeyError,
            MemoryError, OverflowError) as err:
        message = first_line(err)
        raise ValueError(f"{str(path)!r} is not an RLlib module state we can load: {message}") from None
    return state


def rllib_run_args(checkpoint: str | Path) -> dict[str, Any]:
    """The args.json of the run a checkpoint belongs to (run/checkpoints/<checkpoint>)."""
    run = Path(checkpoint).resolve().parent.parent
    path = run / "args.json"
    if not path.is_file():
        raise ValueError(f"no args.json of scripts/train_rllib.py found for {str(checkpoint)!r} (looked in {run})")
    try:
        return json.loads(path.read_text())
    except (ValueError, OSError) as err:
        raise ValueError(f"{str(path)!r} is not readable: {err}") from None


class RLlibPolicy(LearnedPolicy):
    """A policy trained by `scripts/train_rllib.py` (RLlib PPO, one module shared by all robots),
    behind the policy protocol: deterministic (arg-max of the logits) by default.

    Needs ray[rllib] (its own venv: Ray installs gymnasium 1.2.2). The network is rebuilt from
    the run's args.json and the weights are read by `read_rllib_weights`, so loading runs no
    pickled code."""

    name = "rllib"

    def __init__(self, module: Any, deterministic: bool = True, label: str = "rllib") -> None:
        super().__init__(module, deterministic, label)

    @classmethod
    def load(cls, path: str | Path, deterministic: bool = True, torch_threads: int | None = 1) -> RLlibPolicy:
        try:
            import torch  # noqa: F401 - ray[rllib]'s check
            from ray.rllib.algorithms.ppo import PPOConfig
            from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
        except ImportError as err:  # pragma: no cover - depends on the install
            raise ValueError("loading an RLlib checkpoint needs ray[rllib] (see README, 'Use with your library')") from err
        weights = read_rllib_weights(path)
        args = rllib_run_args(path)
        from gt_tracking_env import EnvConfig, parallel_env

        env = parallel_env(**EnvConfig.from_dict(args["env"]).kwargs())
        agent = env.possible_agents[0]
        spec = PPOConfig().get_default_rl_module_spec()
        spec.observation_space, spec.action_space = env.observation_space(agent), env.action_space(agent)
        spec.model_config = DefaultModelConfig(fcnet_hiddens=[int(x) for x in str(args["net_arch"]).split(",")])
        spec.inference_only = True
        if torch_threads is not None:
            set_torch_threads(torch_threads)
        module = spec.build()
        try:
            module.set_state({k: v for k, v in weights.items()})
        except (RuntimeError, KeyError, ValueError) as err:
            raise ValueError(f"{str(path)!r}: the weights do not fit the network of its args.json: "
                             f"{first_line(err)}") from None
        module.eval()
        return cls(module, deterministic, label=f"rllib:{path}")

    def act_worlds(self, observations: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            logits = self.model.forward_inference({"obs": torch.from_numpy(np.asarray(observations))})[
                "action_dist_inputs"]
        if self.deterministic:
            return logits.argmax(dim=-1).numpy()
        return torch.distributions.Categorical(logits=logits).sample().numpy()
