"""BenchMARL 1.5, the PettingZooWrapper route: the env as a custom BenchMARL task over one
single env per world (BenchMARL runs `n_envs` copies in a SerialEnv). The package's task,
`gt_tracking_env.benchmarl_task`, runs the batched engine natively instead; this one is the
comparison route of `benchmarl_native.py --routes pettingzoo`. BenchMARL reaches PettingZoo
through TorchRL, whose wrapper builds the info spec from reset's infos: `info_format="flat"`
gives numbers only, so cost, I1..I4, contacts and distance reach the tensordicts.
"""


from benchmarl.environments.common import Task
from benchmarl.environments.pettingzoo.common import PettingZooClass
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

import gt_tracking_env


class TrackingClass(PettingZooClass):
    """gt_tracking_env as a BenchMARL task: discrete turn actions, a global state, flat infos."""

    @staticmethod
    def env_name() -> str:
        return "gt_tracking"

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        config = dict(self.config)
        return lambda: PettingZooWrapper(
            gt_tracking_env.parallel_env(info_format="flat", **config),
            categorical_actions=True, device=device, seed=seed, return_state=True,
        )

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_state(self) -> bool:
        return True

    def has_render(self, env) -> bool:
        return False

    def max_steps(self, env) -> int:
        return self.config["max_cycles"]


class TrackingTask(Task):
    TRACKING = None

    @staticmethod
    def associated_class():
        return TrackingClass
