"""A small Stable-Baselines3 `VecEnv` over copies of a PettingZoo `ParallelEnv`.

Each agent of each copy is one slot of the vector env, so one policy is shared by all robots
(parameter sharing). Compared with SuperSuit's `pettingzoo_env_to_vec_env_v1` +
`concat_vec_envs_v1`, it passes truncation to SB3 as truncation (`infos[i]
["TimeLimit.truncated"]`, so SB3 bootstraps the value of the final observation), stores the
`terminal_observation`, seeds each copy from `VecEnv.seed` reproducibly, and needs no
pickling. It requires every agent to act at every step and all agents to finish together —
true of this env and of MPE's simple_spread. Needs the `train` extra.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices


class ParallelEnvVec(VecEnv):
    """Vectorises `n` copies of a ParallelEnv with homogeneous agents (one slot per agent).

    Args:
        env_fns: one constructor per copy.
    """

    def __init__(self, env_fns: Sequence[Callable[[], Any]]) -> None:
        if not env_fns:
            raise ValueError("ParallelEnvVec needs at least one env constructor")
        self.envs = [fn() for fn in env_fns]
        self.agents = list(self.envs[0].possible_agents)
        first = self.agents[0]
        obs_space = self.envs[0].observation_space(first)
        act_space = self.envs[0].action_space(first)
        for e in self.envs:
            for a in e.possible_agents:
                if e.observation_space(a) != obs_space or e.action_space(a) != act_space:
                    raise ValueError(f"agent {a!r} has different spaces; parameter sharing needs identical ones")
        self.n_agents = len(self.agents)
        super().__init__(len(self.envs) * self.n_agents, obs_space, act_space)
        self._actions: np.ndarray | None = None

    def _copy_seed(self, k: int) -> int | None:
        return self._seeds[k * self.n_agents]

    def _stack(self, obs: dict) -> np.ndarray:
        return np.stack([obs[a] for a in self.agents])

    def reset(self) -> np.ndarray:
        out = []
        for k, env in enumerate(self.envs):
            obs, _ = env.reset(seed=self._copy_seed(k), options=self._options[k * self.n_agents] or None)
            out.append(self._stack(obs))
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(out)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(len(self.envs), self.n_agents)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs_out, rew_out, done_out, infos_out = [], [], [], []
        for env, acts in zip(self.envs, self._actions):
            obs, rew, term, trunc, info = env.step({a: int(x) for a, x in zip(self.agents, acts)})
            terminated = all(term[a] for a in self.agents)
            truncated = all(trunc[a] for a in self.agents) and not terminated
            if any(term.values()) != terminated or any(trunc.values()) != all(trunc.values()):
                raise RuntimeError("ParallelEnvVec needs all agents to finish together")
            stacked = self._stack(obs)
            infos = [dict(info.get(a, {})) for a in self.agents]
            done = terminated or truncated
            if done:
                for i, d in enumerate(infos):
                    d["terminal_observation"] = stacked[i]
                    d["TimeLimit.truncated"] = truncated
                stacked = self._stack(env.reset()[0])
            obs_out.append(stacked)
            rew_out.append([rew[a] for a in self.agents])
            done_out.append([done] * self.n_agents)
            infos_out.extend(infos)
        self._actions = None
        return (
            np.concatenate(obs_out),
            np.asarray(rew_out, dtype=np.float32).ravel(),
            np.asarray(done_out, dtype=bool).ravel(),
            infos_out,
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _copies(self, indices: VecEnvIndices) -> list[int]:
        return sorted({i // self.n_agents for i in self._get_indices(indices)})

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.envs[i // self.n_agents], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for k in self._copies(indices):
            setattr(self.envs[k], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [
            getattr(self.envs[i // self.n_agents], method_name)(*method_args, **method_kwargs)
            for i in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
