"""Controllers for every world of a batched env in one call.

    batch = gt_tracking_env.batched_env(n_worlds=64, scenario="random")
    controller = BatchPolicy("switching", batch.n_worlds)
    obs, _ = batch.reset(seed=0)
    controller.reset(seed=0)
    while True:
        obs, rewards, terminated, truncated, infos = batch.step(controller.act(obs, batch))

The game-theoretic controllers (Nash, Stackelberg, switching, team optimum) decide — exhaustively
up to N = 8 under `method="auto"`, by best-response search above, each world's search starting
from its previous decision — in one compiled call for all worlds (`baselines._batch_kernels`):
from the engine's arrays (`BatchedEnv.game_arrays()`), spread over numba's threads, with the
same decisions and reports as the per-world policies bit for bit (tested over whole episodes
with contacts). Their reports are arrays (`decisions`); `infos[k]` gives world k's `info`
dict as the per-world policy would (built when read). Everything else — random, straight, a
user's own policy (including subclasses of the controllers) — keeps one policy per world
(each its own state) and asks each for its world's joint action through `batch.world(k)`. A
learned policy (`LearnedPolicy`) decides for all worlds in one forward pass (the same actions as
world by world in our tests; torch may round a row of a larger batch differently, which could
flip a near-tie).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from gt_tracking_env import model
from gt_tracking_env.compile_notice import notice_compiling
from gt_tracking_env.threads import check_threads, using_threads
from gt_tracking_env.validation import check_int

from . import _batch_kernels, equilibria
from .contract import Policy, check_env
from .learned import learned_info
from .policies import (
    NashPolicy, StackelbergPolicy, SwitchingPolicy, TeamOptimumPolicy, game_info, make_policy, messages_for,
)

#: The policies decided by the compiled kernel, with their rule's index in `_batch_kernels.RULES`.
_COMPILED_RULES = {NashPolicy: 0, StackelbergPolicy: 1, SwitchingPolicy: 2, TeamOptimumPolicy: 3}


#: The compiled decisions' arrays (defined beside the kernels that fill them).
BatchDecisions = _batch_kernels.BatchDecisions


def team_model(engine: Any) -> _batch_kernels.TeamModel:
    """The model's constants a compiled decision reads, of a batched engine."""
    p = engine.params
    return _batch_kernels.TeamModel(engine.formation_offsets, model.OMEGAS, p.T0, p.dt, engine.iref3,
                                    engine.weights, engine.i1_gaps)


#: Fewest worlds per thread worth a parallel decision: a decision costs several steps' periods
#: (switching at N = 3, 2026-12-22: 5.8 us a world on one thread, 4.5 on two at B = 64).
MIN_DECISIONS_PER_THREAD = 32


def decided_compiled(name: str) -> bool:
    """Whether the policy `name` is decided by the compiled kernels (`BatchPolicy`: Nash,
    Stackelberg, switching, the team optimum); False for a model's or a module's name (with a
    colon: nothing is loaded to tell) and for every policy that acts world by world."""
    return ":" not in name and type(make_policy(name)) in _COMPILED_RULES


def compiled_threads(n_worlds: int, n_threads: int | None = None) -> int:
    """numba threads for a compiled call over `n_worlds` worlds: at most `n_threads` (None: all),
    and none more than one per `MIN_DECISIONS_PER_THREAD` worlds — a few worlds per thread cost
    more to hand out than to decide."""
    return max(1, min(check_threads(n_threads), n_worlds // MIN_DECISIONS_PER_THREAD))


def joint_action_regrets(batch: Any, profiles: np.ndarray, worlds: Any = None) -> np.ndarray:
    """ρ(d) of the joint actions `profiles` (B, N) in the worlds of `batch` (default all), (B,):
    the largest predicted cost a robot could save by changing only its own action (0 at a pure
    Nash equilibrium of the paper's game); NaN for the worlds not asked. One compiled call."""
    chosen = np.arange(batch.n_worlds) if worlds is None else np.asarray(worlds, dtype=np.int64)
    d = np.asarray(profiles)
    if d.shape != (batch.n_worlds, batch.n_robots) or not np.issubdtype(d.dtype, np.integer) or \
            (d.size and (d.min() < 0 or d.max() >= len(model.OMEGAS))):
        raise ValueError(f"profiles must be actions in 0..{len(model.OMEGAS) - 1} of shape "
                         f"({batch.n_worlds}, {batch.n_robots}), got {profiles!r}")
    out = np.full(batch.n_worlds, np.nan)
    notice_compiling("the joint actions' regret", _batch_kernels.regret_worlds, seconds="5 s")
    with using_threads(compiled_threads(chosen.size)):
        _batch_kernels.regret_worlds(chosen, batch.game_arrays(), team_model(batch), d.astype(np.int64), out)
    return out


def exhaustive_game_view(batch: Any, profiles: np.ndarray, worlds: np.ndarray,
                         switching: _batch_kernels.Rule) -> dict[str, np.ndarray]:
    """For the joint actions `profiles` (B, N) about to be played in `worlds` of `batch`, at
    team sizes the controllers decide exhaustively: "regret" (B,) as `joint_action_regrets`,
    and "same_nash" / "same_switching" (B,) bools, whether each equals the exhaustive Nash
    decision and the `switching` rule's (`BatchPolicy.compiled_rule`); rows outside `worlds`
    NaN / False. One compiled pass per world over its game."""
    b = batch.n_worlds
    out = {"regret": np.full(b, np.nan), "same_nash": np.zeros(b, bool), "same_switching": np.zeros(b, bool)}
    chosen = np.asarray(worlds, dtype=np.int64)
    notice_compiling("the game view of the played actions", _batch_kernels.view_worlds, seconds="10 s")
    with using_threads(compiled_threads(chosen.size)):
        _batch_kernels.view_worlds(chosen, batch.game_arrays(), team_model(batch), np.asarray(profiles, dtype=np.int64),
                                   switching, out["regret"], out["same_nash"], out["same_switching"])
    return out


class InfoArrays(NamedTuple):
    """What an evaluation reads of each world's `info` after a decision, as arrays (B,)
    (`BatchPolicy.info_arrays`; an empty info reads as no Stackelberg step, no message, 0 s)."""

    stackelberg: np.ndarray  #: the step was played as a Stackelberg game (bool)
    messages: np.ndarray  #: messages the decision exchanged (int64)
    decision_time: np.ndarray  #: the decision's time per world [s]
    not_pure: np.ndarray  #: the decision is not a verified equilibrium (`info["pure"] is False`)

    @classmethod
    def of(cls, infos: Sequence[dict[str, Any]]) -> InfoArrays:
        """The arrays of a sequence of `info` dicts (the one place their fields are read)."""
        return cls(np.array([i.get("mode") == "stackelberg" for i in infos], dtype=np.bool_),
                   np.array([int(i.get("messages", 0)) for i in infos], dtype=np.int64),
                   np.array([float(i.get("decision_time", 0.0)) for i in infos], dtype=np.float64),
                   np.array([i.get("pure") is False for i in infos], dtype=np.bool_))


class _CompiledInfos(Sequence):
    """`BatchPolicy.infos` for compiled decisions: world k's `info` dict, built when read."""

    def __init__(self, owner: BatchPolicy) -> None:
        self.owner = owner

    def __len__(self) -> int:
        return self.owner.n_worlds

    def __getitem__(self, k: int) -> dict[str, Any]:  # type: ignore[override]
        o = self.owner
        if not o._decided[k]:
            return {}
        d = o.decisions
        mode = _batch_kernels.MODES[d.modes[k]]
        leader = int(d.leaders[k])
        i_max = float(d.i_max[k])
        return game_info(mode, None if leader < 0 else leader, messages_for(mode, d.profiles.shape[1]),
                         float(d.regret[k]), d.costs[k].tolist(), float(o._decision_time[k]), bool(d.pure[k]),
                         float(d.epsilon[k]), None if np.isnan(i_max) else i_max,
                         tuple(int(x) for x in d.profiles[k]), o._methods[k], int(d.sweeps[k]))


def _step_messages(stackelberg: np.ndarray, n: int) -> np.ndarray:
    """The messages of one compiled decision per world (int64): a Stackelberg step's where
    `stackelberg`, else a Nash step's (`messages_for`)."""
    return np.where(stackelberg, messages_for("stackelberg", n), messages_for("nash", n)).astype(np.int64)


class BatchPolicy:
    """One policy per world, all worlds decided in one `act` call.

    Args:
        policy: a policy name for `make_policy` (e.g. "switching", "nash(method=best_response)",
            "ppo:baselines/models/ppo_n3.zip") or a constructor returning a fresh policy.
        n_worlds: the batch's B.
        n_threads: threads of the compiled decisions (default: numba's count, i.e. every
            core unless the process set fewer); the decisions do not depend on it.

    Attributes:
        policies: the per-world policies; `infos` their `info` after the last `act`.
        decisions: the compiled decisions' arrays (`BatchDecisions`), None when the policy is
            not decided by the compiled kernel.
        steps, stackelberg_steps, messages: per-world counters since the world's `reset` (B,),
            as `GamePolicy` keeps them, for compiled decisions.
    """

    def __init__(self, policy: str | Callable[[], Policy], n_worlds: int, n_threads: int | None = None) -> None:
        self.n_worlds = check_int("n_worlds", n_worlds, 1)
        self.n_threads = check_threads(n_threads)
        make = (lambda: make_policy(policy)) if isinstance(policy, str) else policy
        first = make()
        # a learned policy is stateless between steps: one network serves every world at once
        self.shared = first if isinstance(first, Policy) and first.stateless else None
        self.rule = _COMPILED_RULES.get(type(first))  # exact types: a subclass may decide otherwise
        self.template = first
        if self.shared or self.rule is not None:
            self.policies = [first] * self.n_worlds
        else:
            self.policies = [first] + [make() for _ in range(self.n_worlds - 1)]
        self.name = first.name
        self.infos: Sequence[dict[str, Any]] = [{} for _ in range(self.n_worlds)]
        self.decisions: BatchDecisions | None = None
        self.steps = np.zeros(self.n_worlds, dtype=np.int64)
        self.stackelberg_steps = np.zeros(self.n_worlds, dtype=np.int64)
        self.messages = np.zeros(self.n_worlds, dtype=np.int64)
        self._decided = np.zeros(self.n_worlds, dtype=np.bool_)
        self._decision_time = np.zeros(self.n_worlds)
        self._methods = np.full(self.n_worlds, "exhaustive", dtype=object)

    def reset(self, seed: int | None = None, worlds: Any = None) -> None:
        """Reset the policies of `worlds` (default all; indices or a boolean mask); policy k
        gets seed + k."""
        chosen = self._worlds(worlds)
        if self.rule is not None:
            self.steps[chosen] = self.stackelberg_steps[chosen] = self.messages[chosen] = 0
            self._decided[chosen] = False
            if self.decisions is not None:  # a search starts afresh, as `GamePolicy.reset` has it
                self._has_previous[chosen] = False
        if self.shared is not None or self.rule is not None:
            return  # stateless between steps: nothing per world to reset
        for k in chosen.tolist():
            self.policies[k].reset(seed=None if seed is None else seed + int(k))

    def act(self, observations: np.ndarray, batch: Any, worlds: Any = None) -> np.ndarray:
        """The joint actions (B, N) for `observations` (B, N, D) of `batch`; only `worlds`
        (default all; indices or a boolean mask of length B) are decided, the others get
        action 1 (straight)."""
        if getattr(batch, "n_worlds", None) != self.n_worlds:
            raise ValueError(f"batch has {getattr(batch, 'n_worlds', None)} worlds; this BatchPolicy serves {self.n_worlds}")
        chosen = self._worlds(worlds)
        actions = np.ones((self.n_worlds, batch.n_robots), dtype=np.int64)
        if self.shared is not None:
            return self._act_shared(observations, batch, chosen.tolist(), actions)
        if self.rule is not None:
            rows = slice(None) if chosen.size == self.n_worlds else chosen  # every world: slices, not gathers
            return self._act_compiled(batch, chosen, rows, actions, self.template.method_for(batch.n_robots))
        agents = batch.possible_agents
        infos = self.infos if isinstance(self.infos, list) else [{} for _ in range(self.n_worlds)]
        for k in chosen.tolist():
            policy = self.policies[k]
            joint = policy.act(dict(zip(agents, observations[k])), batch.world(k))
            actions[k] = [joint[a] for a in agents]
            infos[k] = policy.info
        self.infos = infos
        return actions

    def info_arrays(self) -> InfoArrays:
        """Every world's `info` after the last `act` as arrays (`InfoArrays.of(self.infos)`,
        read from the compiled decisions' arrays without building a dict per world)."""
        if not isinstance(self.infos, _CompiledInfos):
            return InfoArrays.of(self.infos)
        d, decided = self.decisions, self._decided
        assert d is not None
        n = d.profiles.shape[1]
        stackelberg = decided & (d.modes == 1)
        return InfoArrays(stackelberg, np.where(decided, _step_messages(stackelberg, n), 0),
                          np.where(decided, self._decision_time, 0.0), decided & ~d.pure)

    def _worlds(self, worlds: Any) -> np.ndarray:
        """`worlds` as sorted unique int64 indices: None (all), a boolean mask (B,) or indices."""
        b = self.n_worlds
        if worlds is None:
            return np.arange(b)
        w = np.asarray(worlds)
        if w.dtype == np.int64 and w.ndim == 1 and w.size and w.flags.c_contiguous and w.flags.writeable and \
                0 <= w[0] and w[-1] < b and (w.size == 1 or (w[1:] > w[:-1]).all()):
            return w  # sorted unique indices of the type compiled for (an evaluation's live worlds, every step)
        if w.dtype == np.bool_:
            if w.shape != (b,):
                raise ValueError(f"worlds as a mask must have shape ({b},), got shape {w.shape}")
            return np.flatnonzero(w)
        if w.ndim != 1 or (w.size and not np.issubdtype(w.dtype, np.integer)):
            raise ValueError(f"worlds must be world indices (integers in 0..{b - 1}) or a boolean mask of {b}, "
                             f"got {worlds!r}")
        if w.size and (w.min() < 0 or w.max() >= b):
            bad = w[(w < 0) | (w >= b)][0]
            raise ValueError(f"worlds must be indices in 0..{b - 1}, got {int(bad)}")
        return np.unique(w.astype(np.int64))

    def compiled_rule(self, params: Any) -> _batch_kernels.Rule:
        """The template policy's decision rule and its settings, for the compiled decisions (with
        `params`' Ith for a switching policy without its own threshold)."""
        policy = self.template
        threshold = -np.inf
        if isinstance(policy, SwitchingPolicy):
            threshold = params.Ith if policy.threshold is None else policy.threshold
        return _batch_kernels.Rule(
            code=self.rule, threshold=float(threshold),
            realised_leader=getattr(policy, "leader_from", "predicted") == "realised",
            leader_ties=getattr(policy, "follower_ties", "leader") == "leader", max_sweeps=equilibria.MAX_SWEEPS)

    def _act_compiled(self, batch: Any, chosen: np.ndarray, rows: Any, actions: np.ndarray, method: str) -> np.ndarray:
        start = time.perf_counter()
        b, n = self.n_worlds, batch.n_robots
        if self.decisions is None or self.decisions.profiles.shape != (b, n):
            self.decisions = BatchDecisions(
                np.ones((b, n), dtype=np.int64), np.zeros(b, dtype=np.int64), np.full(b, -1, dtype=np.int64),
                np.zeros((b, n)), np.zeros(b), np.zeros(b), np.full(b, np.nan), np.zeros(b, dtype=np.int64),
                np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.bool_))
            self._previous, self._has_previous = np.ones((b, n), dtype=np.int64), np.zeros(b, dtype=np.bool_)
            self.infos = _CompiledInfos(self)
        rule, g, m, d = self.compiled_rule(batch.params), batch.game_arrays(), team_model(batch), self.decisions
        kernel = _batch_kernels.decide_worlds if method == "exhaustive" else _batch_kernels.search_worlds
        notice_compiling(f"the batched controllers ({method})", kernel, seconds="10 s")
        with using_threads(compiled_threads(chosen.size, self.n_threads)):
            if method == "exhaustive":
                _batch_kernels.decide_worlds(chosen, rule, g, m, d)
                d.sweeps[rows] = 0
                d.pure[rows] = d.epsilon[rows] == 0.0
            else:
                _batch_kernels.search_worlds(chosen, rule, g, m, self._previous, self._has_previous, d)
        if not (d.status[rows] == _batch_kernels.OK).all():
            bad = chosen[d.status[chosen] != _batch_kernels.OK]
            raise ValueError(f"world {int(bad[0])}: cost tensor contains non-finite values (NaN or inf); "
                             f"check the env's params (K1..K4, Iref3)")
        elapsed = (time.perf_counter() - start) / max(1, chosen.size)
        self._methods[rows] = method
        self._decision_time[rows] = elapsed
        self._decided[rows] = True
        stackelberg = d.modes[rows] == 1
        self.steps[rows] += 1
        self.stackelberg_steps[rows] += stackelberg
        self.messages[rows] += _step_messages(stackelberg, n)
        actions[rows] = d.profiles[rows]
        return actions

    def _act_shared(self, observations: np.ndarray, batch: Any, chosen: list[int], actions: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        if chosen:
            policy = self.shared
            assert policy is not None
            check_env(policy, batch.world(chosen[0]))
            flat = np.asarray(observations)[chosen].reshape(-1, observations.shape[-1])
            actions[chosen] = np.asarray(policy.act_worlds(flat)).reshape(len(chosen), -1)
        info = learned_info(start)
        info["decision_time"] /= max(1, len(chosen))  # per world, as the per-world policies report it
        infos = self.infos if isinstance(self.infos, list) else [{} for _ in range(self.n_worlds)]
        for k in chosen:
            infos[k] = dict(info)
        self.infos = infos
        return actions
