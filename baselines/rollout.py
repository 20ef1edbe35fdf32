"""A rollout planner over the game-theoretic controllers (Bertsekas' rollout algorithm).

At each control period the planner tries candidate joint actions a of the current step, each
in a copy of the world (`snapshot` / `BatchedEnv.restore`: one world of a batched engine per
candidate), plays a and then lets the base controller (switching by default, decided for every
copy at once by the compiled batched controllers) act for the next H − 1 periods, and plays the
candidate of lowest

    J(a) = Σ_{t=1..H} I_MAX(t) + w_f · Σ_{t=1..H} E_f(t) + w_T · E_f(H),

I_MAX(t) = max_i I_i(t) being the team's largest realised cost (= −min reward) t periods
ahead and E_f(t) the mean distance of the robots from their realised formation slots [m]
(w_f = `formation_weight`, w_T = `terminal_weight`, both 0 by default). Ties go to the base controller's own action, then to the
candidate listed first. H = 0 plays the base controller's decision (the planner reduces to it);
with H ≥ 1 the base's action is always a candidate, so the planner's predicted J is never
worse than the base's own over the horizon — a standard property of rollout. Candidates: every
joint action of the step (3^N) up to N = `MAX_EXHAUSTIVE` robots, above it the base decision
and every one-robot deviation from it (2N + 1).

The planner reads the game as the controllers do (it copies the world: positions, headings,
commands, the target's route), so like them it is centralised: each step it counts N state
reports and one broadcast decision (N + 1 messages, as a Stackelberg step).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from gt_tracking_env import model
from gt_tracking_env.batched import BatchedEnv
from gt_tracking_env.validation import check_choice, check_int, check_real

from . import _batch_kernels, equilibria
from .batch import BatchPolicy, team_model
from .contract import Policy
from .policies import game_info, make_policy

#: Largest team whose every joint action is a candidate (3^4 = 81 copies of the world).
MAX_EXHAUSTIVE = 4
#: Base controllers the planner can roll out (decided for all copies by the compiled kernels).
BASES = ("switching", "nash", "stackelberg", "team_optimum")
CANDIDATES = ("auto", "all", "deviations", "methods", "controllers")


def method_decisions(state: Any) -> list[tuple[int, ...]]:
    """The joint actions of Nash (Eqs. 23-24), of Stackelberg under each robot as leader and of
    the team optimum in `state`'s one-step game (exhaustive: N <= 8)."""
    costs = model.cost_tensor(state)
    out = [equilibria.nash_details(costs).profile]
    out += [equilibria.stackelberg_details(costs, leader).profile for leader in range(state.n_robots)]
    out.append(equilibria.team_optimum_details(costs).profile)
    return [tuple(int(x) for x in p) for p in out]


def controller_decisions(state: Any, threshold: float) -> list[tuple[tuple[int, ...], int]]:
    """Each exhaustive rule's joint action in `state` with its code in `_batch_kernels.RULES`:
    Nash, Stackelberg (the switching rule's leader), switching at `threshold`, team optimum."""
    costs = model.cost_tensor(state)
    decisions = [equilibria.nash_details(costs), equilibria.always_stackelberg_details(costs),
                 equilibria.switching_details(costs, threshold), equilibria.team_optimum_details(costs)]
    return [(tuple(int(x) for x in d.profile), rule) for rule, d in enumerate(decisions)]


class RolloutPolicy(Policy):
    """Rollout planner (see the module docstring).

    Args:
        horizon: H, control periods looked ahead (0: the base controller itself).
        base: the base controller, one of `BASES` (settings as in `make_policy`, e.g.
            "switching(leader_from=realised)").
        candidates: "all" (every joint action, N <= 8), "deviations" (the base decision and
            every one-robot deviation), "methods" (the decisions of the game-theoretic rules:
            Nash, Stackelberg under each leader, the team optimum — a lookahead choosing among
            methods, as switching chooses by a threshold), "controllers" (each rule — Nash,
            Stackelberg, switching, team optimum — rolled out as its own base: the planner picks
            the controller whose next H periods cost least and plays its action; "parallel
            rollout") or "auto" ("all" up to `MAX_EXHAUSTIVE` robots, else "deviations").
        formation_weight: w_f [1/m], the weight of the formation error in J (default 0).
        terminal_weight: w_T [1/m], the weight of the formation error after the last period
            (a cost-to-go of the state the horizon ends in; default 0).
        min_gain: the planner leaves the base's action only for a candidate whose J is lower by
            more than this (default 0: any gain).
        n_threads: threads of the copies' engine and decisions (default 1: evaluations run
            episodes in parallel processes instead).
    """

    name = "rollout"

    def __init__(self, horizon: int = 10, base: str = "switching", candidates: str = "auto",
                 formation_weight: float = 0.0, terminal_weight: float = 0.0, min_gain: float = 0.0,
                 n_threads: int = 1) -> None:
        self.horizon = check_int("horizon", horizon, 0)
        if not isinstance(base, str) or base.partition("(")[0] not in BASES:
            raise ValueError(f"base must be one of {list(BASES)} (with settings in parentheses), got {base!r}")
        self.base_name = base
        self.candidates = check_choice("candidates", candidates, CANDIDATES)
        self.formation_weight = check_real("formation_weight", formation_weight, ge=0)
        self.min_gain = check_real("min_gain", min_gain, ge=0)
        self.terminal_weight = check_real("terminal_weight", terminal_weight, ge=0)
        self.n_threads = check_int("n_threads", n_threads, 1)
        self.base = make_policy(base)
        self.info: dict[str, Any] = {}
        self._engine: BatchedEnv | None = None
        self._batch: BatchPolicy | None = None
        self.reset()

    def check_env(self, env: Any) -> None:
        """The base controller's (its method must handle the team)."""
        self.base.check_env(env)

    def reset(self, seed: int | None = None) -> None:
        self.base.reset(seed)
        self.steps = 0
        self.messages = 0
        self.info = {}

    # --- the copies of the world ---------------------------------------------------------

    def candidate_set(self, base_profile: tuple[int, ...], n: int, state: Any = None) -> np.ndarray:
        """The candidate joint actions (K, N), the base decision first (`state`, the game
        state, is needed for "methods")."""
        mode = self.candidates
        if mode == "auto":
            mode = "all" if n <= MAX_EXHAUSTIVE else "deviations"
        if mode == "methods":
            rows = [tuple(base_profile)]
            for profile in method_decisions(state):
                if profile not in rows:
                    rows.append(profile)
            return np.array(rows, dtype=np.int64)
        if mode == "all":
            if n > 8:
                raise ValueError(f"candidates='all' tries 3^N joint actions, at most N = 8; got N = {n}: use "
                                 f"'deviations' or 'auto'")
            rest = [p for p in itertools.product(range(3), repeat=n) if p != tuple(base_profile)]
            return np.array([base_profile, *rest], dtype=np.int64)
        rows = [tuple(base_profile)]
        for i in range(n):
            for b in range(3):
                if b != base_profile[i]:
                    rows.append(tuple(base_profile[:i]) + (b,) + tuple(base_profile[i + 1:]))
        return np.array(rows, dtype=np.int64)

    def _copies(self, env: Any, k: int) -> tuple[BatchedEnv, BatchPolicy]:
        """A batched engine of at least `k` worlds of the env's config, and the base controller
        over it (built once; rebuilt when the config changes or more candidates come)."""
        config = env.config
        engine = self._engine
        if engine is None or engine.n_worlds < k or engine.config != config:
            if engine is not None:
                engine.close()
            engine = BatchedEnv(k, n_threads=self.n_threads, **config.kwargs())
            engine.reset(seed=0)  # the worlds are overwritten by every decision's snapshot
            self._engine = engine
            self._batch = BatchPolicy(self.base_name, k, n_threads=self.n_threads)
        assert self._batch is not None
        return engine, self._batch

    def __getstate__(self) -> dict[str, Any]:
        """A copy (deepcopy, pickle) leaves the copies of the world behind: they are scratch
        space, overwritten by every decision, and rebuilt by the copy on its first `act`."""
        return {**self.__dict__, "_engine": None, "_batch": None}

    # --- the decision ----------------------------------------------------------------------

    def evaluate(self, env: Any, candidates: np.ndarray, rules: np.ndarray | None = None) -> np.ndarray:
        """J of each candidate (K,) from the env's current state: each played now, then the
        base controller for H − 1 periods (or candidate k's own rule `RULES[rules[k]]`, for
        "controllers")."""
        base = env.unwrapped
        k = len(candidates)
        engine, batch = self._copies(base, k)
        if engine.n_worlds > k:  # fewer candidates than copies ("methods" varies): the spare copies repeat the first
            spare = engine.n_worlds - k
            candidates = np.concatenate([candidates, np.repeat(candidates[:1], spare, axis=0)])
            rules = None if rules is None else np.concatenate([rules, np.repeat(rules[:1], spare)])
        engine.restore(base.snapshot(), np.arange(engine.n_worlds))
        totals = np.zeros(engine.n_worlds)
        engine.clear_contacts()
        if batch.rule is not None and batch.template.method_for(engine.n_robots) == "exhaustive":
            turns = np.array(candidates, dtype=np.int64)  # a copy: overwritten by the base's decisions
            if rules is None:
                rules = np.full(len(candidates), batch.rule, dtype=np.int64)
            _batch_kernels.rollout_worlds(self.horizon, rules, 1, batch.compiled_rule(engine.params),
                                          self.formation_weight, self.terminal_weight, engine.kernel_arguments(turns),
                                          engine.game_arrays(), team_model(engine), totals)
            engine.kernel_steps_done(self.horizon)
            if not np.isfinite(totals).all():
                raise ValueError(f"the rollouts' costs are not finite ({totals.tolist()}); check the env's params")
            self.rollout_contacts = engine.contacts.sum(axis=(1, 2))[:k]
            return totals[:k]
        if rules is not None:
            raise ValueError("candidates='controllers' rolls out the exhaustive rules (N <= 8) only")
        batch.reset()  # the base decides by search (above N = 8): world by world, through BatchPolicy
        offsets = engine.formation_offsets
        turns = candidates
        contacts = np.zeros(len(candidates), dtype=np.int64)
        for t in range(self.horizon):
            if t > 0:
                turns = batch.act(engine.observations, engine)
            engine.advance(turns)
            contacts += engine.contacts.sum(axis=(1, 2))
            totals += engine.costs.max(axis=1)
            weight = self.formation_weight + (self.terminal_weight if t == self.horizon - 1 else 0.0)
            if weight:
                g = engine.game_arrays()
                slots = model.realised_slots_of_worlds(g.target, g.route_heading, offsets)
                totals += weight * np.linalg.norm(g.positions - slots, axis=2).mean(axis=1)
        self.rollout_contacts = contacts[:k]
        return totals[:k]

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        base_env = env.unwrapped
        agents = list(base_env.possible_agents)
        joint = self.base.act(observations, env)
        base_profile = tuple(int(joint[a]) for a in agents)
        profile, predicted = base_profile, None
        if self.horizon > 0:
            rules = None
            if self.candidates == "controllers":  # each rule's own decision, then the same rule
                decisions = controller_decisions(base_env.game_state(), base_env.params.Ith)
                candidates = np.array([base_profile] + [p for p, _ in decisions], dtype=np.int64)
                rules = np.array([_batch_kernels.RULES.index(self.base_name)] + [r for _, r in decisions])
            else:
                candidates = self.candidate_set(base_profile, len(agents), base_env.game_state())
            totals = self.evaluate(env, candidates, rules)
            best = int(np.argmin(totals))  # the first of the lowest: the base's own action on a tie
            if totals[0] - totals[best] <= self.min_gain:
                best = 0  # not worth leaving the base controller
            profile, predicted = tuple(int(x) for x in candidates[best]), float(totals[best])
        state = base_env.game_state()
        costs = model.profile_costs(state, profile)
        deviations = model.deviation_costs(state, profile)
        regret = float(np.max(costs - deviations.min(axis=1)))
        n = len(agents)
        messages = n + 1
        self.steps += 1
        self.messages += messages
        base_info = self.base.info
        self.info = game_info("rollout", None, messages, regret, costs.tolist(), time.perf_counter() - start,
                              False, 0.0, base_info.get("i_max"), profile, f"rollout(H={self.horizon})", 0)
        self.info.update({"base_profile": base_profile, "base_mode": base_info.get("mode"),
                          "predicted_cost": predicted, "verified": False})
        return dict(zip(agents, profile))

