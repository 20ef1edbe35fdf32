"""Closed-loop episodes: what to run (`EpisodeSpec`), running one (`run_episode`) and many
(`run_many`, `run_batched`: where, as a `Runner` says), and keeping finished ones
(`EpisodeLog`)."""

from __future__ import annotations


import contextlib
import dataclasses
import hashlib
import io
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import gt_tracking_env
from baselines.batch import BatchPolicy, InfoArrays, decided_compiled
from baselines.contract import check_env
from baselines.policies import LEARNED, make_policy
from gt_tracking_env import EnvConfig, model
from gt_tracking_env.physics import CONTACT_KINDS
from gt_tracking_env.validation import first_line

from . import metrics
from .execution import Runner, run_tasks
from .game_view import GameView
from .files import atomic_write, load_traces

#: Label of the noise-free episode.
CANONICAL = "canonical"


@dataclass(frozen=True)
class EpisodeSpec:
    """One evaluation episode.

    Attributes:
        policy: a name `baselines.policies.make_policy` takes (a baseline, "ppo:<path>", ...).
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
    """Raise ValueError unless `name` makes a policy (`make_policy`: a baseline with its
    settings, a learned model's file, a user's module:attribute) that accepts an env made with
    `env` (its `check_env`: e.g. a model trained at another N, or method=exhaustive for more
    robots than the tensor holds)."""
    policy = make_policy(name)
    # not reset: the spaces and agents are there before any episode, and a config that fails
    # at its first step (e.g. overflowing weights) fails in the run, naming its policies
    check_env(policy, gt_tracking_env.parallel_env(**(env or EnvConfig()).kwargs()))


def learned_libraries(names: Sequence[str]) -> tuple[str, ...]:
    """The libraries the models among the policy `names` load ("torch" for a PPO model, an
    actor or an RLlib checkpoint): what a worker may import before its first task."""
    return ("torch",) if any(name.partition(":")[0] in LEARNED for name in names) else ()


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


class EpisodeRecorder:
    """Collects one episode's per-step reports and turns them into its metrics row (and
    traces): the one place the metrics of `METRICS` are computed from an episode, whether it
    ran in a single env (`run_episode`) or as a world of a batched env (`run_batched`)."""

    def __init__(self, spec: EpisodeSpec, formation_offsets: np.ndarray, params: Any, scenario: Any) -> None:
        self.spec, self.params, self.scenario = spec, params, scenario
        self.n = len(formation_offsets)
        self.lost_at = metrics.lost_distances(formation_offsets)
        self.positions, self.targets, self.slots = [], [], []
        self.i_max, self.mean_cost, self.modes, self.messages, self.decision_time, self.no_pure = [], [], [], [], [], []
        self.lost, self.collisions = [], np.zeros(len(CONTACT_KINDS), dtype=np.int64)
        self.regret, self.same_nash, self.same_switching = [], [], []
        self.terminated = False

    def view(self, regret: float, same_nash: bool, same_switching: bool) -> None:
        """The game view of the joint action about to be played (`game_view.GameView`)."""
        self.views(np.array([regret]), np.array([same_nash]), np.array([same_switching]))

    def views(self, regret: np.ndarray, same_nash: np.ndarray, same_switching: np.ndarray) -> None:
        """`view` of T steps at once, arrays (T,)."""
        self.regret += np.asarray(regret, dtype=np.float64).tolist()
        self.same_nash += np.asarray(same_nash, dtype=np.bool_).tolist()
        self.same_switching += np.asarray(same_switching, dtype=np.bool_).tolist()

    def step(self, costs: np.ndarray, contacts: np.ndarray, distances: np.ndarray, state: Any,
             info: dict[str, Any], terminated: bool) -> None:
        """One step's reports: each robot's cost (N,), contacts begun by kind (N, 4), distance
        to the target (N,), the new `GameState`, the policy's info and the env's termination."""
        self.step_arrays(costs, contacts, distances, state.positions, state.target, model.realised_slots(state), info,
                         terminated)

    def step_arrays(self, costs: np.ndarray, contacts: np.ndarray, distances: np.ndarray, positions: np.ndarray,
                    target: np.ndarray, slots: np.ndarray, info: dict[str, Any], terminated: bool) -> None:
        """`step` with the new state's robot positions (N, 2), target (2,) and realised slots
        (N, 2) given as arrays (kept as they are: pass copies)."""
        self.extend(costs[None], contacts[None], distances[None], positions[None], target[None], slots[None],
                    InfoArrays.of([info]), terminated)

    def extend(self, costs: np.ndarray, contacts: np.ndarray, distances: np.ndarray, positions: np.ndarray,
               targets: np.ndarray, slots: np.ndarray, info: InfoArrays, terminated: bool) -> None:
        """`step_arrays` of T steps at once: each argument with a leading axis of T (costs (T, N),
        contacts (T, N, 4), ..., the policy's infos as `InfoArrays` of T); `terminated`: of the
        last step."""
        self.i_max += costs.max(axis=1).tolist()
        self.mean_cost += costs.mean(axis=1).tolist()
        self.modes += info.stackelberg.tolist()
        self.messages += info.messages.tolist()
        self.decision_time += info.decision_time.tolist()
        self.no_pure += info.not_pure.tolist()
        self.collisions += contacts.sum(axis=(0, 1))
        self.lost += np.any(distances > self.lost_at, axis=1).tolist()
        self.positions += list(positions)
        self.targets += list(targets)
        self.slots += list(slots)
        self.terminated = terminated

    def result(self, frames: list | None = None) -> EpisodeResult:
        spec, p, n = self.spec, self.params, self.n
        pos, tgt, slt = np.array(self.positions), np.array(self.targets), np.array(self.slots)
        i_max_a = np.array(self.i_max)
        ferr = metrics.formation_errors(pos, slt)
        reversed_ = metrics.order_reversed(pos, slt)
        steps = len(self.i_max)
        row: dict[str, Any] = {
            "policy": spec.policy,
            "episode": spec.episode,
            "seed": spec.seed,
            "init_noise": spec.init_noise,
            "steps": steps,
            "completed": bool(self.terminated),
            "i_max_mean": float(i_max_a.mean()),
            "i_max_p95": float(np.percentile(i_max_a, 95)),
            "i_max_max": float(i_max_a.max()),
            "mean_cost": float(np.mean(self.mean_cost)),
            "formation_error_mean": float(ferr.mean()),
            "formation_error_final": float(ferr[-1]),
            "reversal_steps": int(reversed_.sum()),
            "final_order_ok": bool(not reversed_[-1]),
            "angular_reversal_steps": int(metrics.sustained(
                metrics.angular_order_differs(pos, slt, tgt), metrics.ANGULAR_REVERSAL_MIN_STEPS).sum()),
            **{f"collisions_{k}": int(self.collisions[j]) for j, k in enumerate(CONTACT_KINDS)},
            "min_clearance": float(metrics.min_clearances(pos, tgt, self.scenario.obstacles, p.Dr,
                                                          p.obstacle_radius).min()),
            "lost_steps": int(np.sum(self.lost)),
            "stackelberg_steps": int(np.sum(self.modes)),
            "messages": int(np.sum(self.messages)),
            "comm_ratio": metrics.communication_ratio(int(np.sum(self.messages)), steps, n),
            "no_pure_nash_steps": int(np.sum(self.no_pure)),
            "decision_time_ms": 1e3 * float(np.mean(self.decision_time)),
            "regret_mean": float(np.mean(self.regret)),
            "nash_agreement": float(np.mean(self.same_nash)),
            "switching_agreement": float(np.mean(self.same_switching)),
        }
        traces: dict[str, np.ndarray] = {}
        if spec.record:
            traces = {
                "positions": pos.astype(np.float32), "target": tgt.astype(np.float32),
                "slots": slt.astype(np.float32), "i_max": i_max_a, "stackelberg": np.array(self.modes),
                "route": self.scenario.waypoints, "obstacles": self.scenario.obstacles,
            }
        if frames is not None:
            traces["frames"] = np.array(frames)
        return EpisodeResult(row, traces)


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
    recorder = EpisodeRecorder(spec, env.unwrapped.formation_offsets, env.params, env.scenario)
    view, only = GameView(1), np.zeros(1, dtype=np.int64)
    view.reset(seed=spec.seed)
    agents = env.possible_agents
    frames = [half_size(env.render())] if frame_every else None
    while env.agents:
        actions = policy.act(obs, env)
        info = policy.info
        seen = view.observe(env.unwrapped.engine, np.array([[actions[a] for a in agents]]), only)
        recorder.view(seen["regret"][0], seen["same_nash"][0], seen["same_switching"][0])
        obs, rewards, terminations, _, infos = env.step(actions)
        recorder.step(
            np.array([-rewards[a] for a in agents]),
            np.array([[infos[a]["collisions"][k] for k in CONTACT_KINDS] for a in agents]),
            np.array([infos[a]["distance_to_target"] for a in agents]),
            env.game_state(), info, all(terminations.values()),
        )
        if frames is not None and len(recorder.positions) % frame_every == 0:
            env.set_overlay({"policy": policy.name, **info})
            frames.append(half_size(env.render()))
    env.close()
    return recorder.result(frames)


def run_batched(
    specs: Sequence[EpisodeSpec],
    on_done: Callable[[EpisodeSpec, EpisodeResult], None] | None = None,
    runner: Runner = Runner(),
) -> list[EpisodeResult]:
    """`run_episode` for many specs on the batched engine: the specs of one policy, start
    jitter and env config whose seeds are consecutive run as the worlds of one `batched_env`
    (its seeding rule makes world k the episode of seed s + k), decided by one `BatchPolicy`,
    each world until its first episode ends; a spec alone in its run (e.g. the canonical
    episode: no jitter) joins the largest batch of its policy and env config as one more world,
    started from a one-world engine's snapshot (its own seed and jitter); each batch is one task
    of `runner` (so batches spread over its workers or Ray cluster). The rows equal
    `run_episode`'s, the decision time aside (tested). Results in the order of `specs`."""
    results: list[EpisodeResult | None] = [None] * len(specs)
    finish_one, todo, close = _collect(specs, results, on_done, runner)
    groups: dict[tuple, list[int]] = {}
    batches: list[tuple[str, float, EnvConfig, list[int]]] = []
    for k in todo:
        spec = specs[k]
        groups.setdefault((spec.policy, spec.init_noise, spec.env), []).append(k)
    for (name, init_noise, env), members in groups.items():
        members.sort(key=lambda k: specs[k].seed)
        runs: list[list[int]] = []
        for k in members:  # consecutive seeds make one batch
            if runs and specs[k].seed == specs[runs[-1][-1]].seed + 1:
                runs[-1].append(k)
            else:
                runs.append([k])
        batches.extend((name, init_noise, env, run) for run in runs)
    batches.sort(key=lambda batch: -len(batch[3]))
    hosts: list[tuple[str, float, EnvConfig, list[int]]] = []
    for batch in batches:  # a lone spec rides along in the largest batch of its policy and env
        host = next((h for h in hosts if (h[0], h[2]) == (batch[0], batch[2])), None) if len(batch[3]) == 1 else None
        if host is None:
            hosts.append(batch)
        else:
            host[3].append(batch[3][0])
    batches = hosts

    def finish(run: list[int], batch_results: list[EpisodeResult]) -> None:
        for k, result in zip(run, batch_results):
            finish_one(k, result)

    # the dearest first, so that the workers finish together: a model's (its worker loads its
    # library; a forward pass a step) or a module's policy, then those acting world by world in
    # Python, then the compiled rules; the largest first within each
    cost_class = {name: 0 if ":" in name else 2 if decided_compiled(name) else 1 for name, *_ in batches}
    batches.sort(key=lambda batch: (cost_class[batch[0]], -len(batch[3])))
    tasks = [((name, init_noise, env, [specs[k] for k in run]), run) for name, init_noise, env, run in batches]
    with close:
        run_tasks(_run_batch, tasks, finish, runner,
                  lambda run: (specs[run[0]].policy, [specs[k].seed for k in run]))
    return [r for r in results if r is not None]


def _run_batch(name: str, init_noise: float, env: EnvConfig, run: list[EpisodeSpec]) -> list[EpisodeResult]:
    batch = gt_tracking_env.batched_env(len(run), **env.replace(init_noise=init_noise).kwargs())
    obs, _ = batch.reset(seed=run[0].seed)
    controller, view = BatchPolicy(name, len(run)), GameView(len(run))
    controller.reset(seed=run[0].seed)  # policy k gets seed s + k, as run_episode seeds it
    view.reset(seed=run[0].seed)  # its references are compiled rules: no per-world seed to give
    for k, spec in enumerate(run):
        if (spec.seed, spec.init_noise) != (run[0].seed + k, init_noise):  # a world that rides along
            one = gt_tracking_env.batched_env(1, **env.replace(init_noise=spec.init_noise).kwargs())
            one.reset(seed=spec.seed)
            batch.restore(one.snapshot(0), k)  # its start, scenario and generator, as its own env's
            one.close()
            controller.reset(seed=spec.seed - k, worlds=[k])  # policy k gets seed + k: spec.seed
            obs = batch.observations.copy()
    scenarios = [batch.scenario(k) for k in range(len(run))]  # the episodes' (an auto-reset draws the next)
    columns: dict[str, list[np.ndarray]] = {name: [] for name in _COLUMNS}  # per step, every world's
    out: list[EpisodeResult | None] = [None] * len(run)
    active = np.ones(len(run), dtype=bool)
    slots_of = model.SlotsOfWorlds(env.formation_offsets)
    while active.any():
        live = np.flatnonzero(active)
        actions = controller.act(obs, batch, worlds=live)
        seen = view.observe(batch, actions, live)
        info = controller.info_arrays()
        obs, rewards, terminated, truncated, infos = batch.step(actions)
        g = batch.game_arrays()
        positions, target = g.positions.copy(), g.target.copy()
        slots = slots_of(g.target, g.route_heading)
        ended = np.flatnonzero((terminated | truncated) & active)
        for k in ended:  # the world has started its next episode: its last state was kept
            state = batch.final_game_states[k]
            positions[k], target[k], slots[k] = state.positions, state.target, model.realised_slots(state)
        step = {"costs": -rewards, "contacts": np.stack([infos[f"collisions_{kind}"] for kind in CONTACT_KINDS], -1),
                "distances": infos["distance_to_target"], "positions": positions, "targets": target, "slots": slots,
                **info._asdict(), **{name: seen[name] for name in ("regret", "same_nash", "same_switching")}}
        for name, values in step.items():
            columns[name].append(values)
        stacked = {name: np.stack(values) for name, values in columns.items()} if ended.size else {}
        for k in ended:  # world k's rows: the steps so far (every world started at step 0)
            mine = {name: values[:, k] for name, values in stacked.items()}
            recorder = EpisodeRecorder(run[k], env.formation_offsets, env.params, scenarios[k])
            recorder.views(mine.pop("regret"), mine.pop("same_nash"), mine.pop("same_switching"))
            recorder.extend(**{name: mine.pop(name) for name in _STEP_COLUMNS},
                            info=InfoArrays(**mine), terminated=bool(terminated[k]))
            active[k] = False
            out[k] = recorder.result()
    batch.close()
    return [r for r in out if r is not None]


#: What `_run_batch` records of every world each step: `EpisodeRecorder.extend`'s arrays, the
#: policy's `InfoArrays` and the game view's.
_STEP_COLUMNS = ("costs", "contacts", "distances", "positions", "targets", "slots")
_COLUMNS = (*_STEP_COLUMNS, *InfoArrays._fields, "regret", "same_nash", "same_switching")


def run_many(
    specs: Sequence[EpisodeSpec],
    runner: Runner = Runner(),
    on_done: Callable[[EpisodeSpec, EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Run episodes, each one task of `runner` (this process, a local pool or a Ray cluster);
    results in the order of `specs`.

    Each episode is seeded by its spec alone, so the results do not depend on the runner."""
    results: list[EpisodeResult | None] = [None] * len(specs)
    finish, todo, close = _collect(specs, results, on_done, runner)
    with close:
        run_tasks(run_episode, [((specs[k],), k) for k in todo], finish, runner,
                  lambda k: (specs[k].policy, [specs[k].seed]))
    return [r for r in results if r is not None]


def _collect(specs: Sequence[EpisodeSpec], results: list[EpisodeResult | None],
             on_done: Callable[[EpisodeSpec, EpisodeResult], None] | None,
             runner: Runner) -> tuple[Callable[[int, EpisodeResult], None], list[int], Any]:
    """What `run_many` and `run_batched` share: `finish(k, result)` (stores result k, keeps it
    in the runner's log, reports it, advances the bar), the indexes still to run (those the
    log does not hold: the others are finished from it) and the bar to close after."""
    from tqdm import tqdm

    log = EpisodeLog(runner.log) if runner.log is not None else None
    kept = {k: log.get(spec) for k, spec in enumerate(specs)} if log else {}
    bar = tqdm(total=len(specs), desc="episodes", unit="episode", disable=not runner.progress, file=sys.stderr)

    def finish(k: int, result: EpisodeResult, new: bool = True) -> None:
        if log and new:
            log.put(specs[k], result)
        results[k] = result
        if on_done:
            on_done(specs[k], result)
        bar.update(1)

    for k, result in kept.items():
        if result is not None:
            finish(k, result, new=False)
    if kept and bar.n:
        bar.set_postfix_str(f"{bar.n} from {runner.log}", refresh=False)
    return finish, [k for k in range(len(specs)) if results[k] is None], contextlib.closing(bar)


class EpisodeLog:
    """A study's finished episodes, one file each in `folder` (`<digest of the spec>.npz`: the
    metrics row as JSON and the traces), each written as its episode finishes: a run that finds
    an episode there reads it back instead of running it (an episode is seeded by its spec
    alone, so the row is the one it would make again), so an interrupted study resumes and
    loses only the episodes that were running."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    @staticmethod
    def key(spec: EpisodeSpec) -> str:
        """A digest of everything that makes the episode: policy, episode, seed, jitter, record, env
        (with the parameters its task's rules made, so that a change of the rules runs again)."""
        fields = {"policy": spec.policy, "episode": spec.episode, "seed": spec.seed, "init_noise": spec.init_noise,
                  "record": spec.record, "env": spec.env.to_dict()}
        if spec.env.params != spec.env.given_params:
            fields["task_params"] = dataclasses.asdict(spec.env.params)
        return hashlib.sha1(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:24]

    def path(self, spec: EpisodeSpec) -> Path:
        return self.folder / f"{self.key(spec)}.npz"

    def get(self, spec: EpisodeSpec) -> EpisodeResult | None:
        """The episode's result if the log holds it intact; a damaged or foreign file is removed
        (the episode runs again), said in one line."""
        path = self.path(spec)
        if not path.exists():
            return None
        try:
            arrays = load_traces(path)
            row = json.loads(str(arrays.pop("metrics_json")))
            if not isinstance(row, dict) or (row.get("policy"), row.get("episode"), row.get("seed")) != (
                    spec.policy, spec.episode, spec.seed):
                raise ValueError(f"it holds another episode's row than {spec.policy!r}, {spec.episode}")
        except (ValueError, KeyError) as err:  # JSONDecodeError is a ValueError
            print(f"{str(path)!r} is not a finished episode ({first_line(err)}): it runs again", file=sys.stderr)
            path.unlink(missing_ok=True)
            return None
        return EpisodeResult(row, arrays)

    def put(self, spec: EpisodeSpec, result: EpisodeResult) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez_compressed(buf, metrics_json=np.array(json.dumps(result.metrics)), **result.traces)
        atomic_write(self.path(spec), buf.getvalue())

    def clear(self) -> None:
        """Remove every kept episode (a study started anew)."""
        for path in self.folder.glob("*.npz"):
            path.unlink()


def study_log(target: Path, resume: bool, overwrite: bool) -> Path:
    """The folder keeping the finished episodes of the study whose results go to `target`
    (`<its folder>/episodes/<its stem>`, an `EpisodeLog`), checked against the study's flags:
    with neither, a study already there (its results, or an interrupted run's episodes) is
    refused, so nothing finished is lost; `overwrite` empties the log; `resume` keeps it.
    ValueError (one line) otherwise."""
    log = target.parent / "episodes" / target.stem
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    if not (resume or overwrite):
        if target.exists():
            raise ValueError(f"{str(target)!r} exists: pass --resume to reuse its finished episodes, --overwrite to "
                             f"replace it, or choose another --out")
        if any(log.glob("*.npz")):
            raise ValueError(f"{str(log)!r} holds the episodes of an interrupted run: pass --resume to finish it, "
                             f"--overwrite to start anew, or choose another --out")
    if overwrite and log.is_dir():
        EpisodeLog(log).clear()
    return log
