"""The env as a BenchMARL task over the native batched TorchRL env (BenchMARL 1.5; its own venv:
BenchMARL pins torchrl < 0.12). BenchMARL runs a task whose env has a batch size as one
vectorised env, as it runs VMAS: `num_envs` worlds of one batched engine, no copies.

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from gt_tracking_env.benchmarl_task import TrackingTask

    task = TrackingTask.TRACKING.get_task({"scenario": "random", "n_robots": 3, "max_cycles": 200})
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
               critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=ExperimentConfig.get_from_yaml()).run()

The task's config is the env's config keys (`EnvConfig`); `max_cycles` is BenchMARL's
`max_steps`. Actions are discrete (the turn rates); the global state is given (MAPPO's critic).
"""

from __future__ import annotations

import copy
from typing import Any, Callable

from benchmarl.environments.common import Task, TaskClass
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from .config import EnvConfig
from .torchrl_env import GROUP, TargetTrackingTorchRLEnv


class TrackingClass(TaskClass):
    """gt_tracking_env as a BenchMARL task: `num_envs` worlds of the native batched env."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        if continuous_actions:
            raise ValueError("gt_tracking_env's actions are discrete (three turn rates): use a discrete algorithm "
                             "setting (continuous_actions=False)")
        config = copy.deepcopy(dict(self.config))
        EnvConfig(**config)  # a bad key or value is refused here, naming it
        return lambda: TargetTrackingTorchRLEnv(n_worlds=num_envs, seed=seed, return_state=True, device=device,
                                                **config)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(self.config.get("max_cycles", EnvConfig().max_cycles))

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: list(env.engine.possible_agents)}

    def observation_spec(self, env: EnvBase) -> Composite:
        return _group_spec_without(env, "info")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return _group_spec_without(env, "observation")

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """The paper's numbers in BenchMARL's logs: mean cost, I_MAX and contacts per step."""
        info = batch.get(("next", GROUP, "info"))
        cost = info.get("cost")
        contacts = sum(info.get(f"collisions_{k}") for k in ("robot", "target", "obstacle", "wall"))
        return {"collection/gt_tracking/mean_cost": cost.mean().item(),
                "collection/gt_tracking/i_max": cost.max(dim=-1).values.mean().item(),
                "collection/gt_tracking/contacts_per_step": contacts.sum(dim=-1).mean().item()}

    @staticmethod
    def env_name() -> str:
        return "gt_tracking"


def _group_spec_without(env: EnvBase, key: str) -> Composite:
    """The env's observation spec with the group's `key` entry and the state left out (BenchMARL
    asks for the observations, the infos and the state separately)."""
    spec = env.full_observation_spec_unbatched.clone()
    del spec[(GROUP, key)]
    if "state" in spec.keys():
        del spec["state"]
    return spec


class TrackingTask(Task):
    """The task enum BenchMARL expects: one task, `TRACKING`, configured by the env's keys."""

    TRACKING = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return TrackingClass
