"""BenchMARL 1.5 on the native batched task (`gt_tracking_env.benchmarl_task`), MAPPO and IPPO,
beside the PettingZooWrapper route (`benchmarl_task.py`, one env object per world, run by
BenchMARL as a SerialEnv of copies) and VMAS's simple_spread, with the same algorithm settings:
frames/s of each whole run (collection and training). Hand-run in a venv of its own:

    pip install torch==2.13.0 && pip install benchmarl==1.5.2 "torchvision<0.29" "torchrl<0.12" "vmas<1.6"
    pip install -e .
    python docs/recipes/benchmarl_native.py --routes native,pettingzoo,vmas --algorithms mappo,ippo
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch
from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from gt_tracking_env.benchmarl_task import TrackingTask

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}


def task_for(route: str, max_steps: int):
    if route == "native":
        return TrackingTask.TRACKING.get_task({"scenario": "random", "n_robots": 3, "max_cycles": max_steps})
    if route == "pettingzoo":
        sys.path.insert(0, str(Path(__file__).parent))
        from benchmarl_task import TrackingTask as PettingZooTask

        return PettingZooTask.TRACKING.get_task({"scenario": "random", "n_robots": 3, "max_cycles": max_steps})
    from benchmarl.environments import VmasTask

    task = VmasTask.SIMPLE_SPREAD.get_from_yaml()
    task.config.update({"max_steps": max_steps, "n_agents": 3})
    return task


def run(route: str, algorithm: str, frames: int, n_envs: int, max_steps: int, seed: int) -> dict:
    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = "cpu"
    config.max_n_frames = frames
    config.on_policy_collected_frames_per_batch = n_envs * max_steps
    config.on_policy_n_envs_per_worker = n_envs
    config.on_policy_minibatch_size = 1_000
    config.on_policy_n_minibatch_iters = 2
    config.evaluation = False
    config.loggers = []
    config.render = False
    config.save_folder = tempfile.mkdtemp()
    config.checkpoint_at_end = False
    start = time.perf_counter()
    experiment = Experiment(task=task_for(route, max_steps), algorithm_config=ALGORITHMS[algorithm].get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=seed, config=config)
    experiment.run()
    wall = time.perf_counter() - start
    return {"route": route, "algorithm": algorithm, "frames": experiment.total_frames, "wall_s": round(wall, 1),
            "frames_per_s": round(experiment.total_frames / wall)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--routes", default="native,pettingzoo,vmas", help="comma-separated: native, pettingzoo, vmas")
    ap.add_argument("--algorithms", default="mappo,ippo", help="comma-separated: mappo, ippo")
    ap.add_argument("--frames", type=int, default=24_000, help="frames per run (default: 24000)")
    ap.add_argument("--n-envs", type=int, default=60, help="worlds collected in parallel (default: 60)")
    ap.add_argument("--max-steps", type=int, default=100, help="episode length (default: 100)")
    ap.add_argument("--seed", type=int, default=0, help="seed of every run (default: 0)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for algorithm in args.algorithms.split(","):
        for route in args.routes.split(","):
            rows.append(run(route, algorithm, args.frames, args.n_envs, args.max_steps, args.seed))
            print(f"done: {rows[-1]}", flush=True)
    print("| route | algorithm | frames | wall [s] | frames/s |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['route']} | {r['algorithm']} | {r['frames']} | {r['wall_s']} | {r['frames_per_s']} |")


if __name__ == "__main__":
    main()
