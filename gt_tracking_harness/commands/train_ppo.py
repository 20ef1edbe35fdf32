#!/usr/bin/env python
"""Train PPO (Stable-Baselines3) on the target-tracking env, one policy shared by all robots.

Each robot of each env copy is one slot of an SB3 `VecEnv` (`gt_tracking_env.vector`), so the
network sees one robot's egocentric observation and picks its turn rate. Truncation at
`--max-cycles` reaches SB3 as truncation (bootstrapped). Trains on random scenarios by default
and evaluates on the paper scenario every `--eval-every` timesteps. The run folder (`--out`)
gets args.json, model.zip, checkpoints/, evaluations.csv, learning_curve.png, run.json and
tensorboard/ (if tensorboard is installed).

    python scripts/train_ppo.py --total-timesteps 2000000 --out runs/ppo
    python scripts/train_ppo.py --out runs/ppo --resume          # continue from the last checkpoint
    python scripts/evaluate_baselines.py --ppo runs/ppo/model.zip  # compare with the baselines

Timesteps count agent-steps (one robot for one control period of 0.1 s).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from gt_tracking_harness.cli import OneLineParser, positive_int, seed_list
from gt_tracking_harness.learning import PPOArgs, arg, args_json, dataclass_parser, parse_run_args, redeclare, require
from gt_tracking_env import EnvConfig
from gt_tracking_env.threads import set_torch_threads

#: The training env's defaults: random scenarios, shorter episodes, jittered starts.
TRAIN_ENV = EnvConfig(scenario="random", max_cycles=1000, init_noise=0.05)


@dataclass
class Args(PPOArgs):
    out: str = redeclare(PPOArgs, "out", "runs/ppo")
    seed: int = redeclare(PPOArgs, "seed", 0, "seeds the envs, PPO and torch: the same seed gives the same run")
    env: EnvConfig = redeclare(PPOArgs, "env", TRAIN_ENV, "the training env (flags --scenario, --n-robots, --params, "
                               "...; the paper-scenario evaluation uses the same N, params and formation)")
    ent_coef: float = redeclare(PPOArgs, "ent_coef", 0.0, "entropy bonus (0.01 gave a worse paper-scenario result, "
                                "see README)")
    total_timesteps: int = arg(10_000_000, "agent-steps to train for (all robots of all copies)")
    n_envs: int = arg(8, "env copies (slots = n_envs x n_robots)")
    n_workers: int = arg(0, "0: step the copies in this process; k: in k worker processes")
    batched: bool = arg(False, "step the copies as the worlds of one batched env (one compiled call; no workers)")
    reward_scale: float = arg(0.01, "factor on rewards (costs are 10-100 per step)")
    n_steps: int = arg(256, "steps per slot per rollout")
    torch_threads: int = arg(1, "torch CPU threads (1 keeps runs bit-identical and leaves cores to the envs)")
    checkpoint_every: int = arg(250_000, "timesteps between checkpoints (an interruption loses at most this many)")
    eval_every: int = arg(500_000, "timesteps between evaluations on the paper scenario")
    eval_seeds: tuple[int, ...] = arg((), "jittered paper episodes per evaluation besides the canonical one, e.g. 0,1")
    references: str = arg("results/paper/summary.json", "baseline summary drawn on the learning curve (if it exists)")

    def check(self) -> None:
        super().check()
        check(self)


def parser() -> OneLineParser:
    ints = {f.name: positive_int for f in dataclasses.fields(Args) if f.type == "int" and f.name not in ("seed", "n_workers")}
    return dataclass_parser(Args, __doc__.split("\n\n")[0], TRAIN_ENV, types={**ints, "eval_seeds": seed_list})


#: Arguments a resumed run cannot change: they fix the rollout buffer, the network or the spaces.
FIXED_ON_RESUME = ("n_steps", "n_envs", "net_arch")
FIXED_ENV_ON_RESUME = ("n_robots", "obs_obstacles", "observe_robots", "observation")


def parse(argv: list[str] | None) -> tuple[Args, dict[str, tuple]]:
    """Defaults, or the run's saved args.json with --resume, updated by the arguments given
    (`learning.parse_run_args`, as every trainer). Returns the arguments and, when resuming,
    what the given ones change ({name: (old, new)}); a change to `FIXED_ON_RESUME` or
    `FIXED_ENV_ON_RESUME` is refused, naming it."""
    return parse_run_args(Args, parser(), argv, FIXED_ON_RESUME, FIXED_ENV_ON_RESUME)


def check(a: Args) -> None:
    require(a, ("n_workers",), lambda v: v >= 0, ">= 0")
    if a.batched and a.n_workers:
        raise ValueError(f"--batched steps every copy in this process; --n-workers must be 0, got {a.n_workers}")
    if a.n_workers > a.n_envs:
        raise ValueError(f"--n-workers must be at most --n-envs ({a.n_envs}), got {a.n_workers}")
    require(a, ("reward_scale",), lambda v: v > 0, "> 0")
    rollout = a.n_steps * a.n_envs * a.env.n_robots
    if a.batch_size > rollout:
        raise ValueError(f"--batch-size {a.batch_size} exceeds a rollout (n_steps x n_envs x n_robots = {rollout})")


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.cli import sigterm_as_ctrl_c
    from gt_tracking_harness.learning import release_run_folders

    try:
        with sigterm_as_ctrl_c():
            return _main(argv)
    finally:
        release_run_folders()  # the run folder's lock (`start_run_folder`), however the run ends


def _main(argv: list[str] | None = None) -> int:
    args, changes = parse(argv)
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import set_random_seed

    from gt_tracking_harness import run_records, training
    from gt_tracking_harness.files import atomic_write

    from gt_tracking_harness.learning import start_run_folder

    ap = parser()
    fail = ap.error
    out = start_run_folder(ap, args, (f"{training.CHECKPOINTS}/*.zip", "model.zip"))
    checkpoint, saved = None, None
    if args.resume:
        found = training.intact_checkpoint(out)
        if found is None:
            fail(f"--resume: no intact checkpoint in {str(out / training.CHECKPOINTS)!r}")
        checkpoint, saved, damaged = found
        for path, reason in damaged:
            print(f"checkpoint {path} is damaged ({reason}); resuming from the older {checkpoint.name}", file=sys.stderr)
        if saved.num_timesteps >= args.total_timesteps:
            fail(f"the run already has {saved.num_timesteps} timesteps >= --total-timesteps {args.total_timesteps}")
    try:
        (out / training.CHECKPOINTS).mkdir(exist_ok=True)
        atomic_write(out / "args.json", args_json(args))
    except OSError as err:
        fail(f"cannot write the run folder {str(out)!r}: {err}")

    set_torch_threads(args.torch_threads)
    venv = training.make_vec_env(args.env, args.n_envs, args.n_workers, args.reward_scale, args.batched)
    tensorboard_log = str(out / "tensorboard") if args.tensorboard and run_records.tensorboard_available() else None
    model = PPO(
        "MlpPolicy", venv, learning_rate=args.learning_rate, n_steps=args.n_steps, batch_size=args.batch_size,
        n_epochs=args.n_epochs, gamma=args.gamma, gae_lambda=args.gae_lambda, clip_range=args.clip_range,
        ent_coef=args.ent_coef, policy_kwargs={"net_arch": [int(x) for x in args.net_arch.split(",")]},
        tensorboard_log=tensorboard_log, seed=args.seed, device="cpu", verbose=0,
    )
    if tensorboard_log is None:
        training.without_log_folder(model)
    if checkpoint is not None:
        # the weights and optimizer state only (no pickled object is loaded); the
        # hyperparameters are this command's, so changes the run allows take effect
        model.set_parameters(str(checkpoint), exact_match=True, device="cpu")
        model.num_timesteps = saved.num_timesteps
        model._n_updates = int(saved.data.get("_n_updates", 0))
        # a resumed run is reproducible too: seed from the step it resumes at
        set_random_seed(args.seed + model.num_timesteps)
        venv.seed(args.seed + model.num_timesteps)
        print(f"resuming from {checkpoint} at {model.num_timesteps:,} timesteps")
        if changes:
            print("applying changed arguments: " + ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changes.items()))
    start_steps = model.num_timesteps
    paper = args.env.replace(scenario="paper", n_obstacles=None, max_cycles=args.eval_max_cycles, init_noise=0.0)
    evaluation = training.PaperEvaluation(
        out, args.eval_every, paper, args.eval_seeds, args.env.init_noise, resume=args.resume,
        references=run_records.references_from_summary(Path(args.references)), verbose=int(args.progress),
    )
    callbacks = CallbackList([training.ProgressBar(args.progress), training.CheckpointEvery(out, args.checkpoint_every),
                              evaluation])
    start = time.perf_counter()
    try:
        model.learn(args.total_timesteps - model.num_timesteps, callback=callbacks,
                    reset_num_timesteps=checkpoint is None, tb_log_name="ppo")
    except KeyboardInterrupt:  # Ctrl-C (or SIGTERM, see main): the checkpoints written so far are kept
        venv.close()
        kept = training.latest_checkpoint(out)
        hint = (f"rerun with --resume to continue {str(out)!r} from {kept.name}" if kept else
                f"{str(out)!r} has no checkpoint yet: start the run again (without --resume)")
        print(f"train_ppo.py: interrupted; {hint}", file=sys.stderr)
        return 130
    wall = time.perf_counter() - start
    venv.close()
    training.save_model(model, out / "model.zip")
    final = evaluation.rows[-1]
    run = {"timesteps": model.num_timesteps, "resumed_from": start_steps, "wall_time_s": wall,
           "agent_steps_per_s": (model.num_timesteps - start_steps) / wall,
           "eval_seconds": sum(r["eval_seconds"] for r in evaluation.rows if r["timesteps"] > start_steps),
           "final_evaluation": final, "torch": torch.__version__, "cpu": run_records.cpu_name()}
    atomic_write(out / "run.json", json.dumps(run, indent=2) + "\n")
    print(f"trained {model.num_timesteps - start_steps:,} timesteps in {wall:.0f} s; paper scenario: "
          f"I_MAX {final['i_max_mean']:.2f}, formation error {final['formation_error_mean']:.3f} m, "
          f"collisions {final['collisions_total']:.0f}")
    print(f"wrote {out}/model.zip, evaluations.csv, learning_curve.png, run.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
