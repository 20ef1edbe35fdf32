"""Throughput and latency measurements, each beside a peer measured in the same process.

Used by `scripts/benchmark.py`. Every figure is a median over repeated runs; comparisons
are interleaved (round-robin), so that drifts of the machine affect all sides alike.
"""

from __future__ import annotations

import functools
import gc
import json
import importlib
import os
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import gt_tracking_env
from baselines import equilibria
from baselines.policies import make_policy
from gt_tracking_env import Params
from gt_tracking_env.model import cost_tensor
from gt_tracking_env.threads import set_torch_threads

DECISION_RULES: dict[str, Callable[[np.ndarray], Any]] = {
    "nash": equilibria.nash_details,
    "stackelberg": equilibria.always_stackelberg_details,
    "switching": lambda c: equilibria.switching_details(c, Params().Ith),
    "team_optimum": equilibria.team_optimum_details,
}


@dataclass
class Budget:
    """How much to measure: steps per run, repeats, decision calls, episode length."""

    steps: int = 3000
    repeats: int = 5
    decisions: int = 300
    episode_cycles: int = 6000
    ppo_steps: int = 4096

    @classmethod
    def quick(cls) -> Budget:
        return cls(steps=100, repeats=2, decisions=10, episode_cycles=100, ppo_steps=256)


def peak_memory_mib(fn: Callable[[], Any]) -> float:
    """Peak Python-heap allocation (numpy buffers included) while `fn` runs [MiB]."""
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2**20


# --- 1. raw env.step throughput -------------------------------------------------------------


def _stepper(make_env: Callable[[], Any], steps: int, seed: int = 0) -> Callable[[], float]:
    """A closure that runs `steps` random-action steps (actions pre-sampled) and returns steps/s."""
    env = make_env()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    agents = list(env.possible_agents)
    spaces = [env.action_space(a) for a in agents]
    for s in spaces:
        s.seed(int(rng.integers(2**31)))
    actions = [{a: s.sample() for a, s in zip(agents, spaces)} for _ in range(steps)]

    def run() -> float:
        start = time.perf_counter()
        for act in actions:
            if not env.agents:
                env.reset()
            env.step({a: act[a] for a in env.agents})
        return steps / (time.perf_counter() - start)

    return run


#: Peers a section wanted but could not import, with how to install them (printed by the script).
MISSING: dict[str, str] = {}


def simple_spread() -> Any:
    """mpe2's simple_spread module under its current name (simple_spread_v4, mpe2 >= 1.2) or
    its previous one (simple_spread_v3); None, noted in `MISSING`, when mpe2 is absent."""
    for name in ("simple_spread_v4", "simple_spread_v3"):
        try:
            return importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    MISSING["mpe2 simple_spread"] = "pip install -e '.[bench]' (mpe2)"
    return None


def env_factories() -> dict[str, Callable[[], Any]]:
    """Our env in several configurations plus the peers that are installed."""
    big = 10**9
    out: dict[str, Callable[[], Any]] = {
        "ours paper N=3": lambda: gt_tracking_env.parallel_env(max_cycles=big),
    }
    for n in (3, 5, 8, 16, 64):
        out[f"ours random N={n}"] = lambda n=n: gt_tracking_env.parallel_env(scenario="random", n_robots=n, max_cycles=big)
    spread = simple_spread()
    if spread is not None:
        out["mpe2 simple_spread N=3"] = lambda: spread.parallel_env(N=3, max_cycles=big)
    try:
        from pettingzoo.butterfly import pistonball_v6

        out["pistonball"] = lambda: pistonball_v6.parallel_env(max_cycles=big)
    except ImportError:
        MISSING["pistonball"] = "pip install 'pettingzoo[butterfly]'"
    return out


def env_throughput(budget: Budget) -> list[dict[str, Any]]:
    """Raw env.step throughput [steps/s], median over interleaved repeats, and peak memory.

    Each env runs about the same wall time per repeat: `budget.steps` steps for an env as fast
    as ours, fewer for a slow one (calibrated on a 20-step warm-up)."""
    factories = env_factories()
    runners = {}
    for name, f in factories.items():
        rate = _stepper(f, 20)()
        runners[name] = _stepper(f, int(min(budget.steps, max(20, rate * budget.steps / 5000))))
    samples: dict[str, list[float]] = {name: [] for name in runners}
    for _ in range(budget.repeats):
        for name, run in runners.items():
            samples[name].append(run())
    rows = []
    ref = np.median(samples["mpe2 simple_spread N=3"]) if "mpe2 simple_spread N=3" in samples else None
    for name, values in samples.items():
        med = float(np.median(values))
        mem = peak_memory_mib(_stepper(factories[name], max(10, budget.steps // 10)))
        rows.append({
            "env": name, "steps_per_s": med, "ratio_to_mpe2": med / ref if ref else None,
            "peak_mib": mem,
        })
    return rows


# --- 2. decision latency --------------------------------------------------------------------


def _states(n: int, count: int, seed: int = 0) -> list:
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=n, init_noise=0.02)
    obs, _ = env.reset(seed=seed)
    policy = make_policy("nash")
    states = []
    for _ in range(count):
        for _ in range(5):
            obs, *_ = env.step(policy.act(obs, env))
        states.append(env.game_state())
    return states


def _pygambit_solver() -> Callable[[np.ndarray], float] | None:
    """A function timing pygambit's pure-equilibrium enumeration on a cost tensor [s] (the
    game is built outside the timed part), or None if pygambit is not installed."""
    try:
        import pygambit as gbt
    except ImportError:
        MISSING["pygambit"] = "pip install -e '.[bench]' (pygambit builds from source, about 5 min)"
        return None

    def seconds(costs: np.ndarray) -> float:
        game = gbt.Game.from_arrays(*[-costs[i] for i in range(costs.shape[0])])  # gambit maximises
        start = time.perf_counter()
        gbt.nash.enumpure_solve(game)
        return time.perf_counter() - start

    return seconds


def _time_decisions(states: list, calls: int, gambit: Callable[[np.ndarray], float] | None,
                    times: dict[str, list[float]]) -> None:
    """Rounds over the states, ours then pygambit's: interleaved block by block, since the
    first call after a switch between the two pays for the other's memory traffic."""
    for start in range(0, calls, len(states)):
        block = [states[k % len(states)] for k in range(start, min(calls, start + len(states)))]
        for s in block:
            for name, rule in DECISION_RULES.items():
                t0 = time.perf_counter()
                rule(cost_tensor(s))
                times[name].append(time.perf_counter() - t0)
        if gambit is not None:
            times["pygambit"].extend(gambit(cost_tensor(s)) for s in block)


def decision_latency(budget: Budget, sizes: tuple[int, ...] = (2, 3, 4, 5, 6, 7, 8)) -> list[dict[str, Any]]:
    """Latency from `game_state()` to a joint action (cost tensor included) [µs], and
    pygambit's enumeration of the same games, interleaved call by call."""
    gambit = _pygambit_solver()
    rows = []
    for n in sizes:
        calls = max(3, budget.decisions if n <= 6 else budget.decisions // 10)
        states = _states(n, min(calls, 20))
        times: dict[str, list[float]] = {k: [] for k in [*DECISION_RULES, "pygambit"]}
        gc.collect()
        gc.disable()  # as timeit does: the garbage pygambit leaves must not be collected in our timings
        try:
            _time_decisions(states, calls, gambit, times)
        finally:
            gc.enable()
        row: dict[str, Any] = {"n_robots": n, "joint_actions": 3**n}
        for name, values in times.items():
            if values:
                row[f"{name}_median_us"] = 1e6 * float(np.median(values))
                row[f"{name}_p95_us"] = 1e6 * float(np.percentile(values, 95))
        if gambit is not None:
            row["pygambit_ratio"] = row["pygambit_median_us"] / row["nash_median_us"]
        row["peak_mib"] = peak_memory_mib(lambda: DECISION_RULES["switching"](cost_tensor(states[0])))
        rows.append(row)
    return rows


#: The decision rules by best-response search, for any N (from the game state, no tensor).
SEARCH_RULES: dict[str, Callable[[Any], Any]] = {
    "nash": equilibria.nash_search_details,
    "stackelberg": lambda s: equilibria.switching_search_details(s, -np.inf),
    "switching": lambda s: equilibria.switching_search_details(s, Params().Ith),
    "team_optimum": equilibria.team_optimum_search_details,
}


def search_latency(budget: Budget, sizes: tuple[int, ...] = (3, 5, 8, 16, 32, 64)) -> list[dict[str, Any]]:
    """Large teams: latency from `game_state()` to a joint action [µs] of the best-response
    rules (`SEARCH_RULES`) against N, on random-scenario states, with the exhaustive Nash
    rule beside them where the tensor exists (N <= 8 here), interleaved state by state."""
    rows = []
    for n in sizes:
        states = _states(n, min(max(3, budget.decisions // 10), 30))
        rules: dict[str, Callable[[Any], Any]] = {f"{k}_br": v for k, v in SEARCH_RULES.items()}
        if n <= 8:
            rules["nash_exhaustive"] = lambda s: equilibria.nash_details(cost_tensor(s))
        times: dict[str, list[float]] = {k: [] for k in rules}
        for rule in rules.values():
            rule(states[0])  # compiled code loaded before timing
        repeats = max(1, budget.decisions // (10 * len(states)))
        for _ in range(repeats):
            for s in states:
                for name, rule in rules.items():
                    t0 = time.perf_counter()
                    rule(s)
                    times[name].append(time.perf_counter() - t0)
        row: dict[str, Any] = {"n_robots": n, "states": len(states)}
        for name, values in times.items():
            row[f"{name}_median_us"] = 1e6 * float(np.median(values))
        row["switching_over_nash"] = row["switching_br_median_us"] / row["nash_br_median_us"]
        row["stackelberg_over_nash"] = row["stackelberg_br_median_us"] / row["nash_br_median_us"]
        rows.append(row)
    return rows


def search_figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Median latency of the best-response rules against N (the rows of `search_latency`)."""
    import matplotlib.pyplot as plt

    from .figures import save_figure  # matplotlib only when a figure is drawn

    n = [r["n_robots"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    labels = {"nash_br": "Nash (best response)", "stackelberg_br": "Stackelberg (best response)",
              "switching_br": "switching (best response)", "team_optimum_br": "team optimum (coordinate descent)",
              "nash_exhaustive": "Nash (exhaustive, 3^N)"}
    for name, label in labels.items():
        pts = [(r["n_robots"], r[f"{name}_median_us"] / 1e3) for r in rows if f"{name}_median_us" in r]
        ax.plot(*zip(*pts), "s--" if name == "nash_exhaustive" else "o-", ms=4, label=label)
    ax.axhline(2.0, color="0.5", ls=":", lw=1, label="2 ms (the N = 64 target)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(n, [str(k) for k in n])
    ax.set_xlabel("robots N")
    ax.set_ylabel("median latency [ms], game_state() → joint action")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return save_figure(fig, path)


# --- 3. closed-loop episodes ----------------------------------------------------------------


def episode_times(budget: Budget, policies: tuple[str, ...] = ("nash", "stackelberg", "switching", "team_optimum", "straight", "random")) -> list[dict[str, Any]]:
    """Wall time of a whole paper-scenario episode per baseline policy [s]."""

    def episode(name: str, cycles: int) -> tuple[float, int]:
        env = gt_tracking_env.parallel_env(max_cycles=cycles)
        obs, _ = env.reset(seed=0)
        policy = make_policy(name)
        policy.reset(seed=0)
        steps = 0
        start = time.perf_counter()
        while env.agents:
            obs, *_ = env.step(policy.act(obs, env))
            steps += 1
        return time.perf_counter() - start, steps

    rows = []
    for name in policies:
        runs = [episode(name, budget.episode_cycles) for _ in range(max(1, budget.repeats // 2))]
        rows.append({
            "policy": name, "seconds": float(np.median([r[0] for r in runs])), "steps": runs[0][1],
            "peak_mib_200_steps": peak_memory_mib(lambda: episode(name, min(200, budget.episode_cycles))),
        })
    return rows


# --- 4. PPO training throughput -------------------------------------------------------------


def ppo_throughput(budget: Budget) -> list[dict[str, Any]]:
    """PPO agent-steps/s with our VecEnv adapters — copies of the env (`ParallelEnvVec`) and the
    batched engine (`BatchedVecEnv`) at the same number of worlds — and on mpe2 simple_spread
    (same PPO settings, one torch thread); empty if stable-baselines3 is not installed."""
    try:
        import torch  # noqa: F401 - the section's check
        from stable_baselines3 import PPO

        from .training import without_log_folder
        from .vector import BatchedVecEnv, ParallelEnvVec
    except ImportError:
        MISSING["PPO section"] = "pip install torch==2.13.0 && pip install -e '.[train]'"
        return []
    set_torch_threads(1)
    paper = functools.partial(gt_tracking_env.parallel_env, max_cycles=500)
    makers: dict[str, Callable[[], Any]] = {}
    for copies in (2, 16):
        makers[f"ours paper N=3, ParallelEnvVec, {copies} copies"] = (
            lambda copies=copies: ParallelEnvVec([paper] * copies))
        makers[f"ours paper N=3, BatchedVecEnv, {copies} worlds"] = (
            lambda copies=copies: BatchedVecEnv(gt_tracking_env.batched_env(copies, max_cycles=500)))
    spread = simple_spread()
    if spread is not None:
        spread_env = functools.partial(spread.parallel_env, N=3, max_cycles=500)
        makers["mpe2 simple_spread N=3, ParallelEnvVec, 2 copies"] = lambda: ParallelEnvVec([spread_env] * 2)
    rows = []
    for name, make in makers.items():
        def train() -> float:
            venv = make()
            venv.seed(0)
            model = without_log_folder(PPO("MlpPolicy", venv, n_steps=128, batch_size=256, n_epochs=4, verbose=0,
                                           device="cpu"))
            start = time.perf_counter()
            model.learn(total_timesteps=budget.ppo_steps)
            elapsed = time.perf_counter() - start
            venv.close()
            return model.num_timesteps / elapsed

        rows.append({"env": name, "agent_steps_per_s": float(np.median([train() for _ in range(2)]))})
    return rows


# --- 5. batched engines: ours and VMAS ------------------------------------------------------------------

#: World counts B at which batched simulators are measured.
BATCH_SIZES = (1, 64, 1024, 4096)


#: The contact-rich configuration of the batched rows: slots 0.35 m apart around the target and
#: 12 obstacles, random actions (robots bump into each other, the target and the obstacles).
CONTACT_RICH = dict(scenario="random", n_obstacles=12, formation=0.2)
#: Steps of each timed run of ours in the batched rows (from a reset: the same segment at every B).
BATCHED_STEPS = 150
#: Peer versions the batched rows were written for (`pip install -e '.[bench]'`).
PEER_VERSIONS = {"vmas": "1.5.2", "jaxmarl": "0.2.0"}


def _batched_stepper(b: int, n: int = 3, scenario: str = "paper", seed: int = 0, n_threads: int | None = 1,
                     **config: Any) -> tuple[Any, Callable[[int], float]]:
    """Our batched env on `n_threads` threads and a closure that resets it (`seed`, untimed) and
    runs `steps` random-action steps (16 action arrays, pre-sampled, cycled), returning
    world-steps/s: every run covers the same first steps of the same episodes, whatever B,
    since how many worlds are in contact range changes as random actions wander."""
    batch = gt_tracking_env.batched_env(b, n_threads=n_threads, scenario=scenario, n_robots=n, max_cycles=10**9,
                                        **config)
    batch.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = [rng.integers(0, 3, (b, n)) for _ in range(16)]
    batch.step(actions[0])  # warm-up

    def run(steps: int) -> float:
        batch.reset(seed=seed)
        start = time.perf_counter()
        for k in range(steps):
            batch.step(actions[k % 16])
        return b * steps / (time.perf_counter() - start)

    return batch, run


def _steps_for(run: Callable[[int], float], b: int, budget: Budget) -> int:
    """Steps per repeat: about half a second of work, at most `budget.steps`."""
    rate = run(3)
    return int(max(3, min(budget.steps, 0.5 * rate / b)))


def batched_throughput(budget: Budget, sizes: tuple[int, ...] | None = None) -> list[dict[str, Any]]:
    """World-steps/s at N = 3 and B worlds of our batched engine (the paper scenario, and the
    contact-rich `CONTACT_RICH` with its free-space share; the first `BATCHED_STEPS` steps
    after a reset), VMAS simple_spread (torch, CPU) and
    JaxMARL's MPE simple_spread (jit + vmap + `lax.scan`, CPU; its compile time apart), random
    discrete actions, beside our single env (B = 1): once on one core and once on every core.
    Each phase runs in its own process whose CPU affinity is set before anything is imported
    (XLA sizes its thread pool from it; `taskset` does the same), the simulators interleaved
    repeat by repeat there; medians over repeats."""
    import json
    import os
    import subprocess
    import sys

    sizes = sizes or (BATCH_SIZES[:2] if budget.steps < 1000 else BATCH_SIZES)
    cores = sorted(os.sched_getaffinity(0))
    rows: list[dict[str, Any]] = []
    for phase in ([cores[:1], cores] if len(cores) > 1 else [cores]):
        code = ("import json, os, sys; os.sched_setaffinity(0, set(json.loads(sys.argv[1])));"
                "from gt_tracking_harness import benchmark as bm; print(json.dumps(bm.batched_phase(*json.loads(sys.argv[2]))))")
        out = subprocess.run([sys.executable, "-c", code, json.dumps(phase),
                              json.dumps([len(phase), list(sizes), budget.__dict__])],
                             capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[1])
        result = json.loads(out.stdout.strip().splitlines()[-1])
        rows += result["rows"]
        MISSING.update(result["missing"])
    for row in rows:  # ours against each peer at the same B and cores
        for peer, key in (("VMAS simple_spread N=3", "vs_vmas"), ("JaxMARL simple_spread N=3", "vs_jaxmarl")):
            same = [r for r in rows if r["sim"] == peer and r["worlds"] == row["worlds"] and r["cores"] == row["cores"]]
            if row["sim"].startswith("ours, batched") and same:
                row[key] = row["world_steps_per_s"] / same[0]["world_steps_per_s"]
    one = {(r["sim"], r["worlds"]): r["world_steps_per_s"] for r in rows if r["cores"] == 1}
    for row in rows:
        if row["cores"] > 1 and (row["sim"], row["worlds"]) in one:
            row["vs_one_core"] = row["world_steps_per_s"] / one[(row["sim"], row["worlds"])]
    return rows


def batched_phase(n_cores: int, sizes: list[int], budget_fields: dict[str, Any]) -> dict[str, Any]:
    """One phase of `batched_throughput`, in a process limited to `n_cores` cores."""
    budget = Budget(**budget_fields)
    single = _stepper(lambda: gt_tracking_env.parallel_env(max_cycles=10**9), budget.steps)
    runners: dict[tuple[str, int], Callable[[], float]] = {}
    if n_cores == 1:
        runners[("ours, single env (paper, N=3)", 1)] = single
    batches, compile_s = {}, {}
    steps = min(budget.steps, BATCHED_STEPS)
    for label, config in (("paper", dict(scenario="paper")), ("contact-rich", CONTACT_RICH)):
        for b in sizes:
            batches[(label, b)], run = _batched_stepper(b, n_threads=n_cores, **config)
            runners[(f"ours, batched ({label}, N=3)", b)] = lambda run=run: run(steps)
    missing: dict[str, str] = {}
    try:
        import torch
        import vmas
    except ImportError:
        missing["VMAS"] = f"pip install -e '.[bench]' (vmas=={PEER_VERSIONS['vmas']}; torch first)"
    else:
        set_torch_threads(n_cores)
        for b in sizes:
            runners[("VMAS simple_spread N=3", b)] = _vmas_runner(vmas, torch, "simple_spread", b, budget)
    try:
        import jax
        import jaxmarl
    except ImportError:
        missing["JaxMARL"] = f"pip install -e '.[bench]' (jaxmarl=={PEER_VERSIONS['jaxmarl']})"
    else:
        for b in sizes:
            runners[("JaxMARL simple_spread N=3", b)], compile_s[b] = _jaxmarl_runner(jax, jaxmarl, b, budget)
    times: dict[tuple[str, int], list[float]] = {key: [] for key in runners}
    for _ in range(budget.repeats):
        for key, run in runners.items():
            times[key].append(run())
    rows = []
    for (sim, b), values in times.items():
        row: dict[str, Any] = {"sim": sim, "worlds": b, "cores": n_cores, "world_steps_per_s": float(np.median(values))}
        if sim.startswith("ours, batched"):
            label = "paper" if "(paper" in sim else "contact-rich"
            row["free_space_share"] = batches[(label, b)].free_share  # periods that skipped pymunk, last step
        if sim.startswith("JaxMARL"):
            row["compile_s"] = compile_s[b]
        rows.append(row)
    return {"rows": rows, "missing": missing}


def _vmas_runner(vmas: Any, torch: Any, scenario: str, b: int, budget: Budget) -> Callable[[], float]:
    """A closure stepping VMAS `scenario` with B worlds (random discrete actions held fixed)
    for about half a second, returning world-steps/s."""
    env = vmas.make_env(scenario=scenario, num_envs=b, device="cpu", continuous_actions=False,
                        n_agents=3, seed=0, max_steps=None)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = [torch.randint(0, space.n, (b,), generator=gen) for space in env.action_space]
    env.step(actions)  # warm-up

    def run(steps: int) -> float:
        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(actions)
        return b * steps / (time.perf_counter() - t0)

    steps = _steps_for(run, b, budget)
    return lambda: run(steps)


def _jaxmarl_runner(jax: Any, jaxmarl: Any, b: int, budget: Budget) -> tuple[Callable[[], float], float]:
    """A closure running JaxMARL's MPE simple_spread (N = 3) as its users do on CPU — B worlds
    by `vmap`, the steps by `lax.scan`, all jit-compiled, 16 pre-drawn random action arrays
    cycled — returning world-steps/s; and its compile time [s]."""
    import jax.numpy as jnp

    env = jaxmarl.make("MPE_simple_spread_v3")
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    _, states = jax.vmap(env.reset)(keys)
    actions = jax.random.randint(jax.random.PRNGKey(1), (16, b, env.num_agents), 0, 5)

    def rollout(steps: int) -> Callable:
        def body(carry, t):
            key, state = carry
            key, sub = jax.random.split(key)
            act = actions[t % 16]
            _, state, _, _, _ = jax.vmap(env.step)(jax.random.split(sub, b), state,
                                                   {a: act[:, i] for i, a in enumerate(env.agents)})
            return (key, state), None

        return jax.jit(lambda state: jax.lax.scan(body, (jax.random.PRNGKey(2), state), jnp.arange(steps))[0][1])

    probe = rollout(8)
    t0 = time.perf_counter()
    jax.block_until_ready(probe(states))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(probe(states))
    again = time.perf_counter() - t0
    compile_s, rate = first - again, 8 * b / again
    steps = int(max(8, min(budget.steps, 0.5 * rate / b)))
    fn = rollout(steps)
    jax.block_until_ready(fn(states))  # compiled before timing

    def run() -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(states))
        return b * steps / (time.perf_counter() - t0)

    return run, compile_s


def batched_decisions(budget: Budget) -> list[dict[str, Any]]:
    """Per-world decision time [µs] of the compiled batched controllers (`BatchPolicy`: one call
    for all worlds, on one thread and on every core) beside the per-world policies deciding
    the same worlds' game states one by one (`GamePolicy.act` through `batch.world(k)`): the
    random scenario after 20 steps of each rule's own play, exhaustive at N = 3 and 8, by
    best-response search at N = 16 and 32 (each world's search starting from its previous
    decision); medians over repeats."""
    import os

    from baselines.batch import BatchPolicy

    quick = budget.steps < 1000
    grid = [(3, 64 if quick else 1024), (8, 16 if quick else 128), (16, 16 if quick else 256)]
    grid += [] if quick else [(32, 64)]
    rules = ("switching",) if quick else ("nash", "stackelberg", "switching", "team_optimum")
    cores = len(os.sched_getaffinity(0))
    rows = []
    for n, b in grid:
        for rule in rules:
            batch = gt_tracking_env.batched_env(b, scenario="random", n_robots=n, init_noise=0.05)
            obs, _ = batch.reset(seed=0)
            policies = {threads: BatchPolicy(rule, b, n_threads=threads) for threads in sorted({1, cores})}
            for _ in range(20):  # the rule's own play: states (and previous decisions) it meets
                obs, *_ = batch.step(policies[1].act(obs, batch))
            for policy in policies.values():
                policy.act(obs, batch)  # the same previous decisions for both
            row: dict[str, Any] = {"n_robots": n, "worlds": b, "rule": rule,
                                   "method": policies[1].infos[0]["method"]}
            for threads, policy in policies.items():
                times = []
                for _ in range(max(3, budget.repeats)):
                    start = time.perf_counter()
                    policy.act(obs, batch)
                    times.append(time.perf_counter() - start)
                row[f"compiled_us_{threads}_thread{'s' * (threads > 1)}"] = 1e6 * float(np.median(times)) / b
            singles = [make_policy(rule) for _ in range(min(b, 32))]
            for k, p in enumerate(singles):
                p.act({}, batch.world(k))
            start = time.perf_counter()
            for k, p in enumerate(singles):
                p.act({}, batch.world(k))
            row["per_world_python_us"] = 1e6 * (time.perf_counter() - start) / len(singles)
            row["speed-up_1_thread"] = row["per_world_python_us"] / row["compiled_us_1_thread"]
            rows.append(row)
            batch.close()
    return rows


_MEMORY_PROBE = """
import json, sys, numpy as np, gt_tracking_env
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * __import__("os").sysconf("SC_PAGE_SIZE")
b, n, config, steps = int(sys.argv[1]), int(sys.argv[2]), json.loads(sys.argv[3]), int(sys.argv[4])
warm = gt_tracking_env.batched_env(1, n_robots=n, **config)
warm.reset(seed=0)
warm.step([[1] * n])
before = rss()
batch = gt_tracking_env.batched_env(b, n_robots=n, **config)
batch.reset(seed=0)
rng = np.random.default_rng(0)
for _ in range(steps):
    batch.step(rng.integers(0, 3, (b, n)))
print((rss() - before) / b, float(batch.has_space.mean()))
"""

#: Periods the memory probe steps (random actions) before measuring: worlds that come into
#: contact range by then have built their pymunk space.
MEMORY_PROBE_STEPS = 200


def memory_per_world_kib(b: int, n: int, config: dict[str, Any] | None = None,
                         steps: int = MEMORY_PROBE_STEPS) -> tuple[float, float]:
    """Resident memory per world [KiB] and the share of worlds holding a pymunk space: the
    growth of a fresh process when it builds, resets and steps (`steps` periods of random
    actions) a batch of B worlds (pymunk's spaces live outside Python's heap, so tracemalloc
    cannot see them), the compiled code loaded before. `config`: the env's keys (default: the
    random scenario)."""
    import subprocess
    import sys

    config = json.dumps(dict(scenario="random") if config is None else config)
    out = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, str(b), str(n), config, str(steps)],
                         capture_output=True, text=True, check=True, cwd=Path(__file__).resolve().parents[1])
    kib, share = out.stdout.strip().splitlines()[-1].split()
    return float(kib) / 1024, float(share)


def batched_scaling(budget: Budget) -> list[dict[str, Any]]:
    """Our batched engine against B (N = 3) and against N (B = 256): world-steps/s and agent-steps/s,
    resident memory per world (`memory_per_world_kib`, at B >= 64 where the per-process
    constant no longer dominates: random scenario with the share of worlds that built a pymunk
    space; at N = 3 also the paper scenario and `CONTACT_RICH`), and at B = 1,024 where a step's time goes
    (`BatchedEnv.timings`)."""
    quick = budget.steps < 1000
    grid = [(b, 3) for b in ((1, 16, 256) if quick else (1, 4, 16, 64, 256, 1024, 4096))]
    grid += [(256, n) for n in ((8,) if quick else (8, 16))]
    rows = []
    for b, n in grid:
        batch, run = _batched_stepper(b, n, scenario="random")
        steps = _steps_for(run, b, budget)
        rate = float(np.median([run(steps) for _ in range(budget.repeats)]))
        probed = max(b, 64)  # below, the process's own constant dominates
        memory, with_space = memory_per_world_kib(probed, n)
        row: dict[str, Any] = {"worlds": b, "n_robots": n, "world_steps_per_s": rate, "agent_steps_per_s": rate * n,
                               "memory_kib_per_world": memory, "space_share": with_space}
        if n == 3:
            row["memory_kib_per_world_paper"] = memory_per_world_kib(probed, n, dict(scenario="paper"))[0]
            row["memory_kib_per_world_contact_rich"], row["space_share_contact_rich"] = memory_per_world_kib(
                probed, n, CONTACT_RICH)
        if b == (256 if quick else 1024) and n == 3:
            actions = np.random.default_rng(0).integers(0, 3, (b, n))
            parts = batch.timings(actions, repeats=max(3, budget.repeats * 3))
            for key in ("physics", "model", "observations", "python"):
                row[f"{key}_share"] = parts[key] / parts["step"]
            row["step_ms"] = 1e3 * parts["step"]
        rows.append(row)
        batch.close()
        del batch, run
    return rows


def batched_figure(throughput: list[dict[str, Any]], scaling: list[dict[str, Any]], path: Path) -> Path:
    """Left: world-steps/s against B, ours batched (N = 3) beside VMAS, log-log. Right: ours
    against N at B = 256, world-steps/s and agent-steps/s."""
    import matplotlib.pyplot as plt

    from .figures import save_figure  # matplotlib only when a figure is drawn

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    pts = sorted((r["worlds"], r["world_steps_per_s"]) for r in scaling if r["n_robots"] == 3)
    ax.plot(*zip(*pts), "o-", ms=4, label="ours batched (random scenario, N = 3)")
    for sim, cores in dict.fromkeys((r["sim"], r.get("cores", 1)) for r in throughput
                                    if r["sim"] != "ours, single env (paper, N=3)"):
        pts = sorted((r["worlds"], r["world_steps_per_s"]) for r in throughput
                     if r["sim"] == sim and r.get("cores", 1) == cores)
        ax.plot(*zip(*pts), "s--" if cores == 1 else "^:", ms=4, label=f"{sim}, {cores} core{'s' * (cores > 1)}")
    single = [r["world_steps_per_s"] for r in throughput if r["sim"] == "ours, single env (paper, N=3)"]
    if single:
        ax.axhline(single[0], color="0.5", ls=":", lw=1, label="ours, one ParallelEnv (paper, N = 3)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("worlds B")
    ax.set_ylabel("world-steps/s")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    at = max({r["worlds"] for r in scaling if r["n_robots"] != 3} or {0})
    rows = sorted((r["n_robots"], r["world_steps_per_s"], r["agent_steps_per_s"]) for r in scaling if r["worlds"] == at)
    if rows:
        n, worlds, agents = zip(*rows)
        bx.plot(n, worlds, "o-", ms=4, label="world-steps/s")
        bx.plot(n, agents, "o--", ms=4, label="agent-steps/s")
        bx.set_yscale("log")
        bx.set_xticks(n, [str(k) for k in n])
        bx.set_xlabel(f"robots N (B = {at})")
        bx.legend(fontsize=8)
        bx.grid(alpha=0.3, which="both")
    return save_figure(fig, path)


# --- 6. rendering -----------------------------------------------------------------------------


def render_throughput(budget: Budget) -> list[dict[str, Any]]:
    """`render()` frames/s in rgb_array mode at 1280 × 720 (the paper scenario, N = 3, and a
    random one at N = 16, trails full), and env.step with rendering off for comparison."""
    rows = []
    for name, config in (("paper N=3", {}), ("random N=16", {"scenario": "random", "n_robots": 16})):
        env = gt_tracking_env.parallel_env(render_mode="rgb_array", max_cycles=10**9, **config)
        env.reset(seed=0)
        for k in range(400):  # fill the trails
            env.step({a: 1 for a in env.agents})
            if k % 2 == 0:
                env.render()
        frames = max(20, budget.steps // 10)

        def run() -> float:
            start = time.perf_counter()
            for _ in range(frames):
                env.render()
            return frames / (time.perf_counter() - start)

        shape = env.render().shape
        rows.append({"scene": name, "frame": f"{shape[1]}x{shape[0]}",
                     "frames_per_s": float(np.median([run() for _ in range(budget.repeats)]))})
        env.close()
    return rows


# --- figure ---------------------------------------------------------------------------------


def latency_figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Median decision latency [µs] against N, log scale, with 3^N for reference (the
    rows of `decision_latency`)."""
    import matplotlib.pyplot as plt

    from .figures import save_figure  # matplotlib only when a figure is drawn

    n = [r["n_robots"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for name in [*DECISION_RULES, "pygambit"]:
        key = f"{name}_median_us"
        if all(key in r for r in rows):
            ax.plot(n, [r[key] for r in rows], "o-" if name != "pygambit" else "s--", ms=4, label=name)
    anchor = rows[-1]["nash_median_us"] / 3 ** n[-1]
    ax.plot(n, [anchor * 3**k for k in n], ":", color="0.5", label="∝ 3^N")
    ax.set_yscale("log")
    ax.set_xlabel("robots N")
    ax.set_ylabel("median latency [µs], game_state() → joint action")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return save_figure(fig, path)


#: A fresh process's first use: the single env's first reset and step, then each game
#: controller's first decision, timed (argv: the mode, and "wait" to time the switch too).
_FIRST_USE_PROBE = """
import json, sys, time
t0 = time.perf_counter()
import gt_tracking_env
from baselines.policies import make_policy
from gt_tracking_env import first_use
row = {"import_s": time.perf_counter() - t0}
env = gt_tracking_env.parallel_env()
t = time.perf_counter(); obs, _ = env.reset(seed=0); row["reset_s"] = time.perf_counter() - t
t = time.perf_counter(); obs = env.step({a: 1 for a in env.agents})[0]; row["step_s"] = time.perf_counter() - t
t = time.perf_counter()
for name in ("nash", "stackelberg", "switching", "team_optimum"):
    make_policy(name).act(obs, env)
row["decisions_s"] = time.perf_counter() - t
row["first_use_s"] = row["reset_s"] + row["step_s"] + row["decisions_s"]
row["interpreted"] = first_use.interpreted()
if row["interpreted"] and sys.argv[1] == "wait":
    first_use.wait()
    row["compiled_after_s"] = time.perf_counter() - t0
elif row["interpreted"]:
    first_use._state.helper.kill()
print(json.dumps(row))
"""


def cold_start(budget: Budget) -> list[dict[str, Any]]:
    """A new process's first reset, step and four controllers' decisions with an empty numba
    cache: run interpreted while a helper compiles (the default, `gt_tracking_env.first_use`),
    then the process compiling itself (GT_TRACKING_ENV_FIRST_USE=compile), then from the cache
    the helper filled. Quick: the first row only, its helper stopped."""
    import subprocess
    import sys
    import tempfile

    from gt_tracking_env.first_use import MODE_VARIABLE

    quick = budget.steps < 1000
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        helpers_cache = tempfile.mkdtemp(dir=folder)  # filled by the first run's helper, read by the third
        runs = [("interpret, empty cache", "interpret", helpers_cache),
                ("compile, empty cache", "compile", tempfile.mkdtemp(dir=folder)),
                ("the helper's cache", "interpret", helpers_cache)]
        for label, mode, where in runs[:1] if quick else runs:
            out = subprocess.run([sys.executable, "-c", _FIRST_USE_PROBE, "run" if quick else "wait"],
                                 capture_output=True, text=True, check=True,
                                 env=dict(os.environ, NUMBA_CACHE_DIR=where, **{MODE_VARIABLE: mode}))
            rows.append({"run": label, **json.loads(out.stdout.splitlines()[-1])})
    return rows


def snapshots(budget: Budget) -> list[dict[str, Any]]:
    """Branching a world [µs, median over repeats]: the single env's `snapshot()` + `restore()`
    at N = 3 early and late in a paper episode (their cost does not grow with the episode),
    beside `copy.deepcopy(env)` (which replays the episode from its reset); and one snapshot
    restored into the 27 worlds of a batched engine (the rollout planner's branching at N = 3)."""
    import copy

    rows = []
    late = min(budget.episode_cycles, 3000)
    for steps in sorted({10, late}):
        env = gt_tracking_env.parallel_env(init_noise=0.05)
        env.reset(seed=0)
        for _ in range(steps):
            env.step(dict.fromkeys(env.agents, 1))
        snap = env.snapshot()
        both, copies = [], []
        for _ in range(max(3, budget.repeats)):
            start = time.perf_counter()
            for _ in range(100):
                env.restore(env.snapshot())
            both.append((time.perf_counter() - start) / 100)
            start = time.perf_counter()
            copy.deepcopy(env)
            copies.append(time.perf_counter() - start)
        batch = gt_tracking_env.batched_env(27, n_threads=1)
        batch.reset(seed=0)
        worlds = np.arange(27)
        batch.restore(snap, worlds)  # builds the worlds' spaces for this scenario once
        into = []
        for _ in range(max(3, budget.repeats)):
            start = time.perf_counter()
            for _ in range(20):
                batch.restore(snap, worlds)
            into.append((time.perf_counter() - start) / 20)
        rows.append({"episode_step": steps, "snapshot_restore_us": 1e6 * float(np.median(both)),
                     "deepcopy_us": 1e6 * float(np.median(copies)),
                     "restore_into_27_worlds_us": 1e6 * float(np.median(into))})
    return rows


def torchrl_throughput(budget: Budget) -> list[dict[str, Any]]:
    """World-steps/s of a TorchRL `rollout` (random actions, paper scenario, N = 3, one
    thread): the native batched env (`gt_tracking_env.torchrl_env`) at B = 1, 64 and 1,024
    beside TorchRL's `PettingZooWrapper` over one single env, and VMAS's `VmasEnv`
    (simple_spread, N = 3) at the same B; stepping only (the reset before is not timed); medians
    over repeats, interleaved."""
    try:
        import torch  # noqa: F401 - the section's check
        from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    except ImportError:
        MISSING["torchrl"] = "pip install -e '.[torchrl]' (torch first)"
        return []
    from torchrl.envs.utils import step_mdp

    from gt_tracking_env.torchrl_env import TargetTrackingTorchRLEnv

    set_torch_threads(1)
    try:
        from torchrl.envs.libs.vmas import VmasEnv
        import vmas  # noqa: F401
    except ImportError:
        VmasEnv = None
        MISSING["VMAS (TorchRL)"] = "pip install -e '.[bench]'"
    steps = max(20, budget.steps // 10)
    makers: dict[str, Callable[[], Any]] = {
        "PettingZooWrapper, 1 single env": lambda: PettingZooWrapper(
            gt_tracking_env.parallel_env(info_format="flat"), categorical_actions=True, seed=0)}
    for b in (1, 64, 1024):
        makers[f"native TorchRL env, B = {b}"] = lambda b=b: TargetTrackingTorchRLEnv(n_worlds=b, seed=0, n_threads=1)
        if VmasEnv is not None:
            makers[f"VMAS VmasEnv simple_spread, B = {b}"] = lambda b=b: VmasEnv(
                "simple_spread", num_envs=b, n_agents=3, continuous_actions=False, device="cpu", seed=0)
    envs = {name: make() for name, make in makers.items()}
    starts = {}
    for name, env in envs.items():
        env.rollout(3, break_when_any_done=False)  # compile, warm up
        starts[name] = env.reset()
    times: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(budget.repeats):  # stepping only: each rollout goes on from where the last ended
        for name, env in envs.items():
            start = time.perf_counter()
            out = env.rollout(steps, break_when_any_done=False, auto_reset=False, tensordict=starts[name])
            times[name].append(time.perf_counter() - start)
            starts[name] = step_mdp(out[..., -1])
    rows = []
    for name, env in envs.items():
        worlds = int(env.batch_size[0]) if len(env.batch_size) else 1
        rows.append({"route": name, "world_steps_per_s": round(worlds * steps / float(np.median(times[name])))})
    return rows


# --- RLlib env runners: worlds per runner ---------------------------------------------------


def rllib_throughput(budget: Budget) -> list[dict[str, Any]]:
    """Env-steps/s of RLlib's PPO sampling (`train_rllib.py`'s config, random scenarios, N = 3,
    a local Ray of two CPUs) against worlds per env runner (`num_envs_per_env_runner`), with the
    driver sampling (0 remote runners) and with one remote runner, timed around the runners'
    `sample`; the time of a whole training iteration (sampling and learning) beside it. After
    one warm-up iteration (numba compiles in each runner), medians over `budget.repeats` samples
    and iterations of `budget.steps` env-steps each."""
    try:
        import ray
    except ImportError:
        MISSING["ray[rllib]"] = "make test-rllib builds .venv-rllib (gymnasium 1.2.2): run the section there"
        return []
    from gt_tracking_harness import rllib
    from gt_tracking_harness.commands.train_rllib import parse

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    rllib.register()
    rows = []
    try:
        for runners, worlds in ((0, 1), (0, 4), (0, 8), (0, 16), (1, 1), (1, 8)):
            args = parse(["--num-env-runners", str(runners), "--num-envs-per-env-runner", str(worlds),
                          "--train-batch-size", str(budget.steps), "--batch-size", str(budget.steps), "--n-epochs", "1"])
            algo = rllib.ppo_config(args).build_algo()

            def sample(runner: Any, n: int = budget.steps) -> int:  # env-steps sampled
                return sum(episode.env_steps() for episode in runner.sample(num_timesteps=n))

            try:
                algo.train()  # warm-up: numba compiles in each runner
                sampling, iteration = [], []
                for _ in range(budget.repeats):
                    start = time.perf_counter()
                    if runners:
                        steps = sum(algo.env_runner_group.foreach_env_runner(sample, local_env_runner=False))
                    else:
                        steps = sample(algo.env_runner)
                    sampling.append(steps / (time.perf_counter() - start))
                    start = time.perf_counter()
                    algo.train()
                    iteration.append(time.perf_counter() - start)
            finally:
                algo.stop()
            rows.append({"num_env_runners": runners, "num_envs_per_env_runner": worlds,
                         "sampled_env_steps_per_s": round(float(np.median(sampling))),
                         "iteration_s": round(float(np.median(iteration)), 2)})
    finally:
        ray.shutdown()
    return rows
