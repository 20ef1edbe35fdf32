"""The large-team study (docs/large_teams.md): how the best-response rules compare with the
exhaustive ones where both exist, and how the baselines scale with N where only the search does.

- `agreement`: on game states of switching-controlled episodes (N <= 8), the share of states
  where the search returns a verified pure equilibrium when the exhaustive rule finds one, and
  where both pick the same profile (Nash, switching, team optimum).
- `method_pairs`: whole episodes run with each method on the same seeds, paired differences of
  the episode metrics.
- `scaling`: episodes at N = 3 … 64 on the random scenario for each policy, summarised per N.
- `factors`: why the paper's formation breaks from N = 6: Nash on the same seeded episodes
  with one factor of the paper's configuration changed at a time (`factor_changes`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

import gt_tracking_env
from baselines import equilibria
from baselines.policies import SwitchingPolicy
from gt_tracking_env import EnvConfig, Params, model

from .episodes import EpisodeSpec, run_batched, run_many
from .execution import Runner
from .metrics import value
from .reproduction import ci95

#: The metrics of the scaling table, in order.
SCALING_METRICS = ("i_max_mean", "formation_error_mean", "collisions_total", "lost_steps", "decision_time_ms")
#: The metrics of the factors table, in order.
FACTOR_METRICS = ("formation_error_mean", "lost_steps", "collisions_total", "i_max_mean")


def states_along(n: int, scenario: str, seeds: Sequence[int], steps: int, init_noise: float = 0.05) -> list:
    """Game states along episodes controlled by the exhaustive switching rule."""
    out = []
    for seed in seeds:
        env = gt_tracking_env.parallel_env(n_robots=n, scenario=scenario, max_cycles=steps, init_noise=init_noise)
        obs, _ = env.reset(seed=int(seed))
        policy = SwitchingPolicy(method="exhaustive")
        while env.agents:
            out.append(env.unwrapped.game_state())
            obs, *_ = env.step(policy.act(obs, env))
    return out


def agreement(n: int, scenario: str, seeds: Sequence[int], steps: int) -> dict[str, Any]:
    """Search against exhaustive rule on every state of the episodes (see module docstring)."""
    threshold = Params().Ith
    counts = dict.fromkeys(("states", "exhaustive_pure", "search_verified_where_pure", "same_nash",
                            "same_switching", "same_team_optimum"), 0)
    team_gap = []
    previous = None
    for s in states_along(n, scenario, seeds, steps):
        c = model.cost_tensor(s)
        exact, found = equilibria.nash_details(c), equilibria.nash_search_details(s, previous)
        previous = found.profile  # as the policies do: the last decision is a start
        counts["states"] += 1
        counts["exhaustive_pure"] += exact.pure
        counts["search_verified_where_pure"] += exact.pure and found.pure
        counts["same_nash"] += exact.profile == found.profile
        counts["same_switching"] += (equilibria.switching_details(c, threshold).profile
                                     == equilibria.switching_search_details(s, threshold, previous=previous).profile)
        team, local = equilibria.team_optimum_details(c), equilibria.team_optimum_search_details(s)
        counts["same_team_optimum"] += team.profile == local.profile
        team_gap.append(local.costs.sum() - team.costs.sum())
    shares = {f"{k}_share": v / max(1, counts["exhaustive_pure" if k.endswith("where_pure") else "states"])
              for k, v in counts.items() if k.startswith(("search", "same"))}
    return {"n_robots": n, "scenario": scenario, **counts, **shares,
            "team_total_excess_mean": float(np.mean(team_gap)), "team_total_excess_max": float(np.max(team_gap))}


def method_pairs(n: int, scenario: str, policies: Sequence[str], seeds: Sequence[int], max_cycles: int,
                 init_noise: float = 0.05, runner: Runner = Runner(workers=2)) -> list[dict[str, Any]]:
    """Each policy run with method=exhaustive and method=best_response on the same seeds:
    per policy, the paired difference (search − exhaustive) of I_MAX and formation error,
    mean with its 95 % half-width, and the share of identical episodes."""
    env = EnvConfig(scenario=scenario, n_robots=n, max_cycles=max_cycles)
    specs = [EpisodeSpec(f"{name}(method={m})", f"seed-{k}", int(k), init_noise, env)
             for name in policies for m in ("exhaustive", "best_response") for k in seeds]
    rows = [r.metrics for r in run_many(specs, runner)]
    by = {(r["policy"], r["seed"]): r for r in rows}
    out = []
    for name in policies:
        pairs = [(by[(f"{name}(method=exhaustive)", k)], by[(f"{name}(method=best_response)", k)]) for k in seeds]
        row: dict[str, Any] = {"n_robots": n, "policy": name, "episodes": len(pairs)}
        for key in ("i_max_mean", "formation_error_mean", "collisions_total"):
            diff = [float(value(b, key)) - float(value(a, key)) for a, b in pairs]
            row[f"{key}_exhaustive"] = float(np.mean([float(value(a, key)) for a, _ in pairs]))
            row[f"{key}_diff"], row[f"{key}_diff_ci95"] = ci95(diff)
        row["identical_episodes"] = sum(a["i_max_mean"] == b["i_max_mean"] for a, b in pairs)
        out.append(row)
    return out


def factor_changes(n: int) -> dict[str, dict[str, Any]]:
    """The factors study's rows at N: a label and the change to the paper's random-scenario
    config (`EnvConfig` keys; `params` as Table 1 overrides), one factor at a time; the rules
    of the large-team task (`gt_tracking_env.tasks`) each alone, then together."""
    from gt_tracking_env import tasks

    p, r = Params(), model.FORMATION_RADIUS
    return {
        "paper": {},
        "formation radius 1.0 m": {"formation": 1.0},
        "target speed vg x 0.75": {"params": {"vg": 0.75 * p.vg}},
        "no obstacles": {"n_obstacles": 0},
        "substeps 20": {"substeps": 20},
        "K1 x 2": {"params": {"K1": 2 * p.K1}},
        "K2 x (2/3)/(1 - 1/N)": {"params": {"K2": p.K2 * (2 / 3) / (1 - 1 / n)}} if n > 1 else {},
        "K3 x N/3": {"params": {"K3": p.K3 * n / 3}},
        "K4 + K1/r^2": {"params": {"K4": p.K4 + p.K1 / r**2}},
        "kp x 2": {"params": {"kp": p.kp * tasks.KP_FACTOR}},
        "large_team (all rules)": {"task": "large_team"},
    }


def factors(sizes: Sequence[int], seeds: Sequence[int], max_cycles: int, policy: str = "nash",
            init_noise: float = 0.05, runner: Runner = Runner(workers=2)) -> list[dict[str, Any]]:
    """Per N and factor of `factor_changes`: mean and 95 % half-width of `FACTOR_METRICS` over
    `policy`'s episodes on the random scenario, the same seeds in every row (batched)."""
    cases = []
    for n in sizes:
        for label, change in factor_changes(n).items():
            change = dict(change)
            params = Params(**change.pop("params", {}))
            cases.append((n, label, EnvConfig(scenario="random", n_robots=n, max_cycles=max_cycles, params=params,
                                              **change)))
    envs = list(dict.fromkeys(env for _, _, env in cases))  # a factor that changes nothing at N runs once
    specs = [EpisodeSpec(policy, f"seed-{k}", int(k), init_noise, env) for env in envs for k in seeds]
    by_env: dict[EnvConfig, list[dict[str, Any]]] = {}
    for spec, result in zip(specs, run_batched(specs, runner=runner)):
        by_env.setdefault(spec.env, []).append(result.metrics)
    rows = []
    for n, label, env in cases:
        row: dict[str, Any] = {"n_robots": n, "factor": label, "episodes": len(by_env[env])}
        for key in FACTOR_METRICS:
            row[key], row[f"{key}_ci95"] = ci95([float(value(r, key)) for r in by_env[env]])
        rows.append(row)
    return rows


def scaling(sizes: Sequence[int], policies: Sequence[str], seeds: Sequence[int], max_cycles: int,
            init_noise: float = 0.05, n_obstacles: int | None = None, runner: Runner = Runner(workers=2),
            extra: dict[int, Sequence[str]] | None = None, task: str = "paper",
            batched: bool = False) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Episodes on the random scenario of `task` for each N and policy (plus `extra[N]`, e.g. a
    learned policy made for that N), the same seeds everywhere; with `batched`, on the batched
    engine (same rows, decision times aside). Returns (episode rows, summary rows: mean and
    95 % half-width of `SCALING_METRICS` per N and policy)."""
    specs = []
    for n in sizes:
        env = EnvConfig(scenario="random", n_robots=n, max_cycles=max_cycles, n_obstacles=n_obstacles, task=task)
        for name in [*policies, *(extra or {}).get(n, ())]:
            specs += [EpisodeSpec(name, f"seed-{k}", int(k), init_noise, env) for k in seeds]
    results = (run_batched if batched else run_many)(specs, runner=runner)
    rows = [{"n_robots": spec.env.n_robots, **r.metrics} for spec, r in zip(specs, results)]
    return rows, summarise_scaling(rows)


def summarise_scaling(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per N and policy: mean and 95 % half-width of `SCALING_METRICS` over the episodes, and
    the median decision time (an episode's mean includes the first call's loading of the
    compiled code in a fresh worker, which the median over episodes leaves out)."""
    summary = []
    for n in dict.fromkeys(r["n_robots"] for r in rows):
        for name in dict.fromkeys(r["policy"] for r in rows if r["n_robots"] == n):
            sub = [r for r in rows if r["n_robots"] == n and r["policy"] == name]
            row: dict[str, Any] = {"n_robots": n, "policy": name, "episodes": len(sub)}
            for key in SCALING_METRICS:
                row[key], row[f"{key}_ci95"] = ci95([float(value(r, key)) for r in sub])
            row["decision_time_ms_median"] = float(np.median([float(r["decision_time_ms"]) for r in sub]))
            summary.append(row)
    return summary


def scaling_figure(summary: list[dict[str, Any]], path: Any) -> Any:
    """I_MAX, formation error, contacts and decision time against N, one line per policy."""
    import matplotlib.pyplot as plt

    from .figures import save_figure  # matplotlib only when a figure is drawn

    panels = (("i_max_mean", "I_MAX mean"), ("formation_error_mean", "formation error [m]"),
              ("collisions_total", "contacts per episode"), ("decision_time_ms", "decision time [ms], median"))
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
    for ax, (key, label) in zip(axes, panels):
        for name in dict.fromkeys(r["policy"] for r in summary):
            if key == "decision_time_ms":  # the median over episodes (see summarise_scaling)
                pts = sorted((r["n_robots"], r["decision_time_ms_median"], 0.0) for r in summary if r["policy"] == name)
            else:
                pts = sorted((r["n_robots"], r[key], r[f"{key}_ci95"]) for r in summary if r["policy"] == name)
            n, y, e = zip(*pts)
            ax.errorbar(n, y, yerr=e, marker="o" if len(n) > 1 else "*", ms=4 if len(n) > 1 else 9, capsize=2,
                        label=name.split(":")[0] if ":" not in name else "ppo (N=3 model)")
        ax.set_xscale("log", base=2)
        sizes = sorted({r["n_robots"] for r in summary})
        ax.set_xticks(sizes, [str(k) for k in sizes])
        if key == "decision_time_ms":
            ax.set_yscale("log")
        ax.set_xlabel("robots N")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return save_figure(fig, path)
