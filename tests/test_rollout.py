"""The rollout planner: H = 0 is its base controller; its decision is the brute-force rollout
(every candidate tried in a deep copy of the env, the per-world base controller after it)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from baselines.policies import make_policy
from baselines.rollout import RolloutPolicy
from gt_tracking_env import batched_env, parallel_env


@pytest.mark.parametrize("base", ["switching", "nash"])
def test_horizon_zero_is_the_base_controller(base):
    env = parallel_env(init_noise=0.05)
    obs, _ = env.reset(seed=2)
    planner, reference = RolloutPolicy(horizon=0, base=base), make_policy(base)
    for _ in range(150):
        joint = planner.act(obs, env)
        assert joint == reference.act(obs, env)
        assert planner.info["base_profile"] == reference.info["profile"]
        obs, *_ = env.step(joint)


def brute_force(env, base: str, horizon: int, candidates: np.ndarray, formation_weight: float = 0.0,
                terminal_weight: float = 0.0) -> np.ndarray:
    """J of each candidate by definition: a deep copy of the env plays it, then the per-world
    base controller for H − 1 periods; J sums the team's largest cost (−min reward), plus the
    weights times the robots' mean distance from their realised slots (every period; the last)."""
    from gt_tracking_env import model

    totals = []
    for profile in candidates:
        clone = copy.deepcopy(env)
        controller = make_policy(base)
        joint = dict(zip(clone.possible_agents, profile.tolist()))
        total = 0.0
        for t in range(horizon):
            obs, rewards, *_ = clone.step(joint)
            total += -min(rewards.values())
            state = clone.game_state()
            error = np.linalg.norm(state.positions - model.realised_slots(state), axis=1).mean()
            total += (formation_weight + (terminal_weight if t == horizon - 1 else 0.0)) * error
            joint = controller.act(obs, clone)
        totals.append(total)
    return np.array(totals)


@pytest.mark.parametrize("n_robots,horizon,base,weights", [
    (2, 4, "switching", (0.0, 0.0)), (3, 2, "switching", (0.0, 0.0)), (3, 3, "switching", (30.0, 200.0)),
    (3, 3, "nash(method=best_response)", (30.0, 200.0)),  # a searched base: the rollouts stepped from Python
])
def test_decision_is_the_brute_force_rollout(n_robots, horizon, base, weights):
    env = parallel_env(n_robots=n_robots, init_noise=0.1, scenario="random")
    obs, _ = env.reset(seed=5)
    planner = RolloutPolicy(horizon=horizon, base=base, formation_weight=weights[0], terminal_weight=weights[1])
    for step in range(6):
        joint = planner.act(obs, env)
        base_profile = planner.info["base_profile"]
        candidates = planner.candidate_set(base_profile, n_robots)
        assert len(candidates) == 3 ** n_robots and tuple(candidates[0]) == base_profile
        expected = brute_force(env, base, horizon, candidates, *weights)
        listed = candidates.copy()
        np.testing.assert_allclose(planner.evaluate(env, candidates), expected, rtol=0, atol=1e-9)
        assert np.array_equal(candidates, listed)  # the rollouts write their turns elsewhere
        np.testing.assert_array_equal(planner.evaluate(env, candidates), planner.evaluate(env, candidates))
        best = int(np.argmin(expected))
        assert tuple(joint.values()) == tuple(candidates[best])
        assert planner.info["predicted_cost"] == pytest.approx(expected[best], abs=1e-9)
        assert planner.info["predicted_cost"] <= expected[0] + 1e-12  # never worse than the base's own
        obs, *_ = env.step(joint)


def test_a_tie_goes_to_the_base_action():
    """Two candidates with equal J (an engine whose worlds are stopped: every J the same) — the
    base decision, listed first, is played."""
    env = parallel_env(params={"K1": 0.0, "K2": 0.0, "K3": 0.0, "K4": 0.0})
    obs, _ = env.reset(seed=0)
    planner = RolloutPolicy(horizon=3)
    joint = planner.act(obs, env)  # every cost is 0: all candidates tie
    assert tuple(joint.values()) == planner.info["base_profile"]


def test_min_gain_keeps_the_base_action_unless_the_gain_exceeds_it():
    env = parallel_env(init_noise=0.05)
    obs, _ = env.reset(seed=1)
    eager, reluctant = RolloutPolicy(horizon=4), RolloutPolicy(horizon=4, min_gain=1e9)
    left = 0
    for _ in range(40):
        joint = reluctant.act(obs, env)
        assert tuple(joint.values()) == reluctant.info["base_profile"]  # no gain is that large
        left += tuple(eager.act(obs, env).values()) != eager.info["base_profile"]
        obs, *_ = env.step(joint)
    assert left > 0  # without the margin the planner does leave the base here


def test_candidate_sets():
    planner = RolloutPolicy(horizon=1, candidates="deviations")
    rows = planner.candidate_set((1, 0, 2, 1, 1), 5)
    assert len(rows) == 11 and tuple(rows[0]) == (1, 0, 2, 1, 1)
    assert len({tuple(r) for r in rows}) == 11
    assert all(np.sum(r != rows[0]) == 1 for r in rows[1:])
    assert len(RolloutPolicy(candidates="auto").candidate_set((1,) * 5, 5)) == 11
    assert len(RolloutPolicy(candidates="auto").candidate_set((1,) * 4, 4)) == 81
    with pytest.raises(ValueError, match="at most N = 8"):
        RolloutPolicy(candidates="all").candidate_set((1,) * 9, 9)


def test_rollout_in_a_batched_engine_world():
    """Through `BatchPolicy` each world's planner copies its own world (`WorldView.snapshot`)."""
    from baselines.batch import BatchPolicy

    batch = batched_env(2, n_threads=1, init_noise=0.05)
    obs, _ = batch.reset(seed=3)
    planners = BatchPolicy("rollout(horizon=2)", 2)
    single = [parallel_env(init_noise=0.05) for _ in range(2)]
    single_obs = [e.reset(seed=3 + k)[0] for k, e in enumerate(single)]
    reference = [RolloutPolicy(horizon=2) for _ in range(2)]
    for _ in range(5):
        actions = planners.act(obs, batch)
        for k in range(2):
            joint = reference[k].act(single_obs[k], single[k])
            assert tuple(actions[k]) == tuple(joint.values())
            single_obs[k], *_ = single[k].step(joint)
        obs, *_ = batch.step(actions)


@pytest.mark.parametrize("settings,match", [
    ({"horizon": -1}, "horizon"), ({"horizon": 2.5}, "horizon"), ({"base": "random"}, "base"),
    ({"candidates": "some"}, "candidates"), ({"formation_weight": -1.0}, "formation_weight"),
    ({"formation_weight": float("nan")}, "formation_weight"), ({"n_threads": 0}, "n_threads"),
])
def test_bad_settings_are_refused(settings, match):
    with pytest.raises(ValueError, match=match):
        RolloutPolicy(**settings)


def test_controllers_candidates_roll_out_each_rule_as_its_own_base():
    """candidates='controllers': candidate k is rule k's decision followed by rule k itself
    (the brute force with that rule's per-world policy as the base)."""
    from baselines import _batch_kernels

    env = parallel_env(init_noise=0.1, scenario="random")
    obs, _ = env.reset(seed=8)
    planner = RolloutPolicy(horizon=3, candidates="controllers", formation_weight=20.0)
    for _ in range(6):
        joint = planner.act(obs, env)
        obs, *_ = env.step(joint)
    from baselines.rollout import controller_decisions

    decisions = controller_decisions(env.game_state(), env.params.Ith)
    candidates = np.array([p for p, _ in decisions])
    rules = np.array([r for _, r in decisions])
    got = planner.evaluate(env, candidates, rules)
    for k, rule in enumerate(rules):
        name = _batch_kernels.RULES[rule]
        expected = brute_force(env, name, 3, candidates[k:k + 1], 20.0)
        assert tuple(candidates[k]) == tuple(make_policy(name).act(obs, env).values())
        assert got[k] == pytest.approx(expected[0], abs=1e-9)


def test_fewer_candidates_than_copies_are_evaluated_alike():
    """'methods' lists 2 to N + 3 candidates from step to step; the copies are kept (the spares
    repeat the first candidate) and each candidate's J is what a planner of exactly that size
    gives."""
    env = parallel_env(init_noise=0.05)
    obs, _ = env.reset(seed=4)
    for _ in range(5):
        obs, *_ = env.step(dict.fromkeys(env.agents, 1))
    planner = RolloutPolicy(horizon=3)
    big = planner.candidate_set((1, 1, 1), 3)
    whole = planner.evaluate(env, big)  # 27 copies built
    small = big[[0, 5, 9]]
    got = planner.evaluate(env, small)
    assert planner._engine.n_worlds == 27 and got.shape == (3,)
    np.testing.assert_array_equal(got, RolloutPolicy(horizon=3).evaluate(env, small))
    np.testing.assert_array_equal(got, whole[[0, 5, 9]])
