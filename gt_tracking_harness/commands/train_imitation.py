#!/usr/bin/env python
"""Imitate a game-theoretic controller from each robot's own observation: behaviour cloning,
then DAgger.

Round 0 drives the batched env's worlds with the teacher (Nash or switching, `--teacher`), a
share `--perturb` of the robots' actions replaced by random ones so that the data also holds
states off the teacher's path. Every later round drives them with the actor being trained (the
same perturbation) and labels every visited state with the teacher's decision there (DAgger:
Ross et al., AISTATS 2011). After each round the actor is trained on all the data so far
(cross-entropy to the teacher's actions), saved, and validated on random-scenario episodes whose
seeds no evaluation uses. The actor reads one robot's observation only; the teacher reads the
whole game state.

    python scripts/train_imitation.py --out runs/imitation-n3
    python scripts/train_imitation.py --out runs/imitation-n3 --resume --rounds 8   # more rounds
    python scripts/evaluate_baselines.py --policies nash,switching --actor runs/imitation-n3/actor.pt
    python scripts/train_imitation.py --out runs/imitation-mix --team-sizes 3,5,8,16 --observe-robots 2 \
        --task large_team     # one actor for several team sizes (the k nearest robots observed)

The run folder: args.json, data/round_<k>.npz (observations, labels; never rewritten),
checkpoint.pt (actor, optimizer, round), actor.pt (the best validated actor), actor_last.pt,
actors/round_<k>.pt (the actor after each round: round_000.pt is plain behaviour cloning),
evaluations.csv, learning_curve.png, run.json. Timesteps count agent-steps collected.
"""

from __future__ import annotations

import io
import sys
import time
import functools
from dataclasses import dataclass
from typing import Any, ClassVar
from pathlib import Path

import numpy as np

from gt_tracking_harness.cli import seed_list
from gt_tracking_harness.learning import ActorArgs, arg, dataclass_parser, parse_run_args, redeclare, require
from gt_tracking_env import EnvConfig
from gt_tracking_env.threads import set_torch_threads

#: Random scenarios, episodes longer than a round (a round's worlds start afresh), jittered starts.
TRAIN_ENV = EnvConfig(scenario="random", max_cycles=10_000, init_noise=0.05)


@dataclass
class Args(ActorArgs):
    out: str = redeclare(ActorArgs, "out", "runs/imitation")
    seed: int = redeclare(ActorArgs, "seed", 0, "seeds the training worlds, the perturbations and torch")
    resume: bool = redeclare(ActorArgs, "resume", False, "continue the run in --out after its last finished round")
    env: EnvConfig = redeclare(ActorArgs, "env", TRAIN_ENV)
    learning_rate: float = redeclare(ActorArgs, "learning_rate", 1e-3)
    n_epochs: int = redeclare(ActorArgs, "n_epochs", 8, "passes over all the data after each round")
    batch_size: int = redeclare(ActorArgs, "batch_size", 2048, "minibatch size")
    teacher: str = arg("switching", "the controller imitated: a policy name, e.g. switching, nash")
    rounds: int = arg(6, "rounds: round 0 behaviour cloning, rounds 1.. DAgger")
    n_envs: int = arg(32, "worlds of the batched env per round (per team size with --team-sizes)")
    team_sizes: tuple[int, ...] = arg((), "train one actor over these team sizes at once (one batched env each; "
                                          "needs --observe-robots, so that every size observes alike); "
                                          "empty: --n-robots only")
    round_steps: int = arg(3000, "control periods per round (each world's episode starts afresh each round)")
    perturb: float = arg(0.2, "share of the executed actions replaced by random ones (the label stays the teacher's)")
    #: Fields added after runs were made, with the value those runs had: their args.json resume.
    ADDED_FIELDS: ClassVar[dict[str, Any]] = {"tensorboard": False, "team_sizes": ()}
    #: Names older run folders' args.json use (before one vocabulary across the trainers).
    RENAMED_FIELDS: ClassVar[dict[str, str]] = {"hidden": "net_arch", "epochs": "n_epochs", "n_worlds": "n_envs",
                                                       "val_episodes": "eval_episodes", "val_max_cycles": "eval_max_cycles"}

    def check(self) -> None:
        from gt_tracking_harness.episodes import check_policy_name

        super().check()
        require(self, ("rounds", "n_envs", "round_steps"), lambda v: v >= 1, ">= 1")
        require(self, ("perturb",), lambda v: 0 <= v <= 1, "in [0, 1]")
        if self.team_sizes:
            if self.env.observe_robots is None:
                raise ValueError(f"--team-sizes {','.join(map(str, self.team_sizes))} needs --observe-robots k (the k "
                                 f"nearest robots): with every other robot observed, each size observes differently")
            if len(set(self.team_sizes)) != len(self.team_sizes) or min(self.team_sizes) < 1:
                raise ValueError(f"--team-sizes must be distinct sizes >= 1, got {self.team_sizes}")
        if self.teacher.partition(":")[0] in ("ppo", "rllib", "actor"):
            raise ValueError(f"--teacher must be a controller (e.g. nash, switching), got {self.teacher!r}")
        for env in self.envs():
            check_policy_name(self.teacher, env)

    def envs(self) -> list[EnvConfig]:
        """The training envs: one per team size (`team_sizes`), else `env` alone."""
        return [self.env.replace(n_robots=n) for n in self.team_sizes] if self.team_sizes else [self.env]


#: Arguments a resumed run cannot change (they fix the network, the data's meaning or a round's size).
FIXED_ON_RESUME = ("net_arch", "teacher", "seed", "n_envs", "round_steps", "team_sizes")
parser = functools.partial(dataclass_parser, Args, __doc__.split("\n\n")[0], TRAIN_ENV,
                           types={"team_sizes": seed_list})


def parse(argv: list[str] | None) -> Args:  # `parse_run_args`: on resume, FIXED_ON_RESUME may not change
    return parse_run_args(Args, parser(), argv, FIXED_ON_RESUME)[0]


def collect(batch, teacher, actor, round_: int, args: Args, rng: np.random.Generator, bar,
            part: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """One round's data from one engine (`part`: its index among the team sizes): each visited
    state's observations (T·B·N, D) and the teacher's labels."""
    import torch

    from gt_tracking_harness.learning import train_seed

    seed = train_seed(args.seed, round_ * max(1, len(args.team_sizes)) + part, args.n_envs)
    obs, _ = batch.reset(seed=seed)
    teacher.reset(seed=seed)
    observations, labels = [], []
    for _ in range(args.round_steps):
        label = teacher.act(obs, batch)
        if round_ == 0:
            action = label.copy()
        else:
            with torch.no_grad():
                action = actor(torch.from_numpy(obs)).argmax(dim=-1).numpy()
        flip = rng.random(action.shape) < args.perturb
        action[flip] = rng.integers(0, 3, int(flip.sum()))
        observations.append(obs.reshape(-1, obs.shape[-1]))
        labels.append(label.ravel().astype(np.int8))
        obs, _, terminated, truncated, _ = batch.step(action)
        ended = np.flatnonzero(terminated | truncated)
        if len(ended):
            teacher.reset(seed=None, worlds=ended)
        bar.update(obs.shape[0] * obs.shape[1])
    return np.concatenate(observations), np.concatenate(labels)


def round_file(data_dir: Path, round_: int) -> Path:
    return data_dir / f"round_{round_:03d}.npz"


def save_round(data_dir: Path, round_: int, observations: np.ndarray, labels: np.ndarray) -> None:
    from gt_tracking_harness.files import atomic_write

    buffer = io.BytesIO()
    np.savez(buffer, observations=observations, labels=labels)
    atomic_write(round_file(data_dir, round_), buffer.getvalue())


def read_rounds(data_dir: Path, n_rounds: int, observation_size: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The data of the first `n_rounds` rounds for a resumed run, each file checked whole (it
    exists, is an intact .npz of no pickles, holds finite float32 observations of this env's
    size and one label in 0..2 for each); ValueError naming the file otherwise."""
    import zipfile

    from gt_tracking_env.validation import first_line

    rounds = []
    for k in range(n_rounds):
        path = round_file(data_dir, k)
        try:
            with np.load(path, allow_pickle=False) as data:
                if set(data.files) != {"observations", "labels"}:
                    raise ValueError(f"it holds {sorted(data.files)}, not observations and labels")
                obs, label = data["observations"], data["labels"]
            if obs.dtype != np.float32 or obs.ndim != 2 or obs.shape[1] != observation_size:
                raise ValueError(f"its observations are {obs.dtype} {obs.shape}, not float32 (n, {observation_size})")
            if label.shape != (len(obs),) or label.dtype.kind not in "iu" or len(label) and not (
                    label.min() >= 0 and label.max() <= 2):
                raise ValueError(f"its labels ({label.dtype} {label.shape}) are not one turn rate 0..2 per observation")
            if not np.isfinite(obs).all():
                raise ValueError("its observations hold non-finite values")
        except FileNotFoundError:
            raise ValueError(f"--resume: {str(path)!r} is missing: the run's data of round {k} is gone; start the "
                             f"run again in another --out") from None
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
            message = first_line(err)
            raise ValueError(f"--resume: {str(path)!r} is damaged ({message}); start the run again in another "
                             f"--out") from None
        rounds.append((obs, label))
    return rounds


def fit(actor, optimizer, observations: np.ndarray, labels: np.ndarray, args: Args, generator) -> tuple[float, float]:
    """`args.n_epochs` passes of cross-entropy over the data: (last epoch's loss, accuracy)."""
    import torch

    x, y = torch.from_numpy(observations), torch.from_numpy(labels.astype(np.int64))
    actor.train()
    for _ in range(args.n_epochs):
        order = torch.randperm(len(x), generator=generator)
        total, correct = 0.0, 0
        for start in range(0, len(x), args.batch_size):
            idx = order[start:start + args.batch_size]
            logits = actor(x[idx])
            loss = torch.nn.functional.cross_entropy(logits, y[idx])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
            correct += int((logits.argmax(dim=-1) == y[idx]).sum())
    actor.eval()
    return total / len(x), correct / len(x)


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.learning import run_trainer

    return run_trainer(_main, argv, "train_imitation.py")


def _main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = parse(argv)
    import torch
    from tqdm.auto import tqdm

    import gt_tracking_env
    from baselines.actor import make_actor, parse_hidden, save_actor
    from baselines.batch import BatchPolicy
    from gt_tracking_harness.files import atomic_write
    from gt_tracking_harness import run_records
    from gt_tracking_harness.learning import (RunRecords, accept_run_args, interrupts_deferred, read_checkpoint, restore_state,
                                     start_run_folder, validation_env, validation_seeds, write_json)

    out = Path(args.out)
    checkpoint = start_run_folder(ap, args) / "checkpoint.pt"
    data_dir = out / "data"
    data_dir.mkdir(exist_ok=True)

    set_torch_threads(args.torch_threads)
    torch.manual_seed(args.seed)
    envs = args.envs()
    batches = [gt_tracking_env.batched_env(args.n_envs, **env.kwargs()) for env in envs]
    size = batches[0].observations.shape[-1]  # the same for every team size (checked: --observe-robots)
    hidden = parse_hidden(args.net_arch)
    actor = make_actor(size, hidden)
    optimizer = torch.optim.Adam(actor.parameters(), lr=args.learning_rate)
    start_round, wall_before, finished = 0, 0.0, []
    if args.resume:
        try:
            state = read_checkpoint(checkpoint, ("actor", "optimizer", "round", "wall_time_s"))
            restore_state(actor, state["actor"], checkpoint, "actor")
            restore_state(optimizer, state["optimizer"], checkpoint, "optimizer")
            start_round, wall_before = int(state["round"]) + 1, float(state["wall_time_s"])
            if start_round >= args.rounds:
                raise ValueError(f"the run already has {start_round} rounds >= --rounds {args.rounds}")
            finished = read_rounds(data_dir, start_round, size)
        except ValueError as err:
            ap.error(str(err))
        print(f"resuming after round {start_round - 1}")
    accept_run_args(out, args)
    for g in optimizer.param_groups:
        g["lr"] = args.learning_rate
    teachers = [BatchPolicy(args.teacher, args.n_envs) for _ in batches]
    val_envs = [validation_env(env, args.eval_max_cycles) for env in envs]

    def validate(policy: str) -> dict[str, float]:
        """The validation episodes (as the worlds of one batched env), per team size; with several
        sizes each metric's mean over them, and each size's under "n<N>/"."""
        per_size = [run_records.evaluate_policy(policy, env, validation_seeds(args.eval_episodes), canonical=False)
                    for env in val_envs]
        if len(per_size) == 1:
            return per_size[0]
        out = {k: float(np.mean([m[k] for m in per_size])) for k in per_size[0]}
        out.update({f"n{env.n_robots}/{k}": v for env, m in zip(envs, per_size) for k, v in m.items()})
        return out

    references = {args.teacher: validate(args.teacher)}
    per_round = args.round_steps * args.n_envs * sum(env.n_robots for env in envs)
    records = RunRecords(out, f"imitation of {args.teacher} (validation: random scenario)", references,
                         args.resume, upto=start_round * per_round, tensorboard=args.tensorboard)
    # all data so far: the finished rounds read once (checked on resume), each new round kept as it comes
    observations, labels = [obs for obs, _ in finished], [label for _, label in finished]
    bar = tqdm(total=args.rounds * per_round, initial=start_round * per_round, unit="step", dynamic_ncols=True,
               disable=not args.progress)
    start = time.perf_counter()
    for round_ in range(start_round, args.rounds):
        rng = np.random.default_rng([args.seed, round_])
        generator = torch.Generator().manual_seed(args.seed * 1000 + round_)
        t0 = time.perf_counter()
        parts = [collect(b, teacher, actor, round_, args, rng, bar, j) for j, (b, teacher) in enumerate(zip(batches, teachers))]
        obs, label = np.concatenate([o for o, _ in parts]), np.concatenate([y for _, y in parts])
        save_round(data_dir, round_, obs, label)
        observations.append(obs)
        labels.append(label)
        all_obs, all_labels = np.concatenate(observations), np.concatenate(labels)
        t1 = time.perf_counter()
        loss, accuracy = fit(actor, optimizer, all_obs, all_labels, args, generator)
        t2 = time.perf_counter()
        wall = wall_before + time.perf_counter() - start
        save_actor(out / "actor_last.pt", actor, hidden, {
            "script": "train_imitation.py", "round": round_, "teacher": args.teacher,
            # an actor of several team sizes takes any N (its observation holds the k nearest robots)
            "n_robots": None if args.team_sizes else args.env.n_robots,
            **({"team_sizes": list(args.team_sizes)} if args.team_sizes else {}),
            "timesteps": (round_ + 1) * per_round, "wall_time_s": wall})
        row = {"timesteps": float((round_ + 1) * per_round), "round": float(round_), "samples": float(len(all_obs)),
               "loss": loss, "accuracy": accuracy, **validate(f"actor:{out / 'actor_last.pt'}"),
               "collect_seconds": t1 - t0, "fit_seconds": t2 - t1, "wall_time_s": wall}
        with interrupts_deferred():  # the round's records and its checkpoint are written together
            records.add(row)
            (out / "actors").mkdir(exist_ok=True)
            atomic_write(out / "actors" / f"round_{round_:03d}.pt", (out / "actor_last.pt").read_bytes())
            if records.best() is row:
                atomic_write(out / "actor.pt", (out / "actor_last.pt").read_bytes())
            saved = io.BytesIO()
            torch.save({"actor": actor.state_dict(), "optimizer": optimizer.state_dict(), "round": round_,
                        "wall_time_s": wall}, saved)
            atomic_write(checkpoint, saved.getvalue())
        tqdm.write(f"round {round_}: {len(all_obs):,} samples, accuracy {accuracy:.3f}; validation I_MAX "
                   f"{row['i_max_mean']:.2f} ({args.teacher} {references[args.teacher]['i_max_mean']:.2f}), "
                   f"contacts {row['collisions_total']:.2f}, lost steps {row['lost_steps']:.0f}")
    bar.close()
    records.scalars.close()
    best = records.best()
    write_json(out / "run.json", {"timesteps": args.rounds * per_round, "wall_time_s": wall_before + time.perf_counter() - start,
                                  "best_round": int(best["round"]), "best_validation": best,
                                  "teacher_validation": references[args.teacher], "torch": torch.__version__,
                                  "cpu": run_records.cpu_name()})
    print(f"wrote {out}/actor.pt (round {int(best['round'])}: validation I_MAX {best['i_max_mean']:.2f}), "
          f"evaluations.csv, learning_curve.png, run.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
