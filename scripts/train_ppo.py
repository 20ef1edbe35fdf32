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

import argparse
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")

from baselines.cli import OneLineParser, positive_int, seed_list  # noqa: E402


def arg(default, help: str, **kw):
    return field(default=default, metadata={"help": help, **kw})


@dataclass
class Args:
    out: str = arg("runs/ppo", "run folder")
    total_timesteps: int = arg(10_000_000, "agent-steps to train for (all robots of all copies)")
    seed: int = arg(0, "seeds the envs, PPO and torch: the same seed gives the same run")
    resume: bool = arg(False, "continue from the newest checkpoint in --out (its args.json, "
                              "updated by the arguments given now)")
    # env
    scenario: str = arg("random", "training scenario", choices=("random", "paper"))
    n_robots: int = arg(3, "robots N (evaluation on the paper scenario uses the same N)")
    n_obstacles: int = arg(2, "obstacles of each random scenario")
    max_cycles: int = arg(1000, "steps before truncation (truncation is bootstrapped)")
    init_noise: float = arg(0.05, "start jitter [m]")
    n_envs: int = arg(8, "env copies (slots = n_envs x n_robots)")
    n_workers: int = arg(0, "0: step the copies in this process; k: in k worker processes")
    # PPO
    reward_scale: float = arg(0.01, "factor on rewards (costs are 10-100 per step)")
    learning_rate: float = arg(3e-4, "Adam step size")
    n_steps: int = arg(256, "steps per slot per rollout")
    batch_size: int = arg(1024, "minibatch size")
    n_epochs: int = arg(5, "passes over each rollout")
    gamma: float = arg(0.98, "discount (horizon about 5 s)")
    gae_lambda: float = arg(0.95, "GAE lambda")
    clip_range: float = arg(0.2, "PPO clip range")
    ent_coef: float = arg(0.0, "entropy bonus (0.01 gave a worse paper-scenario result, see README)")
    net_arch: str = arg("64,64", "hidden layer sizes of the policy and value networks")
    torch_threads: int = arg(1, "torch CPU threads (1 keeps runs bit-identical and leaves cores to the envs)")
    # bookkeeping
    checkpoint_every: int = arg(250_000, "timesteps between checkpoints (an interruption loses at most this many)")
    eval_every: int = arg(500_000, "timesteps between evaluations on the paper scenario")
    eval_max_cycles: int = arg(6000, "step limit of evaluation episodes (the paper route takes 5,501)")
    eval_seeds: tuple[int, ...] = arg((), "jittered paper episodes per evaluation besides the canonical one, e.g. 0,1")
    references: str = arg("results/paper/summary.json", "baseline summary drawn on the learning curve (if it exists)")
    tensorboard: bool = arg(True, "log to --out/tensorboard when tensorboard is installed")
    progress: bool = arg(True, "show a progress bar")


def parser() -> OneLineParser:
    ap = OneLineParser(description=__doc__.split("\n\n")[0], argument_default=argparse.SUPPRESS)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        help_ = f"{f.metadata['help']} (default: {f.default})"
        if f.type == "bool":
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, help=help_)
        elif f.name == "eval_seeds":
            ap.add_argument(flag, type=seed_list, help=help_)
        elif f.type == "int":
            kind = positive_int if f.name not in ("seed", "n_obstacles", "n_workers") else int
            ap.add_argument(flag, type=kind, help=help_)
        else:
            ap.add_argument(flag, type=float if f.type == "float" else str, choices=f.metadata.get("choices"), help=help_)
    return ap


def parse(argv: list[str] | None) -> Args:
    """Defaults, or the run's saved args.json with --resume, updated by the arguments given."""
    ap = parser()
    given = vars(ap.parse_args(argv))
    args = Args()
    if given.get("resume"):
        saved = Path(given.get("out", args.out)) / "args.json"
        if not saved.is_file():
            ap.error(f"--resume: {str(saved)!r} does not exist (no run to resume in --out)")
        stored = json.loads(saved.read_text())
        args = Args(**{**stored, "eval_seeds": tuple(stored["eval_seeds"])})
    args = dataclasses.replace(args, **given)
    try:
        check(args)
    except ValueError as err:
        ap.error(str(err))
    return args


def check(a: Args) -> None:
    if a.seed < 0 or a.n_obstacles < 0 or a.n_workers < 0:
        raise ValueError(f"--seed, --n-obstacles and --n-workers must be >= 0, got {a.seed}, {a.n_obstacles}, {a.n_workers}")
    if a.n_workers > a.n_envs:
        raise ValueError(f"--n-workers must be at most --n-envs ({a.n_envs}), got {a.n_workers}")
    if a.n_robots > 16:
        raise ValueError(f"--n-robots must be in 1..16, got {a.n_robots}")
    for name in ("reward_scale", "learning_rate", "clip_range"):
        if not getattr(a, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {getattr(a, name)}")
    for name in ("gamma", "gae_lambda"):
        if not 0 < getattr(a, name) <= 1:
            raise ValueError(f"--{name.replace('_', '-')} must be in (0, 1], got {getattr(a, name)}")
    if not a.ent_coef >= 0:
        raise ValueError(f"--ent-coef must be >= 0, got {a.ent_coef}")
    if not 0 <= a.init_noise <= 1:
        raise ValueError(f"--init-noise must be in [0, 1] m, got {a.init_noise}")
    if a.batch_size > a.n_steps * a.n_envs * a.n_robots:
        raise ValueError(f"--batch-size {a.batch_size} exceeds a rollout (n_steps x n_envs x n_robots = "
                         f"{a.n_steps * a.n_envs * a.n_robots})")
    try:
        layers = [int(x) for x in a.net_arch.split(",")]
    except ValueError:
        layers = [0]
    if not layers or min(layers) <= 0:
        raise ValueError(f"--net-arch must be comma-separated positive integers, got {a.net_arch!r}")


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import set_random_seed

    import gt_tracking_env
    from baselines import training

    out = Path(args.out)
    env_config = {"scenario": args.scenario, "n_robots": args.n_robots, "n_obstacles": args.n_obstacles,
                  "max_cycles": args.max_cycles, "init_noise": args.init_noise}
    fail = parser().error
    try:
        gt_tracking_env.parallel_env(**env_config)  # bad env values fail here, in one line
    except ValueError as err:
        fail(str(err))
    checkpoint = training.latest_checkpoint(out) if args.resume else None
    if args.resume and checkpoint is None:
        fail(f"--resume: no checkpoint in {str(out / training.CHECKPOINTS)!r}")
    if not args.resume and (training.latest_checkpoint(out) or (out / "model.zip").exists()):
        fail(f"{str(out)!r} already holds a run: pass --resume to continue it or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    (out / training.CHECKPOINTS).mkdir(exist_ok=True)
    (out / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2) + "\n")

    torch.set_num_threads(args.torch_threads)
    venv = training.make_vec_env(env_config, args.n_envs, args.n_workers, args.reward_scale)
    tensorboard_log = None
    if args.tensorboard:
        try:
            import tensorboard  # noqa: F401

            tensorboard_log = str(out / "tensorboard")
        except ImportError:
            print("tensorboard is not installed: no TensorBoard logs", file=sys.stderr)
    if checkpoint is not None:
        try:
            model = PPO.load(checkpoint, env=venv, device="cpu", tensorboard_log=tensorboard_log)
        except ValueError as err:  # e.g. spaces of a different N
            venv.close()
            fail(f"cannot resume from {str(checkpoint)!r}: {err}".replace("\n", " "))
        if model.num_timesteps >= args.total_timesteps:
            venv.close()
            fail(f"the run already has {model.num_timesteps} timesteps >= --total-timesteps {args.total_timesteps}")
        # a resumed run is reproducible too: seed from the step it resumes at
        set_random_seed(args.seed + model.num_timesteps)
        venv.seed(args.seed + model.num_timesteps)
        print(f"resuming from {checkpoint} at {model.num_timesteps:,} timesteps")
    else:
        model = PPO(
            "MlpPolicy", venv, learning_rate=args.learning_rate, n_steps=args.n_steps, batch_size=args.batch_size,
            n_epochs=args.n_epochs, gamma=args.gamma, gae_lambda=args.gae_lambda, clip_range=args.clip_range,
            ent_coef=args.ent_coef, policy_kwargs={"net_arch": [int(x) for x in args.net_arch.split(",")]},
            tensorboard_log=tensorboard_log, seed=args.seed, device="cpu", verbose=0,
        )
    start_steps = model.num_timesteps
    evaluation = training.PaperEvaluation(
        out, args.eval_every, args.n_robots, args.eval_seeds, args.init_noise, args.eval_max_cycles,
        references=training.references_from_summary(Path(args.references)), verbose=int(args.progress),
    )
    callbacks = CallbackList([training.ProgressBar(args.progress), training.CheckpointEvery(out, args.checkpoint_every),
                              evaluation])
    start = time.perf_counter()
    model.learn(args.total_timesteps - model.num_timesteps, callback=callbacks,
                reset_num_timesteps=checkpoint is None, tb_log_name="ppo")
    wall = time.perf_counter() - start
    venv.close()
    training.save_model(model, out / "model.zip")
    final = evaluation.rows[-1]
    run = {"timesteps": model.num_timesteps, "resumed_from": start_steps, "wall_time_s": wall,
           "agent_steps_per_s": (model.num_timesteps - start_steps) / wall,
           "eval_seconds": sum(r["eval_seconds"] for r in evaluation.rows if r["timesteps"] > start_steps),
           "final_evaluation": final, "torch": torch.__version__}
    (out / "run.json").write_text(json.dumps(run, indent=2) + "\n")
    print(f"trained {model.num_timesteps - start_steps:,} timesteps in {wall:.0f} s; paper scenario: "
          f"I_MAX {final['i_max_mean']:.2f}, formation error {final['formation_error_mean']:.3f} m, "
          f"collisions {final['collisions_total']:.0f}")
    print(f"wrote {out}/model.zip, evaluations.csv, learning_curve.png, run.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
