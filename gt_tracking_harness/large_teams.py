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
- `breakup`: one episode followed robot by robot, on the paper task and the large-team task
  (`breakup_trace`, `breakup_summary`, `breakup_figure`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

import gt_tracking_env
from baselines import equilibria
from baselines.policies import SwitchingPolicy, make_policy
from gt_tracking_env import EnvConfig, Params, model
from gt_tracking_env.config import SLOT_CLEARANCE

from . import metrics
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
    of the large-team task (`gt_tracking_env.tasks`) each alone (K4's also without its doubling),
    then together."""
    from gt_tracking_env import tasks

    p, r = Params(), model.FORMATION_RADIUS
    return {
        "paper": {},
        # rings from 1.0 m spaced as the default's rings, so that the start jitter keeps robots apart at N = 32
        "formation radius 1.0 m": {"formation": model.default_formation(n, 2 * p.Dr + SLOT_CLEARANCE + model.RING_MARGIN,
                                                                        radius=1.0).tolist()},
        "target speed vg x 0.75": {"params": {"vg": 0.75 * p.vg}},
        "no obstacles": {"n_obstacles": 0},
        "substeps 20": {"substeps": 20},
        "K1 x 2": {"params": {"K1": 2 * p.K1}},
        "K2 x (2/3)/(1 - 1/N)": {"params": {"K2": p.K2 * (2 / 3) / (1 - 1 / n)}} if n > 1 else {},
        "K3 x N/3": {"params": {"K3": p.K3 * n / 3}},
        "K4 + K1/r^2": {"params": {"K4": p.K4 + p.K1 / r**2}},
        f"K4 x {tasks.K4_FACTOR:g} + K1/r^2": {"params": {"K4": tasks.K4_FACTOR * p.K4 + p.K1 / r**2}},
        "Iref3 0.2 m (was 0.04)": {"params": {"Iref3": (0.0,) + (0.2,) * (n - 1)}} if n > 1 else {},
        f"kp x {tasks.KP_FACTOR:g}": {"params": {"kp": p.kp * tasks.KP_FACTOR}},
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
            batched: bool = False, observe_robots: int | None = None) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Episodes on the random scenario of `task` for each N and policy (plus `extra[N]`, e.g. a
    learned policy made for that N), the same seeds everywhere; with `batched`, on the batched
    engine (same rows, decision times aside); `observe_robots`: the observations' k nearest
    robots (for learned policies; the controllers read the game state). Returns (episode rows,
    summary rows: mean and 95 % half-width of `SCALING_METRICS` per N and policy)."""
    specs = []
    for n in sizes:
        env = EnvConfig(scenario="random", n_robots=n, max_cycles=max_cycles, n_obstacles=n_obstacles, task=task,
                        observe_robots=observe_robots)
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


#: The cost terms, in the order of `model.cost_terms`' last axis.
TERMS = ("I1", "I2", "I3", "I4")


def deciding_terms(state: Any, profile: Sequence[int]) -> np.ndarray:
    """Per robot, the cost term that decides its action at `profile`, (N,) indexes into
    `TERMS`: the term whose weighted value differs most across the robot's three actions with
    the others held at `profile` (the one that turns it)."""
    game = model.predicted_game(state)
    n, d = state.n_robots, np.asarray(profile)
    out = np.empty(n, dtype=int)
    for i in range(n):
        configs = np.repeat(game.predicted[np.arange(n), d][None], 3, axis=0)
        configs[:, i] = game.predicted[i]
        terms = model.cost_terms(configs, game.predicted_target, game.obstacles, game.slots, game.iref3,
                                 game.gaps)[:, i] * game.weights[i]
        out[i] = int(np.argmax(terms.max(axis=0) - terms.min(axis=0)))
    return out


def breakup_trace(n: int, seed: int, max_cycles: int, policy: str = "nash", task: str = "paper",
                  init_noise: float = 0.05) -> dict[str, np.ndarray]:
    """One random-scenario episode, per step: each robot's distance to the target and to its
    slot, the speed Eq. 9 commands it, the term deciding its action (`deciding_terms`), and
    where the team centre lies in the target's frame (x along its heading: < 0 behind it)."""
    env = gt_tracking_env.parallel_env(n_robots=n, scenario="random", max_cycles=max_cycles, init_noise=init_noise,
                                       task=task)
    obs, _ = env.reset(seed=seed)
    controller = make_policy(policy)
    controller.reset(seed=seed)
    rows: dict[str, list] = {k: [] for k in ("distance", "slot_error", "speed", "deciding_term", "centre")}
    while env.agents:
        state = env.unwrapped.game_state()
        actions = controller.act(obs, env)
        e = state.estimates
        heading = model.slot_heading(e.predicted_target, state.target, state.target_heading)
        c, s = np.cos(heading), np.sin(heading)
        offset = state.positions.mean(axis=0) - state.target
        rows["distance"].append(np.linalg.norm(state.positions - state.target, axis=1))
        rows["slot_error"].append(np.linalg.norm(state.positions - model.realised_slots(state), axis=1))
        rows["speed"].append(e.speed)
        rows["deciding_term"].append(deciding_terms(state, [actions[a] for a in env.possible_agents]))
        rows["centre"].append([c * offset[0] + s * offset[1], -s * offset[0] + c * offset[1]])
        obs, *_ = env.step(actions)
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["lost_distance"] = metrics.lost_distances(env.unwrapped.config.formation_offsets)
    out["dt"] = np.asarray(env.unwrapped.params.dt)
    out["vg"] = np.asarray(env.unwrapped.params.vg)
    env.close()
    return out


def breakup_summary(trace: dict[str, np.ndarray], window: int = 300) -> dict[str, Any]:
    """The first robot to lose the target (step, its slot's index), the team centre's lag then,
    and the share of each deciding term over the robots and the `window` steps before."""
    lost = trace["distance"] > trace["lost_distance"]
    steps = np.flatnonzero(lost.any(axis=1))
    first = int(steps[0]) if len(steps) else len(lost)
    robot = int(np.argmax(lost[first])) if len(steps) else None
    before = trace["deciding_term"][max(0, first - window):first]
    return {"first_lost_step": first if len(steps) else None, "first_lost_robot": robot,
            "lost_steps": int(lost.any(axis=1).sum()), "steps": len(lost),
            "centre_lag_at_first_lost_m": float(-trace["centre"][min(first, len(lost) - 1), 0]),
            **{f"deciding_{t}_share": float(np.mean(before == k)) if before.size else 0.0 for k, t in enumerate(TERMS)}}


def breakup_figure(traces: dict[str, dict[str, np.ndarray]], path: Any) -> Any:
    """Per labelled trace (e.g. the paper task and the large-team task on one episode): every
    robot's distance to the target, the team centre's lag behind the target, and the share of
    robots each term decides, against time."""
    import matplotlib.pyplot as plt

    from .figures import save_figure

    fig, axes = plt.subplots(len(traces), 3, figsize=(15, 3.6 * len(traces)), squeeze=False, constrained_layout=True)
    for row, (label, t) in zip(axes, traces.items()):
        time_s = np.arange(len(t["distance"])) * float(t["dt"])
        row[0].plot(time_s, t["distance"], lw=0.6)
        row[0].plot(time_s, np.full_like(time_s, float(np.min(t["lost_distance"]))), "k--", lw=1, label="target lost")
        row[0].set_ylabel("distance to target [m]")
        row[0].legend(fontsize=8, loc="upper left")
        row[1].plot(time_s, -t["centre"][:, 0], label="lag behind the target")
        row[1].plot(time_s, t["centre"][:, 1], label="to the side", alpha=0.7)
        row[1].set_ylabel("team centre [m]")
        row[1].legend(fontsize=8, loc="upper left")
        window = min(50, len(time_s))  # a moving mean over 5 s
        for k, name in enumerate(TERMS):
            share = np.convolve((t["deciding_term"] == k).mean(axis=1), np.ones(window) / window, mode="same")
            row[2].plot(time_s, share, label=name)
        row[2].set_ylabel("robots decided by the term")
        row[2].legend(fontsize=8, ncol=4, loc="upper left")
        row[0].set_title(f"{label}: every robot", fontsize=10)
        row[1].set_title(f"{label}: team centre in the target's frame", fontsize=10)
        row[2].set_title(f"{label}: term deciding each robot's turn", fontsize=10)
        for ax in row:
            ax.set_xlabel("time [s]")
            ax.grid(alpha=0.3)
    return save_figure(fig, path)


def factor_pivot(rows: Sequence[dict[str, Any]]) -> str:
    """The factors study as one Markdown table: a row per factor, a column per N, each cell
    "formation error [m] / target-lost steps / contacts" (episode means)."""
    sizes = list(dict.fromkeys(r["n_robots"] for r in rows))
    cell = {(r["factor"], r["n_robots"]): r for r in rows}
    lines = ["| factor | " + " | ".join(f"N = {n}" for n in sizes) + " |", "|---|" + "---|" * len(sizes)]
    for factor in dict.fromkeys(r["factor"] for r in rows):
        cells = []
        for n in sizes:
            r = cell.get((factor, n))
            cells.append("–" if r is None else f"{r['formation_error_mean']:.2f} / {r['lost_steps']:.0f} / "
                                                f"{r['collisions_total']:.1f}")
        lines.append(f"| {factor} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
