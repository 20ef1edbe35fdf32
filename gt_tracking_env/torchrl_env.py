"""A native TorchRL env over the batched engine: B worlds as one `EnvBase` with
`batch_size=[B]`, as VMAS's `VmasEnv` is (needs the `torchrl` extra; nothing here is imported by
`gt_tracking_env` itself).

    from gt_tracking_env.torchrl_env import TargetTrackingTorchRLEnv
    from torchrl.envs.utils import check_env_specs

    env = TargetTrackingTorchRLEnv(n_worlds=64, scenario="random", seed=0)
    check_env_specs(env)
    td = env.rollout(100)          # td["next", "robot", "reward"]: (64, 100, N, 1)

Keys, in one group "robot" holding the N robots (as `PettingZooWrapper` names them for this env
with one group): ("robot", "observation") (B, N, D) float32; ("robot", "action") (B, N) int64 in
{0, 1, 2}; ("robot", "reward") (B, N, 1) = −I_i; ("robot", "info", key) (B, N) for the flat
info keys (`cost`, `I1`..`I4`, `collisions_<kind>`, `distance_to_target`); "done",
"terminated", "truncated" (B, 1); with `return_state=True`, "state" (B, S), each world's
`env.state()`.

Seeding and resets: `set_seed(s)` (or `seed=s`) makes the next full reset give world k what
`parallel_env(**config).reset(seed=s + k)` gives; later episodes of a world continue its own
generator. A world that ends is restarted by the engine inside the step; its final observation
(and state) is what the step returns under "next", with done set, and TorchRL's partial reset
(`_reset` mask) then hands out the new episode's first observation — the same trajectories as
the single env (tested). A reset mask naming a running world restarts that world.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .batched import COST_TERM_NAMES, BatchedEnv
from .observations import build_state
from .physics import CONTACT_KINDS

#: The per-robot info keys (the single env's `info_format="flat"` numbers).
INFO_KEYS = ("cost", *COST_TERM_NAMES, *(f"collisions_{kind}" for kind in CONTACT_KINDS), "distance_to_target")
GROUP = "robot"


class TargetTrackingTorchRLEnv(EnvBase):
    """B worlds of one env config as a TorchRL env (see the module docstring).

    Args:
        n_worlds: B.
        seed: the first reset's seed (None: `set_seed` or fresh entropy).
        return_state: also give each world's global state under "state".
        n_threads: the engine's threads (default: every core; results do not depend on it).
        device: torch device of the tensors (the engine runs on the CPU).
        **config: the env's config keys (as `parallel_env` takes them).
    """

    def __init__(self, n_worlds: int, seed: int | None = None, return_state: bool = False,
                 n_threads: int | None = None, device: Any = "cpu", **config: Any) -> None:
        self.engine = BatchedEnv(n_worlds, n_threads=n_threads, **config)
        super().__init__(device=device, batch_size=torch.Size([self.engine.n_worlds]))
        self.return_state = bool(return_state)
        self._next_seed: int | None = seed
        self._pending = np.zeros(self.engine.n_worlds, dtype=np.bool_)  # restarted by the engine, not yet handed out
        self._make_specs()

    def _make_specs(self) -> None:
        b, n = self.engine.n_worlds, self.engine.n_robots
        box = self.engine.observation_space  # the batch's (B, N, D) bounds
        robot = Composite(
            observation=Bounded(torch.as_tensor(box.low), torch.as_tensor(box.high), shape=box.shape,
                                dtype=torch.float32, device=self.device),
            info=Composite({k: Unbounded(shape=(b, n), dtype=torch.float32, device=self.device) for k in INFO_KEYS},
                           shape=(b, n), device=self.device),
            shape=(b, n), device=self.device)
        observation = Composite({GROUP: robot}, shape=(b,), device=self.device)
        if self.return_state:
            s = self.engine.single_state_space
            observation["state"] = Bounded(torch.as_tensor(np.broadcast_to(s.low, (b, *s.shape)).copy()),
                                           torch.as_tensor(np.broadcast_to(s.high, (b, *s.shape)).copy()),
                                           shape=(b, *s.shape), dtype=torch.float32, device=self.device)
        self.observation_spec = observation
        self.action_spec = Composite(
            {GROUP: Composite(action=Categorical(3, shape=(b, n), dtype=torch.int64, device=self.device),
                              shape=(b, n), device=self.device)}, shape=(b,), device=self.device)
        self.reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(b, n, 1), dtype=torch.float32, device=self.device),
                              shape=(b, n), device=self.device)}, shape=(b,), device=self.device)
        self.done_spec = Composite(
            {key: Categorical(2, shape=(b, 1), dtype=torch.bool, device=self.device)
             for key in ("done", "terminated", "truncated")}, shape=(b,), device=self.device)

    # --- TorchRL's hooks -----------------------------------------------------------------

    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).cpu().numpy().astype(bool)
        if mask is None or (mask.all() and not self._pending.all()) or self._next_seed is not None:
            obs, infos = self.engine.reset(seed=self._next_seed)
            self._next_seed = None
            self._pending[:] = False
        else:  # the ended worlds were restarted by the engine; a running world asked for restarts now
            obs, infos = self.engine.reset_worlds(mask & ~self._pending)
            self._pending[mask] = False
        b = self.engine.n_worlds
        done = torch.zeros((b, 1), dtype=torch.bool, device=self.device)
        out = self._group(obs, infos)
        out.update({"done": done, "terminated": done.clone(), "truncated": done.clone()})
        if self.return_state:
            out["state"] = torch.as_tensor(self.engine.state(), dtype=torch.float32, device=self.device)
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action")).cpu().numpy()
        obs, rewards, terminated, truncated, infos = self.engine.step(actions.astype(np.int64, copy=False))
        ended = infos["_final_obs"]
        if ended.any():
            obs = np.where(ended[:, None, None], infos["final_obs"], obs)  # the episode's last observation
            self._pending |= ended
        out = self._group(obs, infos)
        out[GROUP].set("reward", torch.as_tensor(rewards, dtype=torch.float32, device=self.device).unsqueeze(-1))
        term = torch.as_tensor(terminated, device=self.device).reshape(-1, 1)
        trunc = torch.as_tensor(truncated, device=self.device).reshape(-1, 1)
        out.update({"done": term | trunc, "terminated": term, "truncated": trunc})
        if self.return_state:
            states = self.engine.state()
            for w, state in self.engine.final_game_states.items():
                states[w] = build_state(state)
            out["state"] = torch.as_tensor(states, dtype=torch.float32, device=self.device)
        return out

    # --- helpers -------------------------------------------------------------------------

    def _group(self, obs: np.ndarray, infos: dict[str, np.ndarray]) -> TensorDict:
        b, n = self.engine.n_worlds, self.engine.n_robots
        info = TensorDict({k: torch.as_tensor(infos[k], dtype=torch.float32, device=self.device) for k in INFO_KEYS},
                          batch_size=(b, n), device=self.device)
        robot = TensorDict({"observation": torch.as_tensor(obs, device=self.device), "info": info},
                           batch_size=(b, n), device=self.device)
        return TensorDict({GROUP: robot}, batch_size=(b,), device=self.device)

    def close(self, **kwargs: Any) -> None:
        self.engine.close()
        super().close(**kwargs)
