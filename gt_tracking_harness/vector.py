"""A small Stable-Baselines3 `VecEnv` over copies of a PettingZoo `ParallelEnv` (harness: it
knows nothing of this env beyond the PettingZoo API).

Each agent of each copy is one slot of the vector env, so one policy is shared by all robots
(parameter sharing). It passes truncation to SB3 as truncation (`infos[i]
["TimeLimit.truncated"]`, so SB3 bootstraps the value of the final observation), stores the
`terminal_observation`, and seeds copy k with seed + N·k from `VecEnv.seed`, which SB3's
`PPO(seed=...)` calls — SuperSuit's `pettingzoo_env_to_vec_env_v1` + `concat_vec_envs_v1`
also pass this env's truncation through, but its `ConcatVecEnv` has no `seed`, so
`PPO(seed=...)` fails on it. It needs no pickling. It requires every agent to act at every step and all agents to finish together —
true of this env and of MPE's simple_spread. `SubprocParallelEnvVec` runs the copies in worker
processes (one `ParallelEnvVec` each) with the same slots, seeds and results.
`BatchedVecEnv` gives the same slots over the batched engine (`gt_tracking_env.batched_env`),
every world stepped in one compiled call. Needs the `train` extra.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    CloudpickleWrapper,
    VecEnvIndices,
)

from gt_tracking_env.validation import check_int, check_real


class ParallelEnvVec(VecEnv):
    """Vectorises `n` copies of a ParallelEnv with homogeneous agents (one slot per agent).

    Args:
        env_fns: one constructor per copy.
        reward_scale: rewards are multiplied by this before SB3 sees them (PPO's value loss
            works best with per-step rewards of order 1); `infos` keep the env's own values.
    """

    def __init__(self, env_fns: Sequence[Callable[[], Any]], reward_scale: float = 1.0) -> None:
        if not env_fns:
            raise ValueError("ParallelEnvVec needs at least one env constructor")
        self.reward_scale = check_real("reward_scale", reward_scale, gt=0)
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

    def set_seeds_and_options(self, seeds: list, options: list) -> None:
        """Set the per-slot seeds and options the next `reset` uses (as `VecEnv.seed` does)."""
        self._seeds, self._options = list(seeds), list(options)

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
        self._actions = check_actions(actions, self.num_envs).reshape(len(self.envs), self.n_agents)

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
            (self.reward_scale * np.asarray(rew_out, dtype=np.float64)).astype(np.float32).ravel(),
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


class BatchedVecEnv(VecEnv):
    """SB3 `VecEnv` over a `gt_tracking_env.BatchedEnv`: B × N slots, slot k·N + i being robot
    i of world k (one shared policy, as `ParallelEnvVec`), all worlds stepped in one call.

    Finished worlds reset in the same step (the batched env's auto-reset); their slots get
    `terminal_observation` and `TimeLimit.truncated` in `infos`, so SB3 bootstraps truncated
    episodes. `VecEnv.seed(s)` (which `PPO(seed=s)` calls) seeds world k with s + k. Other
    slots' infos are empty: per-robot costs are in `batch.last_infos` (arrays).
    """

    def __init__(self, batch: Any, reward_scale: float = 1.0) -> None:
        self.reward_scale = check_real("reward_scale", reward_scale, gt=0)
        self.batch = batch
        self.n_worlds, self.n_agents = batch.n_worlds, batch.n_robots
        super().__init__(self.n_worlds * self.n_agents, batch.single_observation_space, batch.single_action_space)
        self._actions: np.ndarray | None = None
        self.last_infos: dict[str, np.ndarray] = {}

    def set_seeds_and_options(self, seeds: list, options: list) -> None:
        self._seeds, self._options = list(seeds), list(options)

    def reset(self) -> np.ndarray:
        if any(self._options):
            raise ValueError("BatchedVecEnv takes no reset options (set init_noise in the config)")
        obs, self.last_infos = self.batch.reset(seed=self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        return obs.reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = check_actions(actions, self.num_envs).reshape(self.n_worlds, self.n_agents)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, rewards, terminated, truncated, infos = self.batch.step(self._actions)
        self._actions, self.last_infos = None, infos
        ended = terminated | truncated
        slot_infos: list[dict] = [{} for _ in range(self.num_envs)]
        for k in np.flatnonzero(ended):
            for i in range(self.n_agents):
                slot_infos[k * self.n_agents + i] = {
                    "terminal_observation": infos["final_obs"][k, i], "TimeLimit.truncated": bool(truncated[k]),
                }
        return (
            obs.reshape(self.num_envs, -1),
            (self.reward_scale * rewards).astype(np.float32).ravel(),
            np.repeat(ended, self.n_agents),
            slot_infos,
        )

    def close(self) -> None:
        self.batch.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.batch, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise ValueError(f"BatchedVecEnv cannot set {attr_name!r} per slot: its worlds share one config")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        raise ValueError(f"BatchedVecEnv cannot call {method_name!r} per slot: its worlds are stepped together")

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def check_actions(actions: Any, num_envs: int) -> np.ndarray:
    """One integer action per slot, shape (num_envs,) (or (num_envs, 1)); a float action must
    be a whole number (SB3 may hand over floats), never silently truncated."""
    a = np.asarray(actions)
    if a.shape not in ((num_envs,), (num_envs, 1)):
        raise ValueError(f"actions must have shape ({num_envs},), one per slot, got shape {a.shape}")
    a = a.reshape(num_envs)
    if np.issubdtype(a.dtype, np.integer):
        return a
    if np.issubdtype(a.dtype, np.floating) and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
        return a.astype(np.int64)
    bad = [x for x in a.tolist() if not (isinstance(x, (int, float)) and float(x).is_integer())]
    raise ValueError(f"actions must be whole numbers, got {bad[:5]!r} (dtype {a.dtype})")


def _subproc_worker(remote: Any, parent_remote: Any, env_fns: CloudpickleWrapper, reward_scale: float) -> None:
    """Serves one `ParallelEnvVec`: every answer is ("ok", result) or ("error", traceback)."""
    parent_remote.close()
    try:
        vec = ParallelEnvVec(env_fns.var, reward_scale)
    except Exception:
        remote.send(("error", traceback.format_exc()))
        remote.close()
        return
    try:
        while True:
            cmd, data = remote.recv()
            if cmd == "close":
                vec.close()
                remote.send(("ok", None))
                break
            try:
                remote.send(("ok", _serve(vec, cmd, data)))
            except Exception:
                remote.send(("error", traceback.format_exc()))
    except (EOFError, OSError, KeyboardInterrupt):  # the parent went away: nothing to answer
        pass
    finally:
        remote.close()


def _serve(vec: ParallelEnvVec, cmd: str, data: Any) -> Any:
    if cmd == "step":
        vec.step_async(data)
        return vec.step_wait()
    if cmd == "reset":
        vec.set_seeds_and_options(*data)
        return vec.reset()
    if cmd == "spaces":
        return (vec.observation_space, vec.action_space, vec.n_agents, vec.agents)
    if cmd == "get_attr":
        return vec.get_attr(data[0], data[1])
    if cmd == "set_attr":
        return vec.set_attr(data[0], data[1], data[2])
    if cmd == "env_method":
        name, args, kwargs, indices = data
        return vec.env_method(name, *args, indices=indices, **kwargs)
    raise RuntimeError(f"unknown command {cmd!r}")


class WorkerError(RuntimeError):
    """A worker of `SubprocParallelEnvVec` failed, died or stopped answering."""


class SubprocParallelEnvVec(VecEnv):
    """`ParallelEnvVec` with its copies split over worker processes (same slot order).

    Copy k's agents are slots k·n_agents ... k·n_agents + n_agents − 1, exactly as in
    `ParallelEnvVec`, and copy k is seeded `seed + k·n_agents`, so for the same seed both give
    the same observations, rewards and episodes. Workers are started with "spawn" (or
    "forkserver"): never fork a process that has loaded torch.

    Args:
        env_fns: one constructor per copy (pickled with cloudpickle, so lambdas are fine).
        n_workers: worker processes (default: one per copy, at most `os.cpu_count()`).
        reward_scale: as in `ParallelEnvVec`.
        start_method: multiprocessing start method; default "forkserver" where available.
        timeout: seconds to wait for a worker's answer before `WorkerError` names it.

    A worker that raises, dies or stops answering raises `WorkerError` with its index, pid and
    (for an exception) its own traceback; `close()` may be called any number of times and ends
    every worker, answering or not.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], Any]],
        n_workers: int | None = None,
        reward_scale: float = 1.0,
        start_method: str | None = None,
        timeout: float = 60.0,
    ) -> None:
        if not env_fns:
            raise ValueError("SubprocParallelEnvVec needs at least one env constructor")
        self.timeout = check_real("timeout", timeout, gt=0, unit="s")
        self.closed = False
        reward_scale = check_real("reward_scale", reward_scale, gt=0)
        if n_workers is None:
            n_workers = min(len(env_fns), os.cpu_count() or 1)
        n_workers = check_int("n_workers (at most one per env copy)", n_workers, 1, len(env_fns))
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        # contiguous blocks of copies per worker, so slot order matches ParallelEnvVec
        bounds = np.linspace(0, len(env_fns), n_workers + 1).round().astype(int)
        self._blocks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self.remotes, self.processes = [], []
        for a, b in self._blocks:
            remote, work_remote = ctx.Pipe()
            args = (work_remote, remote, CloudpickleWrapper(list(env_fns[a:b])), reward_scale)
            process = ctx.Process(target=_subproc_worker, args=args, daemon=True)
            process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        self.remotes[0].send(("spaces", None))
        obs_space, act_space, self.n_agents, self.agents = self._recv(0)
        self.n_copies = len(env_fns)
        super().__init__(self.n_copies * self.n_agents, obs_space, act_space)

    def _slot_range(self, w: int) -> tuple[int, int]:
        a, b = self._blocks[w]
        return a * self.n_agents, b * self.n_agents

    def reset(self) -> np.ndarray:
        for w, remote in enumerate(self.remotes):
            lo, hi = self._slot_range(w)
            remote.send(("reset", (self._seeds[lo:hi], self._options[lo:hi])))
        obs = np.concatenate([self._recv(w) for w in range(len(self.remotes))])
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = check_actions(actions, self.num_envs)
        for w, remote in enumerate(self.remotes):
            lo, hi = self._slot_range(w)
            remote.send(("step", actions[lo:hi]))

    def step_wait(self):
        results = [self._recv(w) for w in range(len(self.remotes))]
        obs, rew, done, infos = zip(*results)
        return np.concatenate(obs), np.concatenate(rew), np.concatenate(done), [i for part in infos for i in part]

    def _recv(self, w: int) -> Any:
        """Worker w's answer, or `WorkerError` naming it (exception, death or silence)."""
        remote, process = self.remotes[w], self.processes[w]
        try:
            if not remote.poll(self.timeout):
                state = "alive but not answering (stopped?)" if process.is_alive() else f"exit code {process.exitcode}"
                raise WorkerError(f"worker {w} (pid {process.pid}) gave no answer within {self.timeout:g} s: {state}")
            status, value = remote.recv()
        except (EOFError, ConnectionResetError, BrokenPipeError, OSError) as err:
            process.join(1.0)
            raise WorkerError(f"worker {w} (pid {process.pid}) died (exit code {process.exitcode}): "
                              f"{type(err).__name__}") from None
        if status == "error":
            raise WorkerError(f"worker {w} (pid {process.pid}) failed:\n{value}")
        return value

    def close(self) -> None:
        """End every worker: ask each to close, then terminate (and kill) those that do not."""
        if self.closed:
            return
        self.closed = True
        for remote in self.remotes:
            try:
                remote.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for process in self.processes:
            process.join(2.0)
            if process.is_alive():
                process.terminate()
                process.join(2.0)
            if process.is_alive():
                process.kill()
                process.join()
        for remote in self.remotes:
            remote.close()

    def _by_worker(self, indices: VecEnvIndices) -> list[tuple[int, list[int]]]:
        """Global slot indices grouped by worker, as that worker's local slot indices."""
        out: dict[int, list[int]] = {}
        for i in self._get_indices(indices):
            for w in range(len(self._blocks)):
                lo, hi = self._slot_range(w)
                if lo <= i < hi:
                    out.setdefault(w, []).append(i - lo)
        return sorted(out.items())

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        out = []
        for w, local in self._by_worker(indices):
            self.remotes[w].send(("get_attr", (attr_name, local)))
            out.extend(self._recv(w))
        return out

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for w, local in self._by_worker(indices):
            self.remotes[w].send(("set_attr", (attr_name, value, local)))
            self._recv(w)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        out = []
        for w, local in self._by_worker(indices):
            self.remotes[w].send(("env_method", (method_name, method_args, method_kwargs, local)))
            out.extend(self._recv(w))
        return out

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
