"""One policy protocol for every controller: the paper's game-theoretic decisions, simple
references, and learned policies (`LearnedPolicy`, re-exported here from `baselines.learned`).

A policy has `reset(seed=None)`, `act(observations, env) -> {agent: action}` and, after each
`act`, an `info` dict with at least `mode`, `leader`, `messages`, `regret`, `costs` and
`decision_time` [s]; game policies add `method`, `sweeps` and `verified` (the profile is a pure
equilibrium checked exactly — for the team optimum, the optimum, or by search a checked local
optimum). Game-theoretic policies read the game only through the public API:
`env.unwrapped.game_state()`, then `model.cost_tensor` or the profile-wise costs.
"""

from __future__ import annotations

import time
from pathlib import Path
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from gt_tracking_env.model import GameState, cost_tensor, realised_costs
from gt_tracking_env.validation import check_choice, check_real

from . import equilibria
from .contract import Policy, policy_info
from .equilibria import Decision
from .actor import ActorPolicy
from .learned import LearnedPolicy, RLlibPolicy  # adapters of saved models (torch loads only with a model)




def messages_for(mode: str, n_robots: int) -> int:
    """The communication count of docs/model.md: a Stackelberg step costs N cost broadcasts plus one leader
    decision broadcast; a Nash step exchanges nothing."""
    return n_robots + 1 if mode == "stackelberg" else 0


def game_info(mode: str, leader: int | None, messages: int, regret: float, costs: list[float],
              decision_time: float, pure: bool, epsilon: float, i_max: float | None, profile: tuple[int, ...],
              method: str, sweeps: int) -> dict[str, Any]:
    """A game policy's `info` after a decision (the one place it is built; `BatchPolicy`'s
    compiled decisions report through it too): `verified` is `pure` (the profile was checked
    to be an equilibrium, or for the team optimum the optimum / a checked local optimum)."""
    return policy_info(mode, decision_time, leader=leader, messages=messages, regret=regret, costs=costs, pure=pure,
                       epsilon=epsilon, i_max=i_max, profile=profile, method=method, sweeps=sweeps, verified=pure)


#: How a game policy finds its decision: "exhaustive" (every joint action of the cost tensor:
#: exact, N <= `equilibria.MAX_PLAYERS`), "best_response" (the search of
#: `equilibria.nash_search_details` and its kin: any N, every equilibrium checked exactly, the
#: selection among those found) or "auto" (exhaustive up to `AUTO_EXHAUSTIVE_MAX` robots).
METHODS = ("auto", "exhaustive", "best_response")
#: Largest team "auto" decides exhaustively (3^8 = 6,561 joint actions, ~0.3 ms for Nash).
AUTO_EXHAUSTIVE_MAX = 8


class GamePolicy(Policy):
    """Base of the game-theoretic policies: game state → decision rule → joint action.

    Subclasses define `decide(C, env) -> Decision` on the cost tensor (the env gives access
    to its parameters) and `search(state, env, previous) -> Decision` by best-response search
    (`previous`: the last decision's profile since `reset`, a starting point). `method` picks
    one (see `METHODS`). Counters since `reset`: `steps`, `stackelberg_steps`, `messages`.
    """

    name = "game"

    def __init__(self, method: str = "auto") -> None:
        self.method = check_choice("method", method, METHODS)
        self.info: dict[str, Any] = {}
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.steps = 0
        self.stackelberg_steps = 0
        self.messages = 0
        self.info = {}
        self.previous: tuple[int, ...] | None = None

    def method_for(self, n_robots: int) -> str:
        """The method that runs for a team of `n_robots` ("exhaustive" or "best_response")."""
        if self.method == "auto":
            return "exhaustive" if n_robots <= AUTO_EXHAUSTIVE_MAX else "best_response"
        if self.method == "exhaustive" and n_robots > equilibria.MAX_PLAYERS:
            raise ValueError(
                f"method='exhaustive' handles at most {equilibria.MAX_PLAYERS} robots (3^N joint actions), "
                f"got N={n_robots}; use method='best_response' or 'auto'"
            )
        return self.method

    def check_env(self, env: Any) -> None:
        """Refuse a team this policy's `method` cannot decide (exhaustive above its limit)."""
        self.method_for(len(env.unwrapped.possible_agents))

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        raise NotImplementedError

    def search(self, state: GameState, env: Any, previous: tuple[int, ...] | None) -> Decision:
        raise NotImplementedError

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        base = env.unwrapped
        state = base.game_state()
        n = state.n_robots
        if self.method_for(n) == "exhaustive":
            decision = self.decide(cost_tensor(state), base)
        else:
            previous = self.previous if self.previous is not None and len(self.previous) == n else None
            decision = self.search(state, base, previous)
        self.previous = decision.profile
        elapsed = time.perf_counter() - start
        messages = messages_for(decision.mode, n)
        self.steps += 1
        self.stackelberg_steps += decision.mode == "stackelberg"
        self.messages += messages
        self.info = game_info(decision.mode, decision.leader, messages, decision.regret, decision.costs.tolist(),
                              elapsed, decision.pure, decision.epsilon, decision.i_max, decision.profile,
                              decision.method, decision.sweeps)
        return {agent: int(decision.profile[i]) for i, agent in enumerate(base.possible_agents)}


class NashPolicy(GamePolicy):
    """Pure Nash equilibrium every step, selected by Eqs. 23-24 (no communication)."""

    name = "nash"

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        return equilibria.nash_details(costs)

    def search(self, state: GameState, env: Any, previous: tuple[int, ...] | None) -> Decision:
        return equilibria.nash_search_details(state, previous)


#: Readings of the leader rule: "predicted" (docs/model.md: argmax_i I_i(S_N), the costs the game
#: predicts at the Nash decision) or "realised" (the robot with the largest cost now).
LEADER_FROM = ("predicted", "realised")


class _StackelbergReadings:
    """The paper's gaps in the Stackelberg step as settings (docs/model.md's readings are the defaults):
    `leader_from` ("predicted" | "realised") and `follower_ties` ("leader" | "eq23", see
    `equilibria.stackelberg_details`)."""

    def _readings(self, leader_from: str, follower_ties: str) -> None:
        if leader_from not in LEADER_FROM:
            raise ValueError(f"leader_from must be one of {list(LEADER_FROM)}, got {leader_from!r}")
        if follower_ties not in equilibria.FOLLOWER_TIES:
            raise ValueError(f"follower_ties must be one of {list(equilibria.FOLLOWER_TIES)}, got {follower_ties!r}")
        self.leader_from, self.follower_ties = leader_from, follower_ties

    def _leader(self, env: Any) -> int | None:
        if self.leader_from == "predicted":
            return None  # the switching rule's own: argmax_i I_i(S_N)
        return int(np.argmax(realised_costs(env.game_state())))


class StackelbergPolicy(_StackelbergReadings, GamePolicy):
    """Strong Stackelberg equilibrium every step; the leader is argmax_i I_i(S_N)."""

    name = "stackelberg"

    def __init__(self, leader_from: str = "predicted", follower_ties: str = "leader", method: str = "auto") -> None:
        self._readings(leader_from, follower_ties)
        super().__init__(method)

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        return equilibria.always_stackelberg_details(costs, self._leader(env), self.follower_ties)

    def search(self, state: GameState, env: Any, previous: tuple[int, ...] | None) -> Decision:
        return equilibria.switching_search_details(state, -np.inf, self._leader(env), self.follower_ties, previous)


class SwitchingPolicy(_StackelbergReadings, GamePolicy):
    """The paper's method (Sec. 3.3): Nash, or Stackelberg when I_MAX >= threshold.

    Args:
        threshold: Ith; None (the default) reads the env's `params.Ith` at every step
            (Table 1: 7.96), so `parallel_env(params={"Ith": ...})` sets it.
        leader_from, follower_ties: readings of the Stackelberg step (see `StackelbergPolicy`).
        method: see `METHODS`.
    """

    name = "switching"

    def __init__(self, threshold: float | None = None, leader_from: str = "predicted",
                 follower_ties: str = "leader", method: str = "auto") -> None:
        self.threshold = None if threshold is None else check_real("threshold", threshold)
        self._readings(leader_from, follower_ties)
        super().__init__(method)

    def _threshold(self, env: Any) -> float:
        return env.params.Ith if self.threshold is None else self.threshold

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        return equilibria.switching_details(costs, self._threshold(env), self._leader(env), self.follower_ties)

    def search(self, state: GameState, env: Any, previous: tuple[int, ...] | None) -> Decision:
        return equilibria.switching_search_details(state, self._threshold(env), self._leader(env),
                                                   self.follower_ties, previous)


class TeamOptimumPolicy(GamePolicy):
    """Cooperative reference (not in the paper): the joint action minimising Σ_i I_i
    (by "best_response": a local optimum found by coordinate descent, checked)."""

    name = "team_optimum"

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        return equilibria.team_optimum_details(costs)

    def search(self, state: GameState, env: Any, previous: tuple[int, ...] | None) -> Decision:
        return equilibria.team_optimum_search_details(state, previous)


class _FixedRulePolicy(Policy):
    """Base of policies that ignore the game: no costs, no messages."""

    name = "fixed"

    def choose(self, agents: list[str]) -> dict[str, int]:
        raise NotImplementedError

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        actions = self.choose(list(env.unwrapped.possible_agents))
        self.info = policy_info(self.name, time.perf_counter() - start)
        return actions


class RandomPolicy(_FixedRulePolicy):
    """Uniformly random turn per robot (seeded by `reset(seed)` or the constructor)."""

    name = "random"

    def __init__(self, seed: int | None = None) -> None:
        super().__init__()
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        super().reset()
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def choose(self, agents: list[str]) -> dict[str, int]:
        draws = self.rng.integers(0, 3, size=len(agents)).tolist()
        return dict(zip(agents, draws))


class StraightPolicy(_FixedRulePolicy):
    """Every robot keeps its heading (ω = 0, action 1)."""

    name = "straight"

    def choose(self, agents: list[str]) -> dict[str, int]:
        return dict.fromkeys(agents, 1)


def _rollout(**settings: Any) -> Any:
    """`baselines.rollout.RolloutPolicy` (imported when asked for: it builds on `baselines.batch`)."""
    from .rollout import RolloutPolicy

    return RolloutPolicy(**settings)


#: Policy names accepted by `make_policy` (and the evaluation script).
POLICIES: dict[str, Callable[[], Any]] = {
    "nash": NashPolicy,
    "stackelberg": StackelbergPolicy,
    "switching": SwitchingPolicy,
    "team_optimum": TeamOptimumPolicy,
    "random": RandomPolicy,
    "straight": StraightPolicy,
    "rollout": _rollout,
}


#: Prefixes of policy names that load a learned policy from a file: "ppo:<zip>", "rllib:<checkpoint>",
#: "actor:<pt>" (an actor of scripts/train_imitation.py or scripts/train_mappo.py).
LEARNED = {"ppo": LearnedPolicy, "rllib": RLlibPolicy, "actor": ActorPolicy}

#: The models shipped inside the package (baselines/models), by the name that follows the prefix:
#: "ppo:shipped-n3", "actor:shipped-n3" and "actor:shipped-rollout-n3" (DAgger on the rollout
#: planner's labels) work from any folder, clone or wheel.
SHIPPED_MODELS = {("ppo", "shipped-n3"): "ppo_n3.zip", ("actor", "shipped-n3"): "actor_n3.pt",
                  ("actor", "shipped-rollout-n3"): "actor_n3_rollout.pt"}


def learned_model_path(kind: str, path: str) -> str:
    """The file a learned policy's name points to: a shipped model's name ("shipped-n3") resolved
    inside the package, any other text taken as a path."""
    if (kind, path) in SHIPPED_MODELS:
        return str(Path(__file__).resolve().parent / "models" / SHIPPED_MODELS[kind, path])
    if path.startswith("shipped-"):
        shipped = sorted(name for k, name in SHIPPED_MODELS if k == kind)
        raise ValueError(f"no shipped {kind} model named {path!r}; shipped: {shipped}")
    return path


class FunctionPolicy(Policy):
    """A user's function `act(observations, env) -> {agent: action}` behind the policy
    contract: `reset` does nothing and `info` holds mode "function" and the decision time."""

    def __init__(self, act: Callable[[Mapping[str, np.ndarray], Any], dict[str, int]], name: str | None = None) -> None:
        if not callable(act):
            raise TypeError(f"a policy function must be callable, got {type(act).__name__}")
        super().__init__()
        self._act = act
        self.name = name or getattr(act, "__name__", "function")

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        actions = self._act(observations, env)
        self.info = policy_info("function", time.perf_counter() - start)
        return actions


def as_policy(obj: Any, name: str | None = None) -> Any:
    """A policy object from what a user hands over: an object with `act` and `reset` as it is
    (named `name` when given), a class instantiated without arguments, any other callable as
    `act(observations, env)` (`FunctionPolicy`)."""
    if isinstance(obj, type):
        obj = obj()
    if callable(getattr(obj, "act", None)) and callable(getattr(obj, "reset", None)):
        if not isinstance(getattr(obj, "info", None), dict):
            obj.info = {}
        if name is not None or not isinstance(getattr(obj, "name", None), str):
            obj.name = name or type(obj).__name__
        return obj
    if callable(obj):
        return FunctionPolicy(obj, name)
    raise TypeError(f"expected a policy (an object with act and reset), a class of one or a function "
                    f"act(observations, env), got {type(obj).__name__}")


def import_policy(name: str) -> Any:
    """The policy a "module:attribute" name points to (`as_policy` of that attribute), named
    `name`; the module is imported as Python imports it (the working folder included)."""
    import importlib
    import os
    import sys

    module_name, _, attribute = name.partition(":")
    if not module_name or not attribute:
        raise ValueError(f"policy {name!r}: expected module:attribute, e.g. my_policies:greedy")
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())  # as `python -m` does: a module beside the user is found
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"policy {name!r}: cannot import module {module_name!r} ({err})") from None
    target: Any = module
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"policy {name!r}: module {module_name!r} has no attribute {attribute!r}")
        target = getattr(target, part)
    try:
        return as_policy(target, name)
    except TypeError as err:
        raise ValueError(f"policy {name!r}: {err}") from None


#: The names the package ships (`register_policy` refuses to replace them).
SHIPPED_POLICIES = frozenset(POLICIES)
#: The entry-point group through which an installed package adds policies by name, e.g. in its
#: pyproject.toml: [project.entry-points."gt_tracking_env.policies"] mine = "my_pkg.policies:Mine".
ENTRY_POINT_GROUP = "gt_tracking_env.policies"
_ENTRY_POINTS_LOADED = False


def register_policy(name: str, factory: Callable[..., Any]) -> None:
    """Make `factory` (a policy class, or any callable taking the name's settings as keyword
    arguments and returning a policy) a policy name of `make_policy` and the scripts, as the
    shipped ones are ("name" or "name(key=value,...)"); nothing in the package is edited."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"a policy name must be a Python identifier (letters, digits, _), got {name!r}")
    if name in SHIPPED_POLICIES:
        raise ValueError(f"{name!r} is a shipped policy; choose another name")
    if name in POLICIES:
        raise ValueError(f"a policy named {name!r} is already registered")
    if not callable(factory):
        raise TypeError(f"the factory of policy {name!r} must be callable, got {type(factory).__name__}")
    POLICIES[name] = factory


def _load_entry_points() -> None:
    """Register the policies installed packages declare under `ENTRY_POINT_GROUP` (once)."""
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for point in entry_points(group=ENTRY_POINT_GROUP):
        if point.name not in POLICIES:
            POLICIES[point.name] = lambda _point=point, **settings: _point.load()(**settings)


def make_policy(name: str) -> Policy:
    """A baseline policy by name (one of `POLICIES`, with settings as "name(key=value,...)",
    e.g. "switching(leader_from=realised,threshold=8.4)"), "ppo:<path>" for a saved
    Stable-Baselines3 PPO model (`LearnedPolicy`, needs the `train` extra) or
    "rllib:<checkpoint>" for a checkpoint of scripts/train_rllib.py (`RLlibPolicy`, needs ray) or
    "actor:<path>" for an actor file of the imitation / MAPPO scripts (`ActorPolicy`, needs torch);
    "ppo:shipped-n3" and "actor:shipped-n3" name the models shipped in the package; any other
    "module:attribute" is a user's policy (`import_policy`)."""
    kind, sep, path = name.partition(":")
    if sep and kind in LEARNED:
        policy = LEARNED[kind].load(learned_model_path(kind, path))
        policy.name = name  # rows name the model as the user did ("actor:shipped-n3")
        return policy
    if sep:
        return import_policy(name)
    base, settings = parse_settings(name)
    if base not in POLICIES:
        _load_entry_points()
    if base not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; expected one of {sorted(POLICIES)}, ppo:<path>, rllib:<checkpoint>, actor:<path> or module:attribute")
    try:
        policy = as_policy(POLICIES[base](**settings))
    except (TypeError, ValueError) as err:
        raise ValueError(f"policy {name!r}: {err}") from None
    if settings:
        policy.name = name  # rows, traces and panels name the variant
    return policy


def parse_settings(name: str) -> tuple[str, dict[str, Any]]:
    """'switching(leader_from=realised,threshold=8.4)' → ('switching', {...}); integers become
    ints, other numbers floats; a key given twice is refused."""
    if not name.endswith(")") or "(" not in name:
        return name, {}
    base, _, body = name[:-1].partition("(")
    settings: dict[str, Any] = {}
    for item in filter(None, (x.strip() for x in body.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key.isidentifier():
            raise ValueError(f"policy {name!r}: expected key=value settings, got {item!r}")
        if key in settings:
            raise ValueError(f"policy {name!r}: setting {key!r} given twice")
        for kind in (int, float):
            try:
                settings[key] = kind(value)
                break
            except ValueError:
                settings[key] = value
    return base, settings


def first_use_workload() -> None:
    """What a first use of the controllers compiles (`gt_tracking_env.first_use`'s helper runs
    it): each game controller's decision on the paper scenario's start."""
    import gt_tracking_env

    env = gt_tracking_env.parallel_env()
    observations, _ = env.reset(seed=0)
    for name in ("nash", "stackelberg", "switching", "team_optimum"):
        make_policy(name).act(observations, env)
