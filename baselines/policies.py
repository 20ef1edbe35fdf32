"""One policy protocol for every controller: the paper's game-theoretic decisions, simple
references, and learned policies (`LearnedPolicy`, re-exported here from `baselines.learned`).

A policy has `reset(seed=None)`, `act(observations, env) -> {agent: action}` and, after each
`act`, an `info` dict with at least `mode`, `leader`, `messages`, `regret`, `costs` and
`decision_time` [s]. Game-theoretic policies read the game only through the public API:
`gt_tracking_env.model.cost_tensor(env.unwrapped.game_state())`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from gt_tracking_env.model import cost_tensor
from gt_tracking_env.validation import check_real

from . import equilibria
from .equilibria import Decision
from .learned import LearnedPolicy, RLlibPolicy  # adapters of saved models (torch loads only with a model)


@runtime_checkable
class Policy(Protocol):
    """What every controller implements (baselines and learned policies alike)."""

    name: str
    info: dict[str, Any]

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]: ...


def messages_for(mode: str, n_robots: int) -> int:
    """SPEC's communication count: a Stackelberg step costs N cost broadcasts plus one leader
    decision broadcast; a Nash step exchanges nothing."""
    return n_robots + 1 if mode == "stackelberg" else 0


class GamePolicy:
    """Base of the game-theoretic policies: cost tensor → decision rule → joint action.

    Subclasses define `decide(C, env) -> Decision` (the env gives access to its parameters).
    Counters since `reset`: `steps`, `stackelberg_steps`, `messages`.
    """

    name = "game"

    def __init__(self) -> None:
        self.info: dict[str, Any] = {}
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.steps = 0
        self.stackelberg_steps = 0
        self.messages = 0
        self.info = {}

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        raise NotImplementedError

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        base = env.unwrapped
        costs = cost_tensor(base.game_state())
        decision = self.decide(costs, base)
        elapsed = time.perf_counter() - start
        n = costs.shape[0]
        messages = messages_for(decision.mode, n)
        self.steps += 1
        self.stackelberg_steps += decision.mode == "stackelberg"
        self.messages += messages
        self.info = {
            "mode": decision.mode,
            "leader": decision.leader,
            "messages": messages,
            "regret": decision.regret,
            "costs": decision.costs.tolist(),
            "decision_time": elapsed,
            "pure": decision.pure,
            "epsilon": decision.epsilon,
            "i_max": decision.i_max,
            "profile": decision.profile,
        }
        return {agent: int(decision.profile[i]) for i, agent in enumerate(base.possible_agents)}


class NashPolicy(GamePolicy):
    """Pure Nash equilibrium every step, selected by Eqs. 23-24 (no communication)."""

    name = "nash"

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        return equilibria.nash_details(costs)


class StackelbergPolicy(GamePolicy):
    """Strong Stackelberg equilibrium every step; the leader is argmax_i I_i(S_N)."""

    name = "stackelberg"

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        return equilibria.always_stackelberg_details(costs)


class SwitchingPolicy(GamePolicy):
    """The paper's method (Sec. 3.3): Nash, or Stackelberg when I_MAX >= threshold.

    Args:
        threshold: Ith; None (the default) reads the env's `params.Ith` at every step
            (Table 1: 7.96), so `parallel_env(params={"Ith": ...})` sets it.
    """

    name = "switching"

    def __init__(self, threshold: float | None = None) -> None:
        self.threshold = None if threshold is None else check_real("threshold", threshold)
        super().__init__()

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        threshold = env.params.Ith if self.threshold is None else self.threshold
        return equilibria.switching_details(costs, threshold)


class TeamOptimumPolicy(GamePolicy):
    """Cooperative reference (not in the paper): the joint action minimising Σ_i I_i."""

    name = "team_optimum"

    def decide(self, costs: np.ndarray, env: Any) -> Decision:
        return equilibria.team_optimum_details(costs)


class _FixedRulePolicy:
    """Base of policies that ignore the game: no costs, no messages."""

    name = "fixed"

    def __init__(self) -> None:
        self.info: dict[str, Any] = {}

    def reset(self, seed: int | None = None) -> None:
        self.info = {}

    def choose(self, agents: list[str]) -> dict[str, int]:
        raise NotImplementedError

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        start = time.perf_counter()
        actions = self.choose(list(env.unwrapped.possible_agents))
        self.info = {
            "mode": self.name, "leader": None, "messages": 0, "regret": None, "costs": None,
            "decision_time": time.perf_counter() - start,
        }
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


#: Policy names accepted by `make_policy` (and the evaluation script).
POLICIES: dict[str, Callable[[], Any]] = {
    "nash": NashPolicy,
    "stackelberg": StackelbergPolicy,
    "switching": SwitchingPolicy,
    "team_optimum": TeamOptimumPolicy,
    "random": RandomPolicy,
    "straight": StraightPolicy,
}


#: Prefixes of policy names that load a learned policy from a file: "ppo:<zip>", "rllib:<checkpoint>".
LEARNED = {"ppo": LearnedPolicy, "rllib": RLlibPolicy}


def make_policy(name: str) -> Policy:
    """A baseline policy by name (one of `POLICIES`), "ppo:<path>" for a saved
    Stable-Baselines3 PPO model (`LearnedPolicy`, needs the `train` extra) or
    "rllib:<checkpoint>" for a checkpoint of scripts/train_rllib.py (`RLlibPolicy`, needs ray)."""
    kind, sep, path = name.partition(":")
    if sep and kind in LEARNED:
        return LEARNED[kind].load(path)
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; expected one of {sorted(POLICIES)}, ppo:<path> or rllib:<checkpoint>")
    return POLICIES[name]()

