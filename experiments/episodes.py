"""Closed-loop episodes: what to run (`EpisodeSpec`), running one (`run_episode`) and many
(`run_many`, in a process pool)."""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import gt_tracking_env
from baselines.policies import LEARNED, POLICIES, make_policy
from gt_tracking_env import EnvConfig, model
from gt_tracking_env.physics import CONTACT_KINDS

from . import metrics

#: Label of the noise-free episode.
CANONICAL = "canonical"


@dataclass(frozen=True)
class EpisodeSpec:
    """One evaluation episode.

    Attributes:
        policy: a name in `POLICIES`, or "ppo:<path>" for a saved Stable-Baselines3 model.
        episode: "canonical" (noise-free) or "seed-<k>" (jittered start, seed k).
        seed: the env seed (0 for the canonical episode).
        init_noise: start jitter [m] (0 for the canonical episode); overrides `env`'s.
        env: the env's configuration.
        record: keep per-step traces (for figures).
    """

    policy: str
    episode: str
    seed: int
    init_noise: float
    env: EnvConfig = field(default_factory=EnvConfig)
    record: bool = False


def episode_specs(
    policies: Sequence[str],
    seeds: Sequence[int],
    init_noise: float,
    canonical: bool = True,
    env: EnvConfig | None = None,
) -> list[EpisodeSpec]:
    """The canonical episode (if asked) plus one jittered episode per seed, per policy."""
    env = EnvConfig() if env is None else env
    specs = []
    for name in policies:
        if canonical:
            specs.append(EpisodeSpec(name, CANONICAL, 0, 0.0, env, record=True))
        for k in seeds:
            specs.append(EpisodeSpec(name, f"seed-{k}", int(k), init_noise, env))
    return specs


def check_policy_name(name: str, env: EnvConfig | None = None) -> None:
    """Raise ValueError unless `name` is a baseline (with its settings, "name(key=value,...)"),
    or "ppo:<path>" of a PPO model that fits an env made with `env`."""
    if name.split(":", 1)[0] in LEARNED and ":" in name:
        policy = make_policy(name)  # ValueError for a missing file or one we cannot load
        instance = gt_tracking_env.parallel_env(**(env or EnvConfig()).kwargs())
        instance.reset(seed=0)
        policy._check_spaces(instance)
        return
    policy = make_policy(name)  # ValueError for an unknown name or setting, e.g. "nash(method=fast)"
    if hasattr(policy, "method_for"):  # e.g. method=exhaustive for more robots than the tensor holds
        policy.method_for((env or EnvConfig()).n_robots)


def split_policy_names(text: str) -> tuple[str, ...]:
    """Comma-separated policy names, commas inside a name's settings kept:
    "nash,switching(leader_from=realised,threshold=8)" → ("nash", "switching(...)")."""
    names, depth, current = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            names.append(current)
            current = ""
        else:
            current += ch
    return tuple(n.strip() for n in [*names, current] if n.strip())


@dataclass
class EpisodeResult:
    """Per-episode metrics (one CSV row) and, when recorded, the per-step traces."""

    metrics: dict[str, Any]
    traces: dict[str, np.ndarray] = field(default_factory=dict)


def half_size(frame: np.ndarray) -> np.ndarray:
    """A frame at half its width and height (2 × 2 pixel means): a whole episode's GIF stays
    a few MB."""
    h, w = frame.shape[0] // 2 * 2, frame.shape[1] // 2 * 2
    f = frame[:h, :w].astype(np.uint16)
    return ((f[0::2, 0::2] + f[1::2, 0::2] + f[0::2, 1::2] + f[1::2, 1::2] + 2) // 4).astype(np.uint8)


def run_episode(spec: EpisodeSpec, frame_every: int = 0, policy: Any = None) -> EpisodeResult:
    """Run one closed-loop episode and measure it.

    Args:
        spec: what to run.
        frame_every: if > 0, also keep an `rgb_array` frame every that many steps (for GIFs and
            videos), at half size (640 × 360), with the policy's info in the panel.
        policy: an object with the policy protocol to use instead of loading `spec.policy`
            (which then only labels the results), e.g. a model being trained.
    """
    env = gt_tracking_env.parallel_env(**spec.env.replace(
        init_noise=spec.init_noise, render_mode="rgb_array" if frame_every else None,
    ).kwargs())
    if policy is None:
        policy = make_policy(spec.policy)
    obs, _ = env.reset(seed=spec.seed)
    policy.reset(seed=spec.seed)
    n, p = env.n_robots, env.params
    positions, targets, slots, headings = [], [], [], []
    i_max, mean_cost, modes, messages, decision_time, no_pure = [], [], [], [], [], []
    lost, collisions = [], np.zeros(len(CONTACT_KINDS), dtype=np.int64)
    lost_at = metrics.lost_distances(env.unwrapped.formation_offsets)
    frames = [half_size(env.render())] if frame_every else []
    terminated = False
    while env.agents:
        actions = policy.act(obs, env)
        info = policy.info
        obs, rewards, terms, _, infos = env.step(actions)
        state = env.game_state()
        costs = np.array([-rewards[a] for a in env.possible_agents])
        i_max.append(costs.max())
        mean_cost.append(costs.mean())
        modes.append(info.get("mode") == "stackelberg")
        messages.append(int(info.get("messages", 0)))
        decision_time.append(float(info.get("decision_time", 0.0)))
        no_pure.append(info.get("pure") is False)
        for a in env.possible_agents:
            collisions += [infos[a]["collisions"][k] for k in CONTACT_KINDS]
        lost.append(any(infos[a]["distance_to_target"] > limit for a, limit in zip(env.possible_agents, lost_at)))
        positions.append(state.positions)
        targets.append(state.target)
        slots.append(model.realised_slots(state))
        headings.append(state.headings)
        terminated = all(terms.values())
        if frame_every and len(positions) % frame_every == 0:
            env.set_overlay({"policy": policy.name, **info})
            frames.append(half_size(env.render()))
    env.close()

    pos, tgt, slt = np.array(positions), np.array(targets), np.array(slots)
    i_max_a = np.array(i_max)
    ferr = metrics.formation_errors(pos, slt)
    reversed_ = metrics.order_reversed(pos, slt)
    steps = len(i_max)
    row: dict[str, Any] = {
        "policy": spec.policy,
        "episode": spec.episode,
        "seed": spec.seed,
        "init_noise": spec.init_noise,
        "steps": steps,
        "completed": bool(terminated),
        "i_max_mean": float(i_max_a.mean()),
        "i_max_p95": float(np.percentile(i_max_a, 95)),
        "i_max_max": float(i_max_a.max()),
        "mean_cost": float(np.mean(mean_cost)),
        "formation_error_mean": float(ferr.mean()),
        "formation_error_final": float(ferr[-1]),
        "reversal_steps": int(reversed_.sum()),
        "final_order_ok": bool(not reversed_[-1]),
        "angular_reversal_steps": int(metrics.sustained(
            metrics.angular_order_differs(pos, slt, tgt), metrics.ANGULAR_REVERSAL_MIN_STEPS).sum()),
        **{f"collisions_{k}": int(collisions[j]) for j, k in enumerate(CONTACT_KINDS)},
        "min_clearance": float(metrics.min_clearances(pos, tgt, env.scenario.obstacles, p.Dr, p.obstacle_radius).min()),
        "lost_steps": int(np.sum(lost)),
        "stackelberg_steps": int(np.sum(modes)),
        "messages": int(np.sum(messages)),
        "comm_ratio": metrics.communication_ratio(int(np.sum(messages)), steps, n),
        "no_pure_nash_steps": int(np.sum(no_pure)),
        "decision_time_ms": 1e3 * float(np.mean(decision_time)),
    }
    traces: dict[str, np.ndarray] = {}
    if spec.record:
        traces = {
            "positions": pos.astype(np.float32), "target": tgt.astype(np.float32),
            "slots": slt.astype(np.float32), "i_max": i_max_a, "stackelberg": np.array(modes),
            "route": env.scenario.waypoints, "obstacles": env.scenario.obstacles,
        }
    if frame_every:
        traces["frames"] = np.array(frames)
    return EpisodeResult(row, traces)


def exit_with_parent(parent_pid: int, interval: float = 0.5) -> None:
    """Pool-worker initializer: a daemon thread ends this process within `interval` seconds
    of its parent's death (SIGKILL included, which no cleanup in the parent can catch); the
    resource tracker then sees its last writer go and exits too."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run_many(
    specs: Sequence[EpisodeSpec],
    workers: int = 1,
    on_done: Callable[[EpisodeSpec, EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Run episodes (in a process pool when workers > 1); results in the order of `specs`.

    Each episode is seeded by its spec alone, so the results do not depend on `workers`.
    """
    results: list[EpisodeResult | None] = [None] * len(specs)
    if workers <= 1:
        for k, spec in enumerate(specs):
            results[k] = run_episode(spec)
            if on_done:
                on_done(spec, results[k])
    else:
        # spawn, not fork: a forked child of a process that has loaded torch (PPO) can hang
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(run_episode, spec): k for k, spec in enumerate(specs)}
            for fut in as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                if on_done:
                    on_done(specs[k], results[k])
    return [r for r in results if r is not None]
