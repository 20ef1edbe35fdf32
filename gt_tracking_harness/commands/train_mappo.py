#!/usr/bin/env python
"""PPO fine-tuning of a decentralised actor, with a centralised critic (MAPPO) or without.

The actor maps one robot's own observation to its turn rate and is shared by all robots; it
starts from an imitation actor (`--init`, from scripts/train_imitation.py) or from scratch. The
critic sees, with `--critic central`, the env's global state `env.state()` joined to the robot's
own observation (MAPPO's agent-specific global state: Yu et al., NeurIPS 2022) and, with
`--critic local`, the robot's observation alone (independent PPO with a shared network). The
critic is used in training only. Optional: `--kl-coef`, a KL penalty toward the starting actor
that fades out over `--kl-steps`, and `--critic-warmup`, timesteps in which only the critic
learns (a fresh critic's advantages would otherwise undo the imitation start).

Rewards: `--reward own` is the env's reward −I_i; `--reward team` gives every robot −max_j I_j,
the team's maximum cost the evaluation's I_MAX averages. Value targets are normalised by a
running mean and deviation (MAPPO's value normalisation). Samples come from one batched env
whose worlds run on between updates; truncated episodes are bootstrapped with the critic's
value of their final state.

    python scripts/train_mappo.py --init runs/imitation-n3/actor.pt --out runs/mappo-n3
    python scripts/train_mappo.py --out runs/mappo-n3 --resume --total-timesteps 4000000
    python scripts/evaluate_baselines.py --actor runs/mappo-n3/actor.pt

Run folder: args.json, checkpoint.pt, actor.pt (the best validated actor), actor_last.pt,
evaluations.csv, learning_curve.png, run.json. Timesteps count agent-steps.
"""

from __future__ import annotations

import copy
import io
import sys
import time
import functools
from dataclasses import dataclass
from typing import ClassVar
from pathlib import Path

import numpy as np

from gt_tracking_harness.learning import ActorArgs, PPOArgs, arg, dataclass_parser, parse_run_args, redeclare, require
from gt_tracking_env import EnvConfig
from gt_tracking_env.threads import set_torch_threads

TRAIN_ENV = EnvConfig(scenario="random", max_cycles=3000, init_noise=0.05)


@dataclass
class Args(ActorArgs, PPOArgs):
    out: str = redeclare(ActorArgs, "out", "runs/mappo")
    resume: bool = redeclare(ActorArgs, "resume", False,
                             "continue from checkpoint.pt in --out where the run stood (networks, worlds, sampler)")
    env: EnvConfig = redeclare(ActorArgs, "env", TRAIN_ENV)
    learning_rate: float = redeclare(ActorArgs, "learning_rate", 1e-4, "actor Adam step size")
    net_arch: str = redeclare(ActorArgs, "net_arch", "256,256",
                              "hidden layer sizes of a fresh actor and of the critic (--init fixes the actor's)")
    gamma: float = redeclare(PPOArgs, "gamma", 0.99, "discount (horizon about 10 s)")
    clip_range: float = redeclare(PPOArgs, "clip_range", 0.1)
    init: str = arg("", "an actor file to start from (from train_imitation.py); empty: from scratch")
    critic: str = arg("central", "central: env.state() + own observation; local: own observation",
                      choices=("central", "local"))
    reward: str = arg("own", "own: -I_i (the env's reward); team: -max_j I_j for every robot", choices=("own", "team"))
    total_timesteps: int = arg(1_000_000, "agent-steps to train for")
    n_envs: int = arg(32, "worlds of the batched env")
    n_steps: int = arg(256, "control periods per world per rollout")
    reward_scale: float = arg(0.1, "factor on rewards")
    critic_learning_rate: float = arg(1e-3, "critic Adam step size")
    kl_coef: float = arg(0.1, "weight of KL(starting actor || actor) at the start (fades linearly to 0; "
                              "needs --init, 0 from scratch)")
    kl_steps: int = arg(1_000_000, "timesteps over which the KL weight fades to 0")
    critic_warmup: int = arg(250_000, "first timesteps in which only the critic learns")
    max_grad_norm: float = arg(0.5, "gradient clipping")
    eval_every: int = arg(250_000, "timesteps between validations (and checkpoints)")
    #: Fields added after runs were made, with the value those runs had: their args.json resume.
    ADDED_FIELDS: ClassVar[dict[str, bool]] = {"tensorboard": False}
    #: Names older run folders' args.json use (before one vocabulary across the trainers).
    RENAMED_FIELDS: ClassVar[dict[str, str]] = {"hidden": "net_arch", "n_worlds": "n_envs", "actor_lr": "learning_rate",
                                                       "critic_lr": "critic_learning_rate", "val_every": "eval_every",
                                                       "val_episodes": "eval_episodes", "val_max_cycles": "eval_max_cycles"}

    def check(self) -> None:
        super().check()
        require(self, ("total_timesteps", "n_envs", "n_steps", "kl_steps", "eval_every"), lambda v: v >= 1, ">= 1")
        require(self, ("critic_warmup", "kl_coef"), lambda v: v >= 0, ">= 0")
        require(self, ("reward_scale", "critic_learning_rate", "max_grad_norm"), lambda v: v > 0, "> 0")
        if self.kl_coef > 0 and not self.init:
            raise ValueError(f"--kl-coef {self.kl_coef} needs --init (the actor the penalty pulls toward); "
                             f"pass --kl-coef 0 to train from scratch")
        rollout = self.n_envs * self.n_steps * self.env.n_robots
        if self.batch_size > rollout:
            raise ValueError(f"--batch-size {self.batch_size} exceeds a rollout (n_envs x n_steps x n_robots = {rollout})")
        if self.init and not Path(self.init).is_file():
            raise ValueError(f"--init {self.init!r} does not exist")


FIXED_ON_RESUME = ("net_arch", "critic", "init", "n_envs", "n_steps")
parser = functools.partial(dataclass_parser, Args, __doc__.split("\n\n")[0], TRAIN_ENV)


def parse(argv: list[str] | None) -> Args:  # `parse_run_args`: on resume, FIXED_ON_RESUME may not change
    return parse_run_args(Args, parser(), argv, FIXED_ON_RESUME)[0]


#: What a checkpoint.pt of this script holds.
CHECKPOINT_KEYS = ("actor", "critic", "optimizer", "input_norm", "value_norm", "timesteps", "updates", "wall_time_s")


class RunningNorm:
    """Running mean and variance (Chan et al.'s parallel update) of features or value targets."""

    def __init__(self, size: int) -> None:
        self.mean, self.var, self.count = np.zeros(size), np.ones(size), 1e-4

    def update(self, x: np.ndarray) -> None:
        x = x.reshape(-1, self.mean.size).astype(np.float64)
        mean, var, n = x.mean(axis=0), x.var(axis=0), len(x)
        delta, total = mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var * n + delta ** 2 * self.count * n / total) / total
        self.count = total

    def normalise(self, x):
        return (x - self.mean.astype(np.float32)) / np.sqrt(self.var + 1e-8).astype(np.float32)

    def denormalise(self, x):
        return x * np.sqrt(self.var + 1e-8).astype(np.float32) + self.mean.astype(np.float32)

    def state(self) -> dict:
        import torch

        return {"mean": torch.from_numpy(self.mean.copy()), "var": torch.from_numpy(self.var.copy()),
                "count": float(self.count)}

    def load_state_dict(self, s: dict) -> None:
        """`state()`'s dict back; ValueError unless its shapes are this norm's, its variances
        non-negative and its count positive."""
        mean, var, count = s["mean"].numpy().astype(np.float64), s["var"].numpy().astype(np.float64), float(s["count"])
        if mean.shape != self.mean.shape or var.shape != self.mean.shape:
            raise ValueError(f"its shapes {mean.shape} and {var.shape} are not {self.mean.shape}")
        if not (var >= 0).all() or not count > 0:
            raise ValueError("its variances are negative or its count is not positive")
        self.mean, self.var, self.count = mean, var, count


def critic_inputs(obs: np.ndarray, state: np.ndarray | None) -> np.ndarray:
    """(B, N, D) observations → the critic's inputs: the observation, or the global state (B, S)
    joined to each robot's observation."""
    if state is None:
        return obs
    n = obs.shape[1]
    return np.concatenate([np.repeat(state[:, None, :], n, axis=1), obs], axis=-1)


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.learning import run_trainer

    return run_trainer(_main, argv, "train_mappo.py")


def _main(argv: list[str] | None = None) -> int:
    ap = parser()
    args = parse(argv)
    import torch
    from tqdm.auto import tqdm

    import gt_tracking_env
    from baselines.actor import load_actor, make_actor, mlp, parse_hidden, save_actor
    from gt_tracking_harness.files import atomic_write
    from gt_tracking_harness import run_records
    from gt_tracking_harness.learning import (RunRecords, accept_run_args, interrupts_deferred, read_checkpoint, restore_state,
                                     start_run_folder, train_seed, validation_env, validation_seeds, write_json)
    from gt_tracking_env.batched import snapshots_from_bytes, snapshots_to_bytes
    from gt_tracking_env.observations import build_state

    out = Path(args.out)
    checkpoint = start_run_folder(ap, args) / "checkpoint.pt"
    set_torch_threads(args.torch_threads)
    torch.manual_seed(args.seed)

    batch = gt_tracking_env.batched_env(args.n_envs, **args.env.kwargs())
    obs, _ = batch.reset(seed=train_seed(args.seed, 0, args.n_envs))
    central = args.critic == "central"
    n_obs = obs.shape[-1]
    n_in = n_obs + (batch.state().shape[-1] if central else 0)
    if args.init:
        try:
            actor, meta = load_actor(args.init)
        except ValueError as err:
            ap.error(f"--init: {err}")
        if actor[0].in_features != n_obs:
            ap.error(f"--init {args.init!r} takes observations of size {actor[0].in_features}; this env's are {n_obs}")
        reference = copy.deepcopy(actor)
        actor_hidden = meta["hidden"]
        # the start's own training counts toward this actor's cost
        init_cost = (float(meta["meta"].get("timesteps", 0)), float(meta["meta"].get("wall_time_s", 0.0)))
    else:
        actor_hidden = parse_hidden(args.net_arch)
        actor, reference = make_actor(n_obs, actor_hidden), None
        init_cost = (0.0, 0.0)
    critic = mlp([n_in, *parse_hidden(args.net_arch), 1])
    optimizer = torch.optim.Adam([{"params": actor.parameters(), "lr": args.learning_rate},
                                  {"params": critic.parameters(), "lr": args.critic_learning_rate}], eps=1e-5)
    input_norm, value_norm = RunningNorm(n_in), RunningNorm(1)
    timesteps, updates, wall_before = 0, 0, 0.0
    if args.resume:
        try:
            saved = read_checkpoint(checkpoint, CHECKPOINT_KEYS)
            for name, module in (("actor", actor), ("critic", critic), ("optimizer", optimizer)):
                restore_state(module, saved[name], checkpoint, name)
            for name, norm in (("input_norm", input_norm), ("value_norm", value_norm)):
                restore_state(norm, saved[name], checkpoint, name)
            timesteps, updates, wall_before = int(saved["timesteps"]), int(saved["updates"]), float(saved["wall_time_s"])
            if timesteps >= args.total_timesteps:
                raise ValueError(f"the run already has {timesteps} timesteps >= --total-timesteps {args.total_timesteps}")
        except ValueError as err:
            ap.error(str(err))
        if "worlds" in saved:  # the worlds and the sampler as they were: the uninterrupted run, bit for bit
            try:
                snapshots = snapshots_from_bytes(saved["worlds"].numpy().tobytes())
                if len(snapshots) != args.n_envs:
                    raise ValueError(f"it holds {len(snapshots)} worlds, not {args.n_envs}")
                for w, snapshot in enumerate(snapshots):
                    batch.restore(snapshot, w)
                torch.set_rng_state(saved["torch_rng"])
            except (ValueError, TypeError, RuntimeError, KeyError) as err:
                ap.error(f"--resume: the worlds in {str(checkpoint)!r} cannot be restored: {err}")
            obs = batch.observations.copy()
            print(f"resuming at {timesteps:,} timesteps")
        else:  # a checkpoint of an earlier version holds no worlds
            torch.manual_seed(args.seed + updates)
            obs, _ = batch.reset(seed=train_seed(args.seed, updates, args.n_envs))
            print(f"resuming at {timesteps:,} timesteps (the worlds restart: the checkpoint holds none)")
    accept_run_args(out, args)
    for group, lr in zip(optimizer.param_groups, (args.learning_rate, args.critic_learning_rate)):
        group["lr"] = lr

    val_env = validation_env(args.env, args.eval_max_cycles)

    def validate(policy: str) -> dict[str, float]:  # the validation episodes, as the worlds of one batched env
        return run_records.evaluate_policy(policy, val_env, validation_seeds(args.eval_episodes), canonical=False)

    references = {name: validate(name) for name in ("nash", "switching")}
    records = RunRecords(out, f"PPO ({args.critic} critic, {args.reward} reward; validation: random scenario)",
                         references, args.resume, upto=timesteps, tensorboard=args.tensorboard)

    def validate_now() -> None:
        wall = wall_before + time.perf_counter() - start
        save_actor(out / "actor_last.pt", actor, actor_hidden, {
            "script": "train_mappo.py", "init": args.init, "critic": args.critic, "reward": args.reward,
            "n_robots": args.env.n_robots, "init_timesteps": init_cost[0], "timesteps": init_cost[0] + timesteps,
            "wall_time_s": init_cost[1] + wall})
        t0 = time.perf_counter()
        row = {"timesteps": float(timesteps), **last_update, **validate(f"actor:{out / 'actor_last.pt'}"),
               "eval_seconds": time.perf_counter() - t0, "wall_time_s": wall}
        with interrupts_deferred():  # the row, the best actor and the checkpoint are written together
            records.add(row)
            if records.best() is row:
                atomic_write(out / "actor.pt", (out / "actor_last.pt").read_bytes())
            buffer = io.BytesIO()
            worlds = snapshots_to_bytes([batch.snapshot(w) for w in range(batch.n_worlds)])
            torch.save({"actor": actor.state_dict(), "critic": critic.state_dict(), "optimizer": optimizer.state_dict(),
                        "input_norm": input_norm.state(), "value_norm": value_norm.state(), "timesteps": timesteps,
                        "updates": updates, "wall_time_s": row["wall_time_s"],
                        "worlds": torch.frombuffer(bytearray(worlds), dtype=torch.uint8),
                        "torch_rng": torch.get_rng_state()}, buffer)
            atomic_write(checkpoint, buffer.getvalue())
        tqdm.write(f"{timesteps:,} steps: validation I_MAX {row['i_max_mean']:.2f} (switching "
                   f"{references['switching']['i_max_mean']:.2f}), formation err {row['formation_error_mean']:.3f} m, "
                   f"contacts {row['collisions_total']:.2f}, lost steps {row['lost_steps']:.1f}")

    start = time.perf_counter()
    last_update = {"approx_kl": 0.0, "clip_fraction": 0.0, "kl_to_start": 0.0}
    if not records.rows:
        validate_now()
    last_val = timesteps
    B, N, T = args.n_envs, args.env.n_robots, args.n_steps
    bar = tqdm(total=args.total_timesteps, initial=timesteps, unit="step", dynamic_ncols=True, disable=not args.progress)

    def values(inputs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            v = critic(torch.from_numpy(input_norm.normalise(inputs).astype(np.float32))).squeeze(-1).numpy()
        return value_norm.denormalise(v)

    while timesteps < args.total_timesteps:
        # --- rollout: T control periods of every world --------------------------------------
        buf_in = np.zeros((T, B, N, n_in), np.float32)
        buf_obs = np.zeros((T, B, N, n_obs), np.float32)
        buf_act = np.zeros((T, B, N), np.int64)
        buf_logp, buf_val, buf_rew = (np.zeros((T, B, N), np.float32) for _ in range(3))
        buf_done = np.zeros((T, B), np.float32)
        for t in range(T):
            inputs = critic_inputs(obs, batch.state() if central else None)
            with torch.no_grad():
                dist = torch.distributions.Categorical(logits=actor(torch.from_numpy(obs)))
                action = dist.sample()
                buf_logp[t] = dist.log_prob(action).numpy()
            buf_in[t], buf_obs[t], buf_act[t] = inputs, obs, action.numpy()
            buf_val[t] = values(inputs)
            obs, rewards, terminated, truncated, infos = batch.step(buf_act[t])
            costs = -rewards
            if args.reward == "team":
                costs = np.repeat(costs.max(axis=1, keepdims=True), N, axis=1)
            buf_rew[t] = -args.reward_scale * costs
            for w in np.flatnonzero(truncated):  # bootstrap a cut episode with its final state's value
                final_state = build_state(batch.final_game_states[int(w)])[None] if central else None
                final = critic_inputs(infos["final_obs"][w][None], final_state)
                buf_rew[t, w] += args.gamma * values(final)[0]
            buf_done[t] = terminated | truncated
            bar.update(B * N)
        timesteps += T * B * N
        # --- GAE (Schulman et al. 2016) ---------------------------------------------------
        next_value = values(critic_inputs(obs, batch.state() if central else None))
        advantages = np.zeros_like(buf_rew)
        gae = np.zeros((B, N), np.float32)
        for t in reversed(range(T)):
            nonterminal = 1.0 - buf_done[t][:, None]
            following = next_value if t == T - 1 else buf_val[t + 1]
            delta = buf_rew[t] + args.gamma * following * nonterminal - buf_val[t]
            gae = delta + args.gamma * args.gae_lambda * nonterminal * gae
            advantages[t] = gae
        returns = advantages + buf_val
        input_norm.update(buf_in)
        value_norm.update(returns)
        # --- PPO update -------------------------------------------------------------------
        x_in = torch.from_numpy(input_norm.normalise(buf_in.reshape(-1, n_in)).astype(np.float32))
        x_obs = torch.from_numpy(buf_obs.reshape(-1, n_obs))
        acts = torch.from_numpy(buf_act.ravel())
        old_logp = torch.from_numpy(buf_logp.ravel())
        adv = torch.from_numpy(advantages.ravel())
        target = torch.from_numpy(value_norm.normalise(returns.ravel()[:, None]).astype(np.float32)).squeeze(-1)
        actor_learns = timesteps > args.critic_warmup
        kl_weight = args.kl_coef * max(0.0, 1.0 - timesteps / args.kl_steps)
        generator = torch.Generator().manual_seed(args.seed * 100_003 + updates)
        stats = {"clip_fraction": 0.0, "approx_kl": 0.0, "kl_to_start": 0.0, "n": 0}
        for _ in range(args.n_epochs):
            order = torch.randperm(len(acts), generator=generator)
            for begin in range(0, len(acts), args.batch_size):
                idx = order[begin:begin + args.batch_size]
                value_loss = ((critic(x_in[idx]).squeeze(-1) - target[idx]) ** 2).mean()
                loss = 0.5 * value_loss
                if actor_learns:
                    logits = actor(x_obs[idx])
                    dist = torch.distributions.Categorical(logits=logits)
                    ratio = torch.exp(dist.log_prob(acts[idx]) - old_logp[idx])
                    a = adv[idx]
                    a = (a - a.mean()) / (a.std() + 1e-8)
                    policy_loss = -torch.min(ratio * a, ratio.clamp(1 - args.clip_range, 1 + args.clip_range) * a).mean()
                    loss = loss + policy_loss - args.ent_coef * dist.entropy().mean()
                    if reference is not None:  # measured throughout, a loss term while its weight lasts
                        with torch.no_grad():
                            start_logp = torch.log_softmax(reference(x_obs[idx]), dim=-1)
                        kl = (start_logp.exp() * (start_logp - torch.log_softmax(logits, dim=-1))).sum(-1).mean()
                        if kl_weight > 0:
                            loss = loss + kl_weight * kl
                        stats["kl_to_start"] += float(kl.detach())
                    with torch.no_grad():
                        stats["clip_fraction"] += float(((ratio - 1).abs() > args.clip_range).float().mean())
                        stats["approx_kl"] += float(((ratio - 1) - ratio.log()).mean())
                stats["n"] += 1
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_([*actor.parameters(), *critic.parameters()], args.max_grad_norm)
                optimizer.step()
        updates += 1
        last_update = {k: stats[k] / max(1, stats["n"]) for k in last_update}
        if timesteps - last_val >= args.eval_every or timesteps >= args.total_timesteps:
            validate_now()
            last_val = timesteps
    bar.close()
    records.scalars.close()
    best = records.best()
    write_json(out / "run.json", {"timesteps": timesteps, "wall_time_s": wall_before + time.perf_counter() - start,
                                  "best_timesteps": int(best["timesteps"]), "best_validation": best,
                                  "references_validation": references, "torch": torch.__version__,
                                  "cpu": run_records.cpu_name()})
    print(f"wrote {out}/actor.pt (at {int(best['timesteps']):,} steps: validation I_MAX {best['i_max_mean']:.2f}), "
          f"evaluations.csv, learning_curve.png, run.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
