#!/usr/bin/env python
"""Train multi-agent PPO with RLlib (Ray) on the target-tracking env, one policy shared by all robots.

RLlib is the scale-out path: rollouts run on `--num-env-runners` Ray workers, on this machine
by default or on an existing Ray cluster (`--address`). The env reaches RLlib through its own
PettingZoo wrapper (`ParallelPettingZooEnv`); every robot maps to the module "shared". Trains on
random scenarios by default and evaluates on the paper scenario every `--eval-every`
iterations with the evaluation script's metrics. The run folder (`--out`) gets args.json,
checkpoints/ (RLlib checkpoints, the newest two kept), evaluations.csv, learning_curve.png and
run.json.

    python scripts/train_rllib.py --out runs/rllib --iterations 50
    python scripts/train_rllib.py --out runs/rllib --resume --iterations 80      # continue
    python scripts/train_rllib.py --out runs/rllib --address auto --num-env-runners 16  # a cluster
    python scripts/evaluate_baselines.py --rllib runs/rllib/checkpoints/<newest>  # compare

Needs ray[rllib] (own venv: it installs gymnasium 1.2.2; see README). Timesteps count
agent-steps (one robot for one control period), as in train_ppo.py.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass
from typing import Any, ClassVar

from gt_tracking_harness.cli import OneLineParser
from gt_tracking_harness.commands.train_ppo import TRAIN_ENV  # the same training env as SB3's PPO
from gt_tracking_harness.learning import PPOArgs, arg, args_json, dataclass_parser, parse_run_args, redeclare, require
from gt_tracking_env import EnvConfig


@dataclass
class Args(PPOArgs):
    out: str = redeclare(PPOArgs, "out", "runs/rllib")
    resume: bool = redeclare(PPOArgs, "resume", False, "continue from the newest checkpoint in --out with its args.json")
    env: EnvConfig = redeclare(PPOArgs, "env", TRAIN_ENV)
    batch_size: int = redeclare(PPOArgs, "batch_size", 1000)
    iterations: int = arg(50, "training iterations (each samples --train-batch-size env steps)")
    # Ray
    address: str = arg("", "join this Ray cluster (e.g. 'auto' or 'ray://head:10001'); empty: start Ray here")
    num_cpus: int = arg(0, "CPUs of a local Ray (0: all)")
    num_env_runners: int = arg(0, "remote rollout workers (0: sample in the driver)")
    num_envs_per_env_runner: int = arg(8, "worlds each env runner steps together (one module forward for all)")
    train_batch_size: int = arg(4000, "env steps per iteration (x N robots agent-steps)")
    # bookkeeping
    checkpoint_every: int = arg(5, "iterations between checkpoints")
    eval_every: int = arg(10, "iterations between evaluations on the paper scenario")
    #: Fields added after runs were made, with the value those runs had: their args.json resume.
    ADDED_FIELDS: ClassVar[dict[str, Any]] = {"num_envs_per_env_runner": 1, "tensorboard": False}
    #: Names older run folders' args.json use (before one vocabulary across the trainers).
    RENAMED_FIELDS: ClassVar[dict[str, str]] = {"train_batch": "train_batch_size", "minibatch": "batch_size",
                                                "num_epochs": "n_epochs", "lr": "learning_rate", "clip": "clip_range",
                                                "entropy": "ent_coef"}

    def check(self) -> None:
        super().check()
        check_args(self)


def parser() -> OneLineParser:
    return dataclass_parser(Args, __doc__.split("\n\n")[0], TRAIN_ENV)


def parse(argv: list[str] | None) -> Args:
    """The defaults, or with --resume the run's args.json, updated by the flags given; another
    --net-arch, N or obs_obstacles on resume is refused (they fix the network or spaces)."""
    return parse_run_args(Args, parser(), argv, ("net_arch",))[0]


def check_args(a: Args) -> None:
    require(a, ("iterations", "num_envs_per_env_runner", "train_batch_size", "checkpoint_every", "eval_every"),
            lambda v: v > 0, "> 0")
    require(a, ("num_env_runners", "num_cpus"), lambda v: v >= 0, ">= 0")


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.learning import release_run_folders

    try:
        return _main(argv)
    finally:
        release_run_folders()  # the run folder's lock (`start_run_folder`), however the run ends


def _main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    import ray
    from tqdm.auto import tqdm

    from baselines.learned import RLlibPolicy
    from gt_tracking_harness import figures, rllib, run_records
    from gt_tracking_harness.files import atomic_write

    from gt_tracking_harness.learning import start_run_folder

    ap = parser()
    fail = ap.error
    out = start_run_folder(ap, args, ("checkpoints/iter_*",))
    checkpoints = out / "checkpoints"
    found = sorted(checkpoints.glob("iter_*"))
    try:
        checkpoints.mkdir(exist_ok=True)
        atomic_write(out / "args.json", args_json(args))
    except OSError as err:
        fail(f"cannot write the run folder {str(out)!r}: {err}")

    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:  # "local": its own instance even where an earlier `ray start` left its address in /tmp/ray
        ray.init(address="local", num_cpus=args.num_cpus or None, include_dashboard=False, log_to_driver=False)
    rllib.register()
    algo = rllib.ppo_config(args).build_algo()
    start_iteration = 0
    if args.resume:
        algo.restore(str(found[-1].resolve()))  # an RLlib checkpoint (pickles): resume your own runs only
        start_iteration = int(found[-1].name.split("_")[1])
        print(f"resuming from {found[-1]} at iteration {start_iteration}")
    if start_iteration >= args.iterations:
        fail(f"the run already has {start_iteration} iterations >= --iterations {args.iterations}")

    paper = args.env.replace(scenario="paper", n_obstacles=None, max_cycles=args.eval_max_cycles, init_noise=0.0)
    rows = [r for r in run_records.read_evaluations(out / run_records.EVALUATIONS)
            if r["iteration"] <= start_iteration] if args.resume else []
    timesteps = int(rows[-1]["timesteps"]) if rows else 0

    scalars = run_records.TensorBoardScalars(out, args.tensorboard)

    def evaluate(iteration: int) -> None:
        t0 = time.perf_counter()
        policy = RLlibPolicy(algo.get_module(rllib.MODULE))
        metrics = run_records.evaluate_policy(policy, paper)
        rows.append({"iteration": float(iteration), "timesteps": float(timesteps), **metrics,
                     "eval_seconds": time.perf_counter() - t0})
        run_records.write_evaluations(out / run_records.EVALUATIONS, rows)
        scalars.add(rows[-1])
        figures.learning_curve(rows, out / run_records.CURVE, title="RLlib PPO on the paper scenario")
        tqdm.write(f"eval @ {timesteps:,} agent-steps: I_MAX {metrics['i_max_mean']:.2f}, "
                   f"formation err {metrics['formation_error_mean']:.3f} m, collisions {metrics['collisions_total']:.0f}")

    def save(iteration: int) -> None:
        algo.save(str((checkpoints / f"iter_{iteration:06d}").resolve()))
        for old in sorted(checkpoints.glob("iter_*"))[:-2]:
            shutil.rmtree(old)

    if not rows:
        evaluate(start_iteration)
    bar = tqdm(total=args.iterations, initial=start_iteration, unit="iter", disable=not args.progress)
    wall = time.perf_counter()
    sampled = 0
    for iteration in range(start_iteration + 1, args.iterations + 1):
        result = algo.train()
        steps = int(sum(result["env_runners"]["num_agent_steps_sampled"].values()))
        sampled += steps
        timesteps += steps
        bar.update(1)
        bar.set_postfix(agent_steps=f"{timesteps:,}")
        if iteration % args.checkpoint_every == 0 or iteration == args.iterations:
            save(iteration)
        if iteration % args.eval_every == 0 or iteration == args.iterations:
            evaluate(iteration)
    bar.close()
    wall = time.perf_counter() - wall
    algo.stop()
    scalars.close()
    ray.shutdown()
    run = {"iterations": args.iterations, "timesteps": timesteps, "resumed_from_iteration": start_iteration,
           "wall_time_s": wall, "agent_steps_per_s": sampled / wall, "num_env_runners": args.num_env_runners,
           "num_envs_per_env_runner": args.num_envs_per_env_runner,
           "final_evaluation": rows[-1], "ray": ray.__version__}
    atomic_write(out / "run.json", json.dumps(run, indent=2) + "\n")
    final = rows[-1]
    print(f"trained {sampled:,} agent-steps in {wall:.0f} s ({sampled / wall:,.0f}/s); paper scenario: "
          f"I_MAX {final['i_max_mean']:.2f}, formation error {final['formation_error_mean']:.3f} m")
    print(f"wrote {out}/checkpoints/, evaluations.csv, learning_curve.png, run.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
