"""The policy contract: what a policy must and may implement, the `info` it reports, and
`policy_api_test`, which checks a policy against the contract in named steps (in the spirit of
PettingZoo's `api_test`).

    from baselines import Policy, policy_api_test

    class TowardsSlot(Policy):
        name = "towards_slot"

        def act(self, observations, env):
            ...  # {agent: 0 | 1 | 2}

    policy_api_test(TowardsSlot())      # raises PolicyContractError naming the failed check

Compulsory: `act`. Optional, with the defaults below: `name`, `reset`, `check_env`, `info`,
and for a policy that keeps no state between steps (a network) `act_worlds`, which lets
`BatchPolicy` decide every world of a batched env in one call. A plain object with `act` and
`reset`, or a function `act(observations, env)`, is taken as a policy too
(`baselines.policies.as_policy`).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np

#: The keys a policy's `info` may hold after `act`, and what they mean. A policy reports the
#: ones it knows (none is required); the evaluation reads `mode`, `messages`, `decision_time`
#: and `pure`; `policy_info` builds the record.
INFO_KEYS = {
    "mode": "how the step was decided: 'nash', 'stackelberg', 'team_optimum', 'learned', 'fixed', ...",
    "leader": "the Stackelberg leader's index, or None",
    "messages": "messages exchanged this step (docs/model.md, Communication)",
    "regret": "the regret ρ of the joint action, or None",
    "costs": "each robot's predicted cost at the joint action, or None",
    "decision_time": "seconds the decision took",
    "pure": "the joint action is a checked pure equilibrium (False: a fallback was used)",
    "epsilon": "the fallback's ε (0 for a pure equilibrium)",
    "i_max": "max_i I_i at the Nash decision",
    "profile": "the joint action as a tuple",
    "method": "'exhaustive' or 'best_response'",
    "sweeps": "best-response sweeps used",
    "verified": "the joint action was checked (an equilibrium, or the team optimum)",
    "base_profile": "a planner's base controller's joint action",
    "base_mode": "a planner's base controller's mode",
    "predicted_cost": "a planner's predicted cost J of the joint action it plays",
}


def policy_info(mode: str, decision_time: float, **reports: Any) -> dict[str, Any]:
    """A policy's `info` after a decision: `mode`, `decision_time` and the other keys of
    `INFO_KEYS` given (leader, messages, regret and costs default to None, 0, None, None)."""
    unknown = set(reports) - set(INFO_KEYS)
    if unknown:
        raise ValueError(f"unknown info keys {sorted(unknown)}; known: {list(INFO_KEYS)}")
    return {"mode": mode, "leader": None, "messages": 0, "regret": None, "costs": None, **reports,
            "decision_time": decision_time}


class Policy:
    """Base class of every policy (subclassing it is optional; `as_policy` takes any object
    with `act` and `reset`).

    Compulsory:
        act(observations, env) -> {agent: action}: one action in {0, 1, 2} per agent of
            `env.agents`, from the env's observations (and, for controllers reading the game
            state, `env.unwrapped.game_state()`); it must not step the env.

    Optional (defaults here):
        name: the label of the policy's rows, traces and panels.
        info: a dict of `INFO_KEYS` reported after each `act` (`policy_info` builds it).
        reset(seed=None): start an episode; a stochastic policy seeds itself from `seed`.
        check_env(env): raise ValueError, in one line, when the policy cannot act in `env`
            (another N, observation layout, action count); called before an evaluation runs.
        stateless / act_worlds(observations): a policy that keeps no state between steps sets
            `stateless = True` and maps stacked observations (M, D) to actions (M,), so a
            batched env's worlds are decided in one call.
    """

    name: str = "policy"
    #: True when `act_worlds` decides any stack of observations in one call (no per-episode state).
    stateless: bool = False

    def __init__(self) -> None:
        self.info: dict[str, Any] = {}

    def reset(self, seed: int | None = None) -> None:
        self.info = {}

    def check_env(self, env: Any) -> None:
        """Accept every env (override to refuse one the policy cannot act in)."""

    def act(self, observations: Mapping[str, np.ndarray], env: Any) -> dict[str, int]:
        raise NotImplementedError(f"{type(self).__name__} must implement act(observations, env)")

    def act_worlds(self, observations: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} is not stateless: it acts world by world")


def check_env(policy: Any, env: Any) -> None:
    """`policy.check_env(env)` for a `Policy`; a plain object (no such hook) accepts every env."""
    if isinstance(policy, Policy):
        policy.check_env(env)


class PolicyContractError(AssertionError):
    """A policy failed a check of `policy_api_test` (the check's name is in the message)."""


def _check(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise PolicyContractError(f"policy_api_test, check {name!r}: {message}")


def policy_api_test(policy: Any, config: Any = None, steps: int = 20, seed: int = 0) -> list[str]:
    """Check `policy` against the contract on an env of `config` (an `EnvConfig`, a dict of its
    keys, or None: the paper scenario, N = 3, 200 steps); a `BatchPolicy` is checked on a
    batched env of its worlds. Returns the names of the checks passed; raises
    `PolicyContractError` naming the first that fails.

    `policy` is a policy object, a class of one, a function `act(observations, env)` or a name
    for `make_policy`.
    """
    import gt_tracking_env
    from gt_tracking_env import EnvConfig

    from .batch import BatchPolicy
    from .policies import as_policy, make_policy

    if config is None:
        config = EnvConfig(max_cycles=200)
    elif isinstance(config, Mapping):
        config = EnvConfig(**config)
    _check(isinstance(config, EnvConfig), "config", f"expected an EnvConfig, a dict of its keys or None, "
                                                     f"got {type(config).__name__}")
    if isinstance(policy, str):
        policy = make_policy(policy)
    if isinstance(policy, BatchPolicy):
        return _batch_api_test(policy, config, steps, seed)
    policy = as_policy(policy)
    passed = []

    _check(isinstance(policy.name, str) and bool(policy.name), "name", f"name must be a non-empty str, got {policy.name!r}")
    passed.append("name")

    env = gt_tracking_env.parallel_env(**config.kwargs())
    try:
        check_env(policy, env)
    except ValueError as err:
        raise PolicyContractError(f"policy_api_test, check 'check_env': the policy refuses this env: {err}") from None
    passed.append("check_env")

    def episode() -> list[dict[str, int]]:
        observations, _ = env.reset(seed=seed)
        policy.reset(seed=seed)
        taken = []
        for _ in range(steps):
            if not env.agents:
                break
            actions = _checked_act(policy, observations, env)
            taken.append({a: int(x) for a, x in actions.items()})
            observations, *_ = env.step(actions)
        return taken

    first = episode()
    passed += ["act returns a dict", "one action per agent", "actions in {0, 1, 2}", "observations untouched",
               "env not stepped", "info is a dict", "info keys"]
    second = episode()
    _check(first == second, "reproducible with the seed",
           "reset(seed) and the same env seed gave other actions the second time "
           f"(first difference at step {next(k for k, (a, b) in enumerate(zip(first, second)) if a != b)})"
           if len(first) == len(second) and first != second else "the episodes differ in length")
    passed.append("reproducible with the seed")

    if isinstance(policy, Policy) and policy.stateless:
        _check_act_worlds(policy, env, seed)
        passed.append("act_worlds")

    copied = copy.deepcopy(policy)
    observations, _ = env.reset(seed=seed)
    policy.reset(seed=seed)
    copied.reset(seed=seed)
    _check(policy.act(observations, env) == copied.act(observations, env), "a copy acts alike",
           "a deepcopy of the policy, reset with the same seed, acts differently")
    passed.append("a copy acts alike")
    env.close()
    return passed


def _checked_act(policy: Any, observations: dict, env: Any) -> dict:
    """One `act` of `policy_api_test`'s episodes, with the checks of what it returns and of
    what it must leave alone (the observations, the env) and its `info`."""
    from gt_tracking_env.env import check_action

    before = {a: o.copy() for a, o in observations.items()}
    state_before = env.unwrapped.game_state()
    actions = policy.act(observations, env)
    _check(isinstance(actions, Mapping), "act returns a dict",
           f"act must return {{agent: action}}, got {type(actions).__name__}")
    _check(set(actions) == set(env.agents), "one action per agent",
           f"act returned actions for {sorted(actions)}, the env's agents are {env.agents}")
    for agent, action in actions.items():
        try:
            check_action(agent, action)
        except ValueError as err:
            raise PolicyContractError(f"policy_api_test, check 'actions in {{0, 1, 2}}': {err}") from None
    _check(all(np.array_equal(before[a], observations[a]) for a in before), "observations untouched",
           "act changed the observations it was given")
    _check(env.unwrapped.game_state() is state_before, "env not stepped", "act must not step the env")
    info = getattr(policy, "info", None)
    _check(isinstance(info, dict), "info is a dict", f"info must be a dict after act, got {type(info).__name__}")
    unknown = set(info) - set(INFO_KEYS)
    _check(not unknown, "info keys", f"info has keys {sorted(unknown)} outside INFO_KEYS {list(INFO_KEYS)}")
    if "messages" in info:
        _check(isinstance(info["messages"], (int, np.integer)) and info["messages"] >= 0, "info keys",
               f"info['messages'] must be a count >= 0, got {info['messages']!r}")
    if "decision_time" in info:
        _check(float(info["decision_time"]) >= 0, "info keys",
               f"info['decision_time'] must be seconds >= 0, got {info['decision_time']!r}")
    return actions


def _check_act_worlds(policy: Any, env: Any, seed: int) -> None:
    """A stateless policy's `act_worlds` gives, for two worlds' observations stacked, the
    actions `act` gives each."""
    observations, _ = env.reset(seed=seed)
    policy.reset(seed=seed)
    one = policy.act(observations, env)
    stacked = np.stack([observations[a] for a in env.agents])
    many = np.asarray(policy.act_worlds(np.concatenate([stacked, stacked])))
    _check(many.shape == (2 * len(env.agents),), "act_worlds",
           f"act_worlds of ({2 * len(env.agents)}, D) observations must give that many actions, got shape {many.shape}")
    _check([int(x) for x in many] == [one[a] for a in env.agents] * 2, "act_worlds",
           "act_worlds must give the actions act gives for the same observations")


def _batch_api_test(policy: Any, config: Any, steps: int, seed: int) -> list[str]:
    """`policy_api_test` of a `BatchPolicy`: the batched env's contract."""
    import gt_tracking_env

    batch = gt_tracking_env.batched_env(n_worlds=policy.n_worlds, **config.kwargs())
    _check(isinstance(policy.name, str) and bool(policy.name), "name", f"name must be a non-empty str, got {policy.name!r}")
    passed = ["name"]

    def run() -> list[np.ndarray]:
        observations, _ = batch.reset(seed=seed)
        policy.reset(seed=seed)
        taken = []
        for _ in range(steps):
            before = observations.copy()
            actions = np.asarray(policy.act(observations, batch))
            _check(actions.shape == (batch.n_worlds, batch.n_robots), "actions (B, N)",
                   f"act must return ({batch.n_worlds}, {batch.n_robots}) actions, got shape {actions.shape}")
            _check(np.issubdtype(actions.dtype, np.integer) and actions.min() >= 0 and actions.max() <= 2,
                   "actions in {0, 1, 2}", f"actions must be integers in {{0, 1, 2}}, got {actions.dtype} "
                                           f"in [{actions.min()}, {actions.max()}]")
            _check(np.array_equal(before, observations), "observations untouched",
                   "act changed the observations it was given")
            _check(len(policy.infos) == batch.n_worlds and all(isinstance(policy.infos[k], dict)
                                                               for k in range(batch.n_worlds)),
                   "one info per world", f"infos must hold {batch.n_worlds} dicts")
            taken.append(actions.copy())
            observations, *_ = batch.step(actions)
        return taken

    first = run()
    passed += ["actions (B, N)", "actions in {0, 1, 2}", "observations untouched", "one info per world"]
    _check(all(np.array_equal(a, b) for a, b in zip(first, run())), "reproducible with the seed",
           "reset(seed) and the same env seed gave other actions the second time")
    passed.append("reproducible with the seed")
    batch.close()
    return passed
