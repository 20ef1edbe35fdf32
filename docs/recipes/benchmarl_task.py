"""BenchMARL 1.5 recipe: the env as a custom BenchMARL task, then a short MAPPO run (hand-run;
see README, "Use with your library"). BenchMARL reaches PettingZoo through TorchRL, whose
wrapper builds the info spec from reset's infos: `info_format="flat"` gives numbers only, so
cost, I1..I4, contacts and distance reach the tensordicts.

    pip install torch==2.13.0 && pip install benchmarl "torchvision<0.29" "torchrl<0.12" && pip install -e .
    python docs/recipes/benchmarl_task.py
"""

import tempfile
import time

from benchmarl.algorithms import MappoConfig
from benchmarl.environments.common import Task
from benchmarl.environments.pettingzoo.common import PettingZooClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

import gt_tracking_env


class TrackingClass(PettingZooClass):
    """gt_tracking_env as a BenchMARL task: discrete turn actions, a global state, flat infos."""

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

    @staticmethod
    def env_name() -> str:
        return "gt_tracking"


class TrackingTask(Task):
    TRACKING = None

    @staticmethod
    def associated_class():
        return TrackingClass


def main() -> None:
    start = time.perf_counter()
    experiment_config = ExperimentConfig.get_from_yaml()
    experiment_config.sampling_device = experiment_config.train_device = "cpu"
    experiment_config.max_n_frames = 6_000
    experiment_config.on_policy_collected_frames_per_batch = 2_000
    experiment_config.on_policy_n_envs_per_worker = 2
    experiment_config.on_policy_minibatch_size = 500
    experiment_config.on_policy_n_minibatch_iters = 2
    experiment_config.evaluation = False
    experiment_config.loggers = []
    experiment_config.render = False
    experiment_config.save_folder = tempfile.mkdtemp()
    experiment_config.checkpoint_at_end = False
    task = TrackingTask.TRACKING.get_task({"scenario": "random", "n_robots": 3, "max_cycles": 200})
    experiment = Experiment(
        task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=experiment_config,
    )
    experiment.run()
    print(f"benchmarl: {experiment.total_frames} frames in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
