"""The reproduction study of the paper's claims: the switching-threshold sweep, the measurements
of why switching ≈ Nash here, and the alternative readings of the paper's gaps.

Every study runs closed-loop episodes on the same seeds for every variant (`seeds`, start
jitter `init_noise`) and reports means with 95 % confidence intervals (Student t over
episodes). `scripts/reproduction.py` is the front end; docs/reproduction.md reports the runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

import gt_tracking_env
from baselines import equilibria
from baselines.policies import make_policy
from gt_tracking_env import EnvConfig
from gt_tracking_env.model import cost_tensor

from .episodes import EpisodeSpec, run_many
from .execution import Runner
from .metrics import value
from .summaries import PAPER_COMM_SHARE as PAPER_SHARE


def get(row: dict[str, Any], name: str) -> float:
    """A row's own column, or a metric derived from it (`collisions_total`)."""
    return float(row[name]) if name in row else float(value(row, name))


def ci95(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (Student t; 0 for one value)."""
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return float(x.mean()), 0.0
    return float(x.mean()), float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))


def strict_comm_ratio(row: dict[str, Any], n_robots: int) -> float:
    """The stricter reading of communication: every step the robots exchange their costs (N
    broadcasts, to know I_MAX), plus the leader's decision on Stackelberg steps; relative to
    always-Stackelberg's N + 1 per step. the default reading (`comm_ratio`) counts only Stackelberg
    steps (N + 1 each)."""
    steps = row["steps"]
    return (n_robots * steps + row["stackelberg_steps"]) / ((n_robots + 1) * steps) if steps else 0.0


# --- 1. the threshold sweep ---------------------------------------------------------------------


def sweep_specs(thresholds: Sequence[float], seeds: Sequence[int], init_noise: float, env: EnvConfig) -> list[EpisodeSpec]:
    """Switching at each Ith (through `params.Ith`) on the seeded episodes, plus Nash for reference."""
    specs = []
    for ith in thresholds:
        config = env.replace(params=dataclasses.replace(env.params, Ith=float(ith)))
        specs += [EpisodeSpec("switching", f"seed-{k}", int(k), init_noise, config) for k in seeds]
    specs += [EpisodeSpec("nash", f"seed-{k}", int(k), init_noise, env) for k in seeds]
    return specs


def sweep(thresholds: Sequence[float], seeds: Sequence[int], init_noise: float, env: EnvConfig,
          runner: Runner = Runner(workers=2)) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per-episode rows and per-threshold summaries (mean, CI) of both communication readings,
    the share of Stackelberg steps, I_MAX, formation error and both reversal measures."""
    specs = sweep_specs(thresholds, seeds, init_noise, env)
    results = run_many(specs, runner)
    rows = []
    for spec, result in zip(specs, results):
        r = dict(result.metrics)
        r["Ith"] = spec.env.params.Ith if spec.policy == "switching" else math.inf
        r["comm_strict"] = strict_comm_ratio(r, env.n_robots) if spec.policy == "switching" else 0.0
        r["stackelberg_share"] = r["stackelberg_steps"] / r["steps"]
        rows.append(r)
    summary = []
    for key in dict.fromkeys((r["policy"], r["Ith"]) for r in rows):
        sub = [r for r in rows if (r["policy"], r["Ith"]) == key]
        entry: dict[str, Any] = {"policy": key[0], "Ith": key[1], "episodes": len(sub)}
        for name in ("comm_ratio", "comm_strict", "stackelberg_share", "i_max_mean", "formation_error_mean",
                     "reversal_steps", "angular_reversal_steps", "collisions_total"):
            entry[name], entry[f"{name}_ci95"] = ci95([get(r, name) for r in sub])
        summary.append(entry)
    return rows, summary


def threshold_for_share(summary: list[dict[str, Any]], key: str, share: float = PAPER_SHARE) -> float | None:
    """The Ith at which switching's mean communication (reading `key`) crosses `share`, by linear
    interpolation between the swept values; None if the sweep never crosses it."""
    points = sorted((e["Ith"], e[key]) for e in summary if e["policy"] == "switching" and math.isfinite(e["Ith"]))
    for (t0, c0), (t1, c1) in zip(points, points[1:]):
        if (c0 - share) * (c1 - share) <= 0 and c0 != c1:
            return t0 + (share - c0) * (t1 - t0) / (c1 - c0)
    return None


# --- 2. why switching ≈ Nash here ----------------------------------------------------------------


def dominant_robots(costs: np.ndarray) -> int:
    """How many robots have a (weakly) dominant action: one action that is a best reply to every
    profile of the others."""
    tol = equilibria.tolerance(costs)
    count = 0
    for i in range(costs.shape[0]):
        own = costs[i]
        best = own.min(axis=i, keepdims=True)
        is_best = np.moveaxis(own <= best + tol, i, 0).reshape(own.shape[i], -1)
        count += bool(is_best.all(axis=1).any())
    return count


def separability(seed: int, init_noise: float, env: EnvConfig) -> dict[str, np.ndarray]:
    """Per step of the switching controller's episode on `seed`: robots with a dominant action,
    whether the Nash and always-Stackelberg profiles differ, the number of pure equilibria,
    whether switching chose Stackelberg; and per step the mean distance between the robots of
    the Nash episode and of the switching episode on the same seed [m]."""
    config = env.replace(init_noise=init_noise)
    traces: dict[str, Any] = {k: [] for k in ("dominant", "differ", "equilibria", "stackelberg")}
    paths: dict[str, list[np.ndarray]] = {}
    for name in ("switching", "nash"):
        sim = gt_tracking_env.parallel_env(**config.kwargs())
        obs, _ = sim.reset(seed=seed)
        policy = make_policy(name)
        paths[name] = []
        while sim.agents:
            if name == "switching":
                c = cost_tensor(sim.game_state())
                nash = equilibria.nash_details(c)
                stack = equilibria.always_stackelberg_details(c)
                traces["dominant"].append(dominant_robots(c))
                traces["differ"].append(nash.profile != stack.profile)
                traces["equilibria"].append(len(nash.equilibria) if nash.pure else 0)
            actions = policy.act(obs, sim)
            if name == "switching":
                traces["stackelberg"].append(policy.info["mode"] == "stackelberg")
            obs, *_ = sim.step(actions)
            paths[name].append(sim.game_state().positions)
    n = min(len(paths["nash"]), len(paths["switching"]))
    gap = np.linalg.norm(np.array(paths["nash"][:n]) - np.array(paths["switching"][:n]), axis=-1).mean(axis=1)
    out = {k: np.asarray(v) for k, v in traces.items()}
    out["trajectory_gap"] = gap
    return out


# --- 3. readings of the paper ---------------------------------------------------------------------

#: Each alternative reading of a gap docs/model.md resolved: (name, what it changes, policies, env change).
READINGS: list[tuple[str, str, dict[str, str], dict[str, Any]]] = [
    ("default", "the defaults (docs/model.md)",
     {"nash": "nash", "stackelberg": "stackelberg", "switching": "switching"}, {}),
    ("leader_realised", "leader = the robot with the largest realised cost now (not at the predicted Nash profile)",
     {"stackelberg": "stackelberg(leader_from=realised)", "switching": "switching(leader_from=realised)"}, {}),
    ("ties_eq23", "followers pick among their equilibria by Eq. 23 alone (not in the leader's favour)",
     {"stackelberg": "stackelberg(follower_ties=eq23)", "switching": "switching(follower_ties=eq23)"}, {}),
    ("i1_surface", "I1 on the gaps between disc surfaces (not centre distances), in the game and the reward",
     {"nash": "nash", "stackelberg": "stackelberg", "switching": "switching"}, {"I1_distance": "surface"}),
]


def readings(seeds: Sequence[int], init_noise: float, env: EnvConfig, runner: Runner = Runner(workers=2)) -> list[dict[str, Any]]:
    """Per-episode rows of every reading's policies on the same seeded episodes, each row
    tagged with its reading and the plain policy it stands for."""
    specs, tags = [], []
    for name, _, policies, params in READINGS:
        config = env.replace(params=dataclasses.replace(env.params, **params)) if params else env
        for plain, policy in policies.items():
            for k in seeds:
                specs.append(EpisodeSpec(policy, f"seed-{k}", int(k), init_noise, config))
                tags.append((name, plain))
    rows = []
    for (reading, plain), result in zip(tags, run_many(specs, runner)):
        r = dict(result.metrics)
        r["reading"], r["as"] = reading, plain
        r["comm_strict"] = strict_comm_ratio(r, env.n_robots) if plain == "switching" else (
            1.0 if plain == "stackelberg" else 0.0)
        rows.append(r)
    return rows


def readings_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per reading: the paper's claims measured (mean, CI), with Nash rows of the default reading
    standing in where a reading does not change Nash."""
    out = []
    for name, what, policies, _ in READINGS:
        def pick(plain: str) -> list[dict[str, Any]]:
            own = [r for r in rows if r["reading"] == name and r["as"] == plain]
            return own or [r for r in rows if r["reading"] == "default" and r["as"] == plain]

        sw, na, st = pick("switching"), pick("nash"), pick("stackelberg")
        entry: dict[str, Any] = {"reading": name, "what": what, "episodes": len(sw)}
        for label, key, sub in (("switching comm (default)", "comm_ratio", sw), ("switching comm (strict)", "comm_strict", sw),
                                ("switching I_MAX", "i_max_mean", sw), ("Nash I_MAX", "i_max_mean", na),
                                ("Stackelberg I_MAX", "i_max_mean", st),
                                ("switching formation err", "formation_error_mean", sw),
                                ("Nash formation err", "formation_error_mean", na),
                                ("switching reversal (angular)", "angular_reversal_steps", sw),
                                ("Nash reversal (angular)", "angular_reversal_steps", na),
                                ("Nash reversal (assignment)", "reversal_steps", na)):
            entry[label] = ci95([get(r, key) for r in sub])
        diffs = [a["i_max_mean"] - b["i_max_mean"] for a, b in zip(sorted(sw, key=lambda r: r["seed"]),
                                                                 sorted(na, key=lambda r: r["seed"]))]
        entry["switching - Nash I_MAX (paired)"] = ci95(diffs)
        out.append(entry)
    return out
