"""RLlib's side of the env: the env creator and the multi-agent PPO config `train_rllib.py`
trains with and `benchmark.py --sections rllib` measures (needs ray[rllib]; imported lazily).

Every robot maps to one shared module. An env runner steps `num_envs_per_env_runner` copies of
the single env (RLlib's `SyncVectorMultiAgentEnv`, the only vector mode RLlib implements for
multi-agent envs): one module forward and one connector pass per step for all of its worlds,
which is where RLlib spends most of a step (`docs/libraries.md`, RLlib).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from gt_tracking_env import EnvConfig

#: The name the env is registered under in Ray's registry (`register`).
ENV_NAME = "gt_tracking"
#: The module every robot maps to.
MODULE = "shared"


def world_seed(seed: int | None, worker_index: int) -> int | None:
    """The seed a copy's world is drawn from. RLlib resets copy k of env runner r with
    seed + r + k, so neighbouring runners' copies share seeds (runner 1's second copy is runner
    2's first); with r mixed in, each (runner, copy) draws its own worlds, the same per seed."""
    if seed is None:
        return None
    return int(np.random.SeedSequence([seed, worker_index]).generate_state(1)[0])


@functools.cache
def _env_class() -> type:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    class TrackingEnv(ParallelPettingZooEnv):
        """RLlib's PettingZoo wrapper, its reset seeds spread over the env runners (`world_seed`)."""

        def __init__(self, env: Any, worker_index: int) -> None:
            super().__init__(env)
            self.worker_index = worker_index

        def reset(self, *, seed: int | None = None, options: dict | None = None):
            return super().reset(seed=world_seed(seed, self.worker_index), options=options)

    return TrackingEnv


def make_env(config: dict):
    """RLlib's env creator: our ParallelEnv in RLlib's PettingZoo wrapper, its seeds spread over
    the env runners (`config` is RLlib's EnvContext: the env's keys and the runner's index)."""
    import gt_tracking_env

    env = gt_tracking_env.parallel_env(**EnvConfig.from_dict(dict(config)).kwargs())
    return _env_class()(env, int(getattr(config, "worker_index", 0)))


def register() -> None:
    """Register `make_env` under `ENV_NAME` (in the driver; Ray ships it to the env runners)."""
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)


def ppo_config(args: Any):
    """RLlib's PPOConfig from a `train_rllib.py` Args: its env, runners, network and PPO settings."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=args.env.to_dict())
        .env_runners(num_env_runners=args.num_env_runners, num_envs_per_env_runner=args.num_envs_per_env_runner)
        .multi_agent(policies={MODULE}, policy_mapping_fn=lambda agent_id, *_, **__: MODULE)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE: RLModuleSpec()}),
            model_config=DefaultModelConfig(fcnet_hiddens=[int(x) for x in args.net_arch.split(",")]),
        )
        .training(
            train_batch_size_per_learner=args.train_batch_size, minibatch_size=args.batch_size,
            num_epochs=args.n_epochs, lr=args.learning_rate, gamma=args.gamma, lambda_=args.gae_lambda,
            clip_param=args.clip_range, entropy_coeff=args.ent_coef,
        )
        .debugging(seed=args.seed)
    )
