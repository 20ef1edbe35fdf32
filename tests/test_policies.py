"""Every baseline policy drives the env through the shared protocol, deterministically."""

import numpy as np
import pytest

import gt_tracking_env
from baselines import equilibria as eq
from baselines.policies import (
    POLICIES,
    NashPolicy,
    Policy,
    StackelbergPolicy,
    SwitchingPolicy,
    make_policy,
    messages_for,
)
from gt_tracking_env.model import cost_tensor

STEPS = 300


def drive(name, seed=0, steps=STEPS, **config):
    env = gt_tracking_env.parallel_env(init_noise=0.03, **config)
    obs, _ = env.reset(seed=seed)
    policy = make_policy(name)
    policy.reset(seed=seed)
    actions, infos = [], []
    for _ in range(steps):
        act = policy.act(obs, env)
        actions.append([act[a] for a in env.possible_agents])
        infos.append(dict(policy.info))
        obs, *_ = env.step(act)
    return np.array(actions), infos, policy, env


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_policy_drives_paper_scenario_deterministically(name):
    a1, i1, policy, env = drive(name)
    a2, _, _, _ = drive(name)
    assert isinstance(policy, Policy)
    np.testing.assert_array_equal(a1, a2)
    assert a1.shape == (STEPS, 3) and set(np.unique(a1)) <= {0, 1, 2}
    for info in i1:
        assert {"mode", "leader", "messages", "regret", "costs", "decision_time"} <= set(info)
        assert info["decision_time"] >= 0


def test_game_policies_match_equilibria_on_the_env_state():
    env = gt_tracking_env.parallel_env(init_noise=0.03)
    obs, _ = env.reset(seed=3)
    for _ in range(50):
        obs, *_ = env.step(NashPolicy().act(obs, env))
    c = cost_tensor(env.game_state())
    nash, stack, sw = NashPolicy(), StackelbergPolicy(), SwitchingPolicy()
    assert tuple(nash.act(obs, env).values()) == eq.nash_decision(c)
    assert tuple(stack.act(obs, env).values()) == eq.always_stackelberg_details(c).profile
    assert tuple(sw.act(obs, env).values()) == eq.switching_details(c, 7.96).profile
    assert nash.info["costs"] == pytest.approx(c[(slice(None),) + eq.nash_decision(c)].tolist())


def test_communication_accounting():
    _, infos, policy, _ = drive("switching", steps=200)
    modes = [i["mode"] for i in infos]
    assert policy.stackelberg_steps == modes.count("stackelberg")
    assert policy.messages == 4 * modes.count("stackelberg")  # N + 1 = 4 per Stackelberg step
    assert all(i["messages"] == (4 if i["mode"] == "stackelberg" else 0) for i in infos)
    assert all((i["leader"] is None) == (i["mode"] == "nash") for i in infos)
    _, infos, nash, _ = drive("nash", steps=50)
    assert nash.messages == 0 and all(i["mode"] == "nash" for i in infos)
    _, infos, stack, _ = drive("stackelberg", steps=50)
    assert stack.messages == 50 * 4 and stack.stackelberg_steps == 50
    assert messages_for("stackelberg", 6) == 7 and messages_for("nash", 6) == 0


def test_switching_threshold_extremes():
    a_low, _, low, _ = drive("nash", steps=100)
    env = gt_tracking_env.parallel_env(init_noise=0.03)
    obs, _ = env.reset(seed=0)
    never, always = SwitchingPolicy(threshold=1e9), SwitchingPolicy(threshold=-1e9)
    for _ in range(30):
        a = never.act(obs, env)
        assert never.info["mode"] == "nash"
        always.act(obs, env)
        assert always.info["mode"] == "stackelberg"
        obs, *_ = env.step(a)


def test_policy_reset_clears_counters_and_random_is_seeded():
    _, _, policy, env = drive("switching", steps=20)
    policy.reset()
    assert policy.messages == 0 and policy.stackelberg_steps == 0
    r1, _, _, _ = drive("random", seed=1, steps=30)
    r2, _, _, _ = drive("random", seed=2, steps=30)
    assert not np.array_equal(r1, r2)


def test_bad_policy_arguments():
    with pytest.raises(ValueError, match=r"unknown policy 'nosh'.*nash"):
        make_policy("nosh")
    with pytest.raises(ValueError, match=r"threshold.*nan"):
        SwitchingPolicy(threshold=float("nan"))


@pytest.mark.parametrize("n", [1, 2, 6])
def test_game_policies_work_for_other_team_sizes(n):
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=n)
    obs, _ = env.reset(seed=0)
    for name in ("nash", "stackelberg", "switching", "team_optimum"):
        policy = make_policy(name)
        act = policy.act(obs, env)
        assert sorted(act) == env.possible_agents
        assert len(policy.info["costs"]) == n


def test_switching_threshold_defaults_to_the_env_params():
    assert SwitchingPolicy().threshold is None
    for ith, mode in ((1e9, "nash"), (-1e9, "stackelberg")):
        env = gt_tracking_env.parallel_env(init_noise=0.03, params={"Ith": ith})
        obs, _ = env.reset(seed=0)
        policy = SwitchingPolicy()
        for _ in range(20):
            obs, *_ = env.step(policy.act(obs, env))
            assert policy.info["mode"] == mode
    env = gt_tracking_env.parallel_env(params={"Ith": 1e9})
    obs, _ = env.reset(seed=0)
    explicit = SwitchingPolicy(threshold=-1e9)
    explicit.act(obs, env)
    assert explicit.info["mode"] == "stackelberg"  # an explicit threshold wins


def test_policy_settings_by_name_and_the_paper_readings():
    p = make_policy("switching(leader_from=realised,follower_ties=eq23,threshold=-1e9)")
    assert (p.name, p.leader_from, p.follower_ties, p.threshold) == (
        "switching(leader_from=realised,follower_ties=eq23,threshold=-1e9)", "realised", "eq23", -1e9)
    for bad, match in (("switching(colour=red)", "colour"), ("switching(leader_from=robot)", "leader_from"),
                       ("stackelberg(follower_ties=mine)", "follower_ties"), ("switching(x)", "key=value")):
        with pytest.raises(ValueError, match=match):
            make_policy(bad)
    env = gt_tracking_env.parallel_env(init_noise=0.03)
    obs, _ = env.reset(seed=2)
    for _ in range(40):
        obs, *_ = env.step(NashPolicy().act(obs, env))
    from gt_tracking_env.model import realised_costs

    realised = StackelbergPolicy(leader_from="realised")
    realised.act(obs, env)
    assert realised.info["leader"] == int(np.argmax(realised_costs(env.game_state())))
    c = cost_tensor(env.game_state())
    tie = StackelbergPolicy(follower_ties="eq23")
    tie.act(obs, env)
    leader = eq.leader_of(eq.nash_details(c))
    assert tie.info["profile"] == eq.stackelberg_decision(c, leader, "eq23")


def test_policy_settings_keep_integers_and_refuse_a_key_given_twice():
    first, second = make_policy("random(seed=3)"), make_policy("random(seed=3)")
    assert first.rng.integers(0, 3, 20).tolist() == second.rng.integers(0, 3, 20).tolist()
    assert make_policy("switching(threshold=8)").threshold == 8.0
    with pytest.raises(ValueError, match="setting 'threshold' given twice"):
        make_policy("switching(threshold=1,threshold=2)")
