"""The game view of any policy's play (`gt_tracking_harness.game_view`): the played joint
action's regret against its definition, and its agreement with the Nash and switching
decisions, the same in the single env and the batched engine."""

import numpy as np
import pytest

import gt_tracking_env
from baselines import equilibria
from baselines.batch import joint_action_regrets
from gt_tracking_env import EnvConfig, model
from gt_tracking_harness.episodes import EpisodeSpec, run_batched, run_episode
from gt_tracking_harness.game_view import GameView


def regret_reference(state, profile):
    """ρ(d) by its definition: each robot's cost for each of its actions, the others held."""
    c = model.deviation_costs(state, profile)
    return max(c[i, d] - c[i].min() for i, d in enumerate(profile))


@pytest.mark.parametrize("n", [3, 5, 12])
def test_joint_action_regrets_equal_the_definition(n):
    """Random profiles in worlds driven into each other (contacts), and the Nash decision
    itself (regret 0 at a pure equilibrium)."""
    batch = gt_tracking_env.batched_env(3, scenario="random", n_robots=n, init_noise=0.05)
    batch.reset(seed=n)
    rng = np.random.default_rng(n)
    view = GameView(3)
    for step in range(40):
        d = rng.integers(0, 3, size=(3, n))
        regrets = joint_action_regrets(batch, d)
        seen = view.observe(batch, d, np.arange(3))  # one compiled pass up to N = 8
        for w in range(3):
            assert regrets[w] == regret_reference(batch.game_state(w), d[w]), (step, w)
            assert seen["regret"][w] == regrets[w], (step, w)
        batch.step(np.zeros((3, n), dtype=np.int64) if step < 20 else d)  # all turning one way, then random
    if n <= 8:
        nash = np.array([equilibria.nash_details(model.cost_tensor(batch.game_state(w))).profile for w in range(3)])
        assert (joint_action_regrets(batch, nash) == 0.0).all()
    assert np.isnan(joint_action_regrets(batch, d, worlds=[1])[[0, 2]]).all()
    batch.close()


@pytest.mark.parametrize("bad", [np.full((2, 3), 3), np.ones((2, 4), dtype=int), np.full((2, 3), 1.0)])
def test_bad_profiles_are_refused(bad):
    batch = gt_tracking_env.batched_env(2)
    batch.reset(seed=0)
    with pytest.raises(ValueError, match=r"profiles must be actions in 0\.\.2 of shape \(2, 3\)"):
        joint_action_regrets(batch, bad)
    batch.close()


@pytest.mark.parametrize("n,steps", [(4, 400), (10, 120)])
def test_the_view_of_each_policy_in_both_paths(n, steps):
    """The controllers' own view (Nash: regret 0, all its decisions Nash's; switching: all
    its decisions switching's), a policy that never plays them (straight), and the same rows
    from the single env and the batched engine; exhaustive (N = 4) and searched (N = 10)."""
    env = EnvConfig(scenario="random", n_robots=n, max_cycles=steps)
    rows = {}
    for policy in ("nash", "switching", "straight"):
        specs = [EpisodeSpec(policy, f"seed-{k}", k, 0.05, env) for k in (0, 1)]
        single = [run_episode(s).metrics for s in specs]
        batched = [r.metrics for r in run_batched(specs)]
        for key in ("regret_mean", "nash_agreement", "switching_agreement"):
            assert [r[key] for r in single] == [r[key] for r in batched], (policy, key)
        rows[policy] = single
    assert all(r["regret_mean"] == 0.0 and r["nash_agreement"] == 1.0 for r in rows["nash"])
    assert all(r["switching_agreement"] == 1.0 for r in rows["switching"])
    # switching plays Stackelberg on some steps, where at N = 4 its decision differs from Nash's
    assert all(r["stackelberg_steps"] > 0 for r in rows["switching"])
    assert n > 4 or any(r["nash_agreement"] < 1.0 for r in rows["switching"])
    assert all(r["regret_mean"] > 0 and r["nash_agreement"] == 0.0 for r in rows["straight"])
