"""The headroom study (docs/headroom.md): how far above the one-step equilibria a far-sighted
controller gets, with the rollout planner (`baselines.rollout`) over the switching controller.

- `sweep`: the canonical paper episode for the base controller and the planner at horizons H,
  for objectives with and without the formation term; I_MAX, formation error, contacts,
  target-lost steps and decision time per row (traces kept, for `mechanism`).
- `mechanism`: why lookahead on the summed I_MAX alone loses: each robot's distance to the
  target along the canonical episode (base against planner), and the radius that minimises one
  robot's cohesion and collision terms (K2·r + K1/r, Eqs. 15-16).
- `evaluate`: the evaluation script's 11 paper episodes (canonical + seeds 0-9 jittered) for
  the base and chosen planners: mean and 95 % interval per metric, and the wall time.
- `spikes`: where a policy (e.g. the learned actor) loses to a reference (switching), step by
  step on those 11 episodes: the share of steps whose I_MAX exceeds the reference's at the same
  step by more than `SPIKE_EXCESS`, where they happen (at an obstacle, after a route turn,
  per span), which cost term makes the difference, and a figure of the largest one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from gt_tracking_env import EnvConfig

from .episodes import CANONICAL, EpisodeSpec, run_many
from .execution import Runner
from .metrics import value
from .reproduction import ci95

#: Spans of the canonical episode (steps of dt = 0.1 s): the whole, before the first obstacle,
#: between it and the route's second turn (110-380 s), after.
SPANS = {"whole": slice(None), "0-110 s": slice(0, 1100), "110-380 s": slice(1100, 3800), "380 s-end": slice(3800, None)}
#: The metrics of the study's tables, in order.
METRICS = ("i_max_mean", "i_max_p95", "formation_error_mean", "collisions_total", "lost_steps", "decision_time_ms")


def planner(horizon: int, formation_weight: float = 0.0, candidates: str = "deviations", base: str = "switching") -> str:
    """The policy name of a planner (as `make_policy` and the evaluation script take it)."""
    if horizon == 0:
        return base
    return (f"rollout(horizon={horizon},candidates={candidates},formation_weight={formation_weight:g}"
            + (f",base={base})" if base != "switching" else ")"))


def sweep(horizons: Sequence[int], weights: Sequence[float], runner: Runner, max_cycles: int = 6000,
          candidates: str = "deviations") -> tuple[list[dict[str, Any]], dict[str, dict[str, np.ndarray]]]:
    """Rows (one per policy: the base, then each weight × horizon) and traces of the canonical
    episode."""
    env = EnvConfig(max_cycles=max_cycles)
    names = ["switching"] + [planner(h, w, candidates) for w in weights for h in horizons if h > 0]
    specs = [EpisodeSpec(name, CANONICAL, 0, 0.0, env, record=True) for name in names]
    results = run_many(specs, runner)
    rows, traces = [], {}
    for spec, result, name in zip(specs, results, names):
        row = {"policy": name, **{m: value(result.metrics, m) for m in METRICS}}
        settings = _settings(name)
        row["horizon"], row["formation_weight"] = settings.get("horizon", 0), settings.get("formation_weight", 0.0)
        rows.append(row)
        traces[name] = result.traces
    return rows, traces


def _settings(name: str) -> dict[str, Any]:
    from baselines.policies import parse_settings

    return parse_settings(name)[1]


def evaluate(policies: Sequence[str], runner: Runner, seeds: Sequence[int] = tuple(range(10)),
             init_noise: float = 0.05, env: EnvConfig | None = None,
             canonical: bool = True) -> tuple[list[dict[str, Any]], float]:
    """Per-policy mean ± 95 % interval over the canonical episode (seed 0, no jitter; unless not
    `canonical`) and the seeded ones (the evaluation script's episodes) of `env` (default: the
    paper scenario), and the wall time of all episodes [s]."""
    env = EnvConfig() if env is None else env
    spans = env.scenario == "paper"  # SPANS are the paper route's times
    specs = []
    for name in policies:
        if canonical:
            specs.append(EpisodeSpec(name, CANONICAL, 0, 0.0, env, record=spans))
        specs += [EpisodeSpec(name, f"seed-{k}", int(k), init_noise, env, record=spans) for k in seeds]
    start = time.perf_counter()
    results = run_many(specs, runner)
    wall = time.perf_counter() - start
    rows = []
    for name in policies:
        mine = [r for s, r in zip(specs, results) if s.policy == name]
        row: dict[str, Any] = {"policy": name, "episodes": len(mine)}
        for m in METRICS:
            mean, half = ci95([float(value(x.metrics, m)) for x in mine])
            row[m], row[f"{m}_ci95"] = mean, half
        if spans:
            row["terms_by_span"] = span_terms([r.traces for r in mine], env.params)
        row["episode_wall_s"] = wall  # the whole evaluation, every policy, on `runner`
        rows.append(row)
    return rows, wall


def span_terms(traces: Sequence[dict[str, np.ndarray]], params: Any) -> dict[str, dict[str, float]]:
    """Per span of the paper route (`SPANS`), the team maximum's cost terms (`max_robot_terms`)
    over every episode's steps in it, and the mean I_MAX there: where a policy's cost comes from."""
    out: dict[str, dict[str, float]] = {}
    for span, window in SPANS.items():
        parts = [(len(range(len(t["i_max"]))[window]), t) for t in traces]
        parts = [(n, t) for n, t in parts if n]
        if not parts:
            continue
        weight = np.array([n for n, _ in parts], dtype=float)
        terms = [max_robot_terms(t, params, window) for _, t in parts]
        out[span] = {k: float(np.average([x[k] for x in terms], weights=weight)) for k in terms[0]}
        out[span]["i_max_mean"] = float(np.average([t["i_max"][window].mean() for _, t in parts], weights=weight))
    return out


def best_radius(params: Any) -> float:
    """The distance r from the target that minimises one robot's collision and cohesion terms
    when the target is its nearest body and the team centre sits on the target: K1/r + K2·r
    (Eqs. 15-16) is least at r = sqrt(K1/K2)."""
    k1, k2 = float(np.mean(params.K1)), float(np.mean(params.K2))
    return math.sqrt(k1 / k2)


def distances_to_target(trace: dict[str, np.ndarray]) -> np.ndarray:
    """Each robot's distance to the target at every step, (T, N) [m]."""
    return np.linalg.norm(trace["positions"] - trace["target"][:, None, :], axis=2)


def mechanism_figure(traces: dict[str, dict[str, np.ndarray]], names: Sequence[str], labels: Sequence[str],
                     radius: float, slot_radius: float, dt: float, path: Any) -> Any:
    """Each robot's distance to the target and I_MAX along the canonical episode (running means
    over 200 steps), one column per policy."""
    import matplotlib.pyplot as plt

    from .figures import save_figure

    fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 6), sharex=True, sharey="row", squeeze=False)
    for col, (name, label) in enumerate(zip(names, labels)):
        d = distances_to_target(traces[name])
        window = max(1, min(200, len(d) // 4))
        kernel = np.ones(window) / window
        t = np.arange(len(d)) * dt
        ax = axes[0, col]
        for i in range(d.shape[1]):
            ax.plot(t[window - 1:], np.convolve(d[:, i], kernel, mode="valid"), label=f"robot {i}")
        ax.axhline(slot_radius, color="k", lw=0.8, ls="--", label="slot radius")
        ax.axhline(radius, color="r", lw=0.8, ls=":", label=r"$\sqrt{K_1/K_2}$")
        ax.set_title(label)
        i_max = traces[name]["i_max"]
        axes[1, col].plot(t[window - 1:], np.convolve(i_max, kernel, mode="valid"), color="k")
        axes[1, col].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("distance to target [m]\n(running mean)")
    axes[1, 0].set_ylabel("I_MAX (running mean)")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    return save_figure(fig, path)


def curve_figure(rows: Sequence[dict[str, Any]], base: float, path: Any) -> Any:
    """I_MAX of the canonical episode against H, one line per formation weight, the base as a
    horizontal line."""
    import matplotlib.pyplot as plt

    from .figures import save_figure

    fig, ax = plt.subplots(figsize=(6, 4))
    for w in sorted({r["formation_weight"] for r in rows if r["horizon"] > 0}):
        mine = sorted((r["horizon"], r["i_max_mean"]) for r in rows if r["horizon"] > 0 and r["formation_weight"] == w)
        ax.plot([h for h, _ in mine], [v for _, v in mine], marker="o", label=f"rollout, w_f = {w:g}")
    ax.axhline(base, color="k", ls="--", label="switching (H = 0)")
    ax.set_xscale("log")
    ax.set_xlabel("horizon H [control periods]")
    ax.set_ylabel("mean I_MAX, canonical episode")
    ax.legend()
    return save_figure(fig, path)


def max_robot_terms(trace: dict[str, np.ndarray], params: Any, window: Any = slice(None)) -> dict[str, float]:
    """The weighted cost terms K1·I1 … K4·I4 (Eqs. 15-18, realised) of the robot with the
    largest cost, averaged over the steps of `window` (a slice or step indices), and that
    robot's mean distance to the target [m]: which term the team's maximum cost is made of."""
    from gt_tracking_env import model

    pos, tgt, slots = (trace[k].astype(float) for k in ("positions", "target", "slots"))
    n = pos.shape[1]
    steps = np.arange(len(pos))[window]
    if not len(steps):
        raise ValueError(f"the window {window!r} holds none of the trace's {len(pos)} steps")
    weights, iref3, gaps = params.weights(n), params.iref3(n), model.i1_gaps(params)
    sums, dist, count = np.zeros(4), 0.0, 0
    for t in steps:
        terms = model.cost_elements(pos[t], tgt[t], trace["obstacles"], slots[t], iref3, gaps) * weights
        top = int(np.argmax(terms.sum(axis=1)))
        sums += terms[top]
        dist += float(np.linalg.norm(pos[t, top] - tgt[t]))
        count += 1
    out = {f"K{k + 1}I{k + 1}": float(sums[k] / count) for k in range(4)}
    out["max_robot_distance"] = dist / count
    return out


#: A spike: a step at which a policy's I_MAX exceeds the reference's at the same step of the
#: same episode by more than this share. The target's route and speed do not depend on the
#: robots, so step t is the same moment of the route in both runs.
SPIKE_EXCESS = 0.2
#: Steps after the target passes a corner of its route that count as "after a turn" (30 s).
AFTER_TURN_STEPS = 300
#: A step is "at an obstacle" when some robot is within this gap of an obstacle's surface [m].
NEAR_OBSTACLE_GAP = 0.5


def spike_mask(i_max: np.ndarray, reference: np.ndarray, excess: float = SPIKE_EXCESS) -> np.ndarray:
    """Per step of the shorter run: the policy's I_MAX above (1 + excess) × the reference's."""
    n = min(len(i_max), len(reference))
    return np.asarray(i_max[:n]) > (1.0 + excess) * np.asarray(reference[:n])


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of True in `mask` as (start, stop) step ranges."""
    edges = np.diff(np.concatenate(([0], np.asarray(mask, dtype=np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def step_context(trace: dict[str, np.ndarray], params: Any) -> dict[str, np.ndarray]:
    """Per step of a recorded episode: whether a robot is within `NEAR_OBSTACLE_GAP` of an
    obstacle's surface, whether the target passed one of its route's corners within the last
    `AFTER_TURN_STEPS` steps, and how many steps ago it passed the last one (inf before the
    first)."""
    pos, tgt = trace["positions"].astype(float), trace["target"].astype(float)
    obstacles, route = np.asarray(trace["obstacles"], dtype=float), np.asarray(trace["route"], dtype=float)
    near = np.zeros(len(pos), dtype=bool)
    if len(obstacles):
        gap = np.linalg.norm(pos[:, :, None, :] - obstacles[None, None], axis=-1) - params.Dr - params.obstacle_radius
        near = gap.min(axis=(1, 2)) < NEAR_OBSTACLE_GAP
    since = np.full(len(pos), np.inf)  # steps since the target passed a corner
    for corner in route[1:-1]:
        passed = int(np.argmin(np.linalg.norm(tgt - corner, axis=1)))
        since[passed:] = np.minimum(since[passed:], np.arange(len(pos) - passed))
    return {"at_obstacle": near, "after_turn": since < AFTER_TURN_STEPS, "steps_since_turn": since}


def spikes(policy: str, reference: str, runner: Runner, seeds: Sequence[int] = tuple(range(10)),
           init_noise: float = 0.05, env: EnvConfig | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """`policy` against `reference` on the canonical episode and the seeded ones of `env`
    (default: the paper scenario), step by step: per episode the share of spike steps
    (`spike_mask`) and of the reverse (the reference's I_MAX above (1 + excess) × the policy's),
    the spikes' runs (start, length, time since the last route corner); over all episodes where
    the spikes fall (at an obstacle, after a turn;
    against the share of all steps there), the cost terms of each run's highest-cost robot at the
    spike steps, and the canonical episode's share per span. Returns the summary and the traces
    of the episode holding the largest spike run (by summed excess), for `spike_figure`."""
    env = EnvConfig() if env is None else env
    params = env.params
    episodes = [(CANONICAL, 0, 0.0)] + [(f"seed-{k}", int(k), init_noise) for k in seeds]
    specs = [EpisodeSpec(name, ep, seed, noise, env, record=True) for name in (policy, reference)
             for ep, seed, noise in episodes]
    results = run_many(specs, runner)
    mine, theirs = results[:len(episodes)], results[len(episodes):]
    rows, spike_steps, all_steps, largest = [], {"at_obstacle": 0, "after_turn": 0}, {"at_obstacle": 0, "after_turn": 0}, None
    terms, spike_runs, masks, reverse_steps = [], [], [], 0
    for (episode, _, _), a, b in zip(episodes, mine, theirs):
        ia, ib = a.traces["i_max"], b.traces["i_max"]
        mask = spike_mask(ia, ib)
        reverse = spike_mask(ib, ia)
        masks.append(mask)
        reverse_steps += int(reverse.sum())
        n = len(mask)
        runs = runs_of(mask)
        ratio = ia[:n] / ib[:n] - 1.0
        context = step_context(a.traces, params)
        for key in spike_steps:
            spike_steps[key] += int(np.sum(context[key][:n] & mask))
            all_steps[key] += int(np.sum(context[key][:n]))
        rows.append({"episode": episode, "steps": n, "spike_share": float(mask.mean()),
                     "reverse_share": float(reverse.mean()), "spike_runs": len(runs),
                     "longest_run_s": max((stop - start for start, stop in runs), default=0) * params.dt,
                     "excess_in_spikes_mean": float(ratio[mask].mean()) if mask.any() else 0.0,
                     "i_max_mean": float(ia[:n].mean()), "reference_i_max_mean": float(ib[:n].mean())})
        if mask.any():
            idx = np.flatnonzero(mask)
            terms.append((len(idx), max_robot_terms(a.traces, params, idx), max_robot_terms(b.traces, params, idx)))
        for start, stop in runs:
            size = float(ratio[start:stop].sum())
            since = float(context["steps_since_turn"][start])
            spike_runs.append({"episode": episode, "start_s": start * params.dt, "duration_s": (stop - start) * params.dt,
                               "since_turn_s": since * params.dt if np.isfinite(since) else None,
                               "excess_max": float(ratio[start:stop].max())})
            if largest is None or size > largest[0]:
                largest = (size, episode, start, stop, a.traces, b.traces)
    total = sum(len(m) for m in masks)
    spikes_total = int(sum(m.sum() for m in masks))
    summary: dict[str, Any] = {
        "policy": policy, "reference": reference, "excess": SPIKE_EXCESS, "episodes": rows, "runs": spike_runs,
        "spike_share": spikes_total / total,
        "reverse_share": reverse_steps / total,
        "where": {key: {"spike_steps_share": spike_steps[key] / spikes_total if spikes_total else 0.0,
                        "all_steps_share": all_steps[key] / total} for key in spike_steps},
    }
    if terms:
        weight = np.array([c for c, _, _ in terms], dtype=float)
        summary["terms_at_spikes"] = {
            side: {k: float(np.average([t[j][k] for t in terms], weights=weight)) for k in terms[0][1]}
            for j, side in ((1, "policy"), (2, "reference"))}
    canonical = masks[0]  # episode 0 is the canonical one
    summary["canonical_spans"] = {span: float(canonical[window].mean()) for span, window in SPANS.items()
                                  if len(canonical[window])}
    figure: dict[str, Any] = {}
    if largest is not None:
        _, episode, start, stop, ta, tb = largest
        summary["largest_run"] = {"episode": episode, "start_s": start * params.dt, "stop_s": stop * params.dt}
        figure = {"episode": episode, "start": start, "stop": stop, "policy": ta, "reference": tb}
    return summary, figure


def spike_figure(figure: dict[str, Any], labels: Sequence[str], params: Any, path: Any, margin_s: float = 60.0) -> Any:
    """The largest spike run of `spikes`: both policies' I_MAX around it (the run shaded), and
    each team where the policy's excess peaks, with the last 20 s of each robot's track."""
    import matplotlib.pyplot as plt

    from .figures import save_figure

    ta, tb, start, stop = figure["policy"], figure["reference"], figure["start"], figure["stop"]
    n = min(len(ta["i_max"]), len(tb["i_max"]))
    peak = start + int(np.argmax(ta["i_max"][start:stop] / tb["i_max"][start:stop]))
    margin = int(margin_s / params.dt)
    lo, hi = max(0, start - margin), min(n, stop + margin)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), constrained_layout=True)
    t = np.arange(lo, hi) * params.dt
    for trace, label in zip((ta, tb), labels):
        axes[0].plot(t, trace["i_max"][lo:hi], label=label)
    axes[0].axvspan(start * params.dt, stop * params.dt, color="r", alpha=0.15, label="spike run")
    axes[0].axvline(peak * params.dt, color="r", lw=0.8)
    axes[0].set_xlabel("time [s]")
    axes[0].set_ylabel("I_MAX")
    axes[0].set_title(f"{figure['episode']}: I_MAX around the largest spike run")
    axes[0].legend(fontsize=8)
    trail = slice(max(0, peak - int(20 / params.dt)), peak + 1)
    for ax, trace, label in zip(axes[1:], (ta, tb), labels):
        pos, tgt, slots = trace["positions"], trace["target"], trace["slots"]
        for i in range(pos.shape[1]):
            ax.plot(pos[trail, i, 0], pos[trail, i, 1], lw=0.8)
            ax.add_patch(plt.Circle(pos[peak, i], params.Dr, fill=False, lw=1.2))
            ax.plot(*slots[peak, i], "k+", ms=7)
        ax.plot(tgt[trail, 0], tgt[trail, 1], "k:", lw=0.8)
        ax.add_patch(plt.Circle(tgt[peak], params.Dr, color="k"))
        for o in np.asarray(trace["obstacles"]):
            ax.add_patch(plt.Circle(o, params.obstacle_radius, color="0.6"))
        ax.set_xlim(tgt[peak, 0] - 2.0, tgt[peak, 0] + 2.0)
        ax.set_ylim(tgt[peak, 1] - 2.0, tgt[peak, 1] + 2.0)
        ax.set_aspect("equal")
        ax.set_title(f"{label} at {peak * params.dt:.1f} s (I_MAX {trace['i_max'][peak]:.2f}); + slots")
    return save_figure(fig, path)
