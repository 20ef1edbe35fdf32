"""Environment behaviour: determinism, pickling, observations, rewards, episode end, rendering."""

import math
import pickle

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env import model
from gt_tracking_env.params import Params


def rollout(env, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    trace = [np.concatenate([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: int(x) for a, x in zip(env.agents, rng.integers(0, 3, len(env.agents)))}
        obs, rew, term, trunc, info = env.step(acts)
        trace.append(np.concatenate([obs[a] for a in env.possible_agents] + [list(rew.values())]))
    return np.array(trace[0]), np.array(trace[1:]), env.game_state()


@pytest.mark.parametrize(
    "config",
    [
        {"scenario": "paper", "init_noise": 0.05},
        {"scenario": "random", "n_robots": 4, "init_noise": 0.02},
        {"scenario": "random", "n_robots": 7, "n_obstacles": 5},
    ],
)
def test_same_seed_identical_multistep_rollouts(config):
    a0, a, sa = rollout(gt_tracking_env.parallel_env(**config), seed=42, steps=500)
    b0, b, sb = rollout(gt_tracking_env.parallel_env(**config), seed=42, steps=500)
    assert len(a) == 500
    np.testing.assert_array_equal(a0, b0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa.positions, sb.positions)
    c0, _, _ = rollout(gt_tracking_env.parallel_env(**config), seed=43, steps=0)
    assert not np.array_equal(a0, c0)


def test_reset_reseeds_same_env_and_unseeded_reset_continues_stream():
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=3)
    first = env.reset(seed=5)[0]["robot_0"]
    second = env.reset()[0]["robot_0"]
    again = env.reset(seed=5)[0]["robot_0"]
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, second)


def test_pickle_round_trip():
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=3, init_noise=0.02, max_cycles=50)
    clone = pickle.loads(pickle.dumps(env))
    assert isinstance(clone, gt_tracking_env.TargetTrackingEnv)
    a0, a, _ = rollout(env, seed=3, steps=60)
    b0, b, _ = rollout(clone, seed=3, steps=60)
    np.testing.assert_array_equal(a, b)
    assert len(a) == 50  # max_cycles survived pickling


def test_reward_is_negative_realised_cost_and_infos():
    env = gt_tracking_env.parallel_env()
    env.reset(seed=0)
    _, rew, _, _, info = env.step({a: 1 for a in env.agents})
    s = env.game_state()
    costs = model.realised_costs(s)
    for i, a in enumerate(env.possible_agents):
        assert rew[a] == pytest.approx(-costs[i])
        terms = info[a]["cost_terms"]
        assert set(terms) == {"I1", "I2", "I3", "I4"}
        assert info[a]["cost"] == pytest.approx(1.8 * terms["I1"] + 7 * terms["I2"] + 11 * terms["I3"] + 2 * terms["I4"])
        assert set(info[a]["collisions"]) == {"robot", "target", "obstacle", "wall"}
        assert info[a]["distance_to_target"] == pytest.approx(np.linalg.norm(s.positions[i] - s.target))
        assert info[a]["TimeLimit.truncated"] is False


def test_game_state_fields_match_spec():
    env = gt_tracking_env.parallel_env(n_robots=4, scenario="random")
    env.reset(seed=1)
    s0 = env.game_state()
    np.testing.assert_array_equal(s0.prev_positions, s0.positions)  # at reset previous = current
    np.testing.assert_array_equal(s0.prev_v, 0.0)
    np.testing.assert_array_equal(s0.prev_omega, 0.0)
    env.step({a: 0 for a in env.agents})
    s1 = env.game_state()
    np.testing.assert_array_equal(s1.prev_positions, s0.positions)
    np.testing.assert_array_equal(s1.prev_target, s0.target)
    np.testing.assert_allclose(s1.prev_omega, -math.pi / 6)
    assert s1.positions.shape == (4, 2) and s1.headings.shape == (4,) and s1.obstacles.shape == (2, 2)
    assert s1.formation_offsets.shape == (4, 2)
    np.testing.assert_allclose(s1.iref3, [0, 0.04, 0.04, 0.04])
    assert isinstance(s1.params, Params) and isinstance(s1.target_heading, float)


@pytest.mark.slow
def test_paper_scenario_terminates_at_route_end_with_finite_values():
    env = gt_tracking_env.parallel_env()
    obs, _ = env.reset(seed=0)
    space = env.observation_space("robot_0")
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        obs, rew, term, trunc, info = env.step({a: int(rng.integers(3)) for a in env.agents})
        steps += 1
        for a in obs:
            assert space.contains(obs[a]), (steps, a, obs[a])
            assert math.isfinite(rew[a])
        assert env.state_space.contains(env.state())
    assert all(term.values()) and not any(trunc.values())
    assert steps == math.ceil(env.scenario.route_length / (0.017 * 0.1))
    assert env.agents == []


def test_truncation_flags_and_time_limit_info():
    env = gt_tracking_env.parallel_env(max_cycles=7)
    env.reset(seed=0)
    for k in range(7):
        _, _, term, trunc, info = env.step({a: 1 for a in env.agents})
    assert all(trunc.values()) and not any(term.values())
    assert all(i["TimeLimit.truncated"] for i in info.values())
    assert env.agents == []


def test_formation_config_variants():
    env = gt_tracking_env.parallel_env(formation=1.0)
    assert np.linalg.norm(env.formation_offsets, axis=1) == pytest.approx([1.0] * 3)
    offsets = np.array([[-0.8, 0.0], [0.0, 0.8], [0.0, -0.8]])
    env = gt_tracking_env.parallel_env(formation=offsets)
    env.reset(seed=0)
    s = env.game_state()
    np.testing.assert_allclose(s.positions, model.formation_slots(s.target, s.target_heading, offsets))


def test_rgb_array_and_idempotent_close():
    env = gt_tracking_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: 1 for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something was drawn
    env.close()
    env.close()


def test_human_render_headless():
    env = gt_tracking_env.parallel_env(render_mode="human")
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    assert env.render() is None
    env.close()
    env.close()


def test_spaces_identical_across_scenarios():
    # a policy trained on random scenarios must run on the paper scenario
    paper, rand = gt_tracking_env.parallel_env(), gt_tracking_env.parallel_env(scenario="random")
    assert paper.observation_space("robot_0") == rand.observation_space("robot_0")


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_copies_continue_the_episode_exactly(how):
    import copy

    env = gt_tracking_env.parallel_env(scenario="random", n_robots=6, n_obstacles=8, formation=0.2, max_cycles=900)
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    contacts = 0
    for _ in range(300):  # random turns: contacts under way when the copy is made
        _, _, _, _, info = env.step({a: int(rng.integers(3)) for a in env.agents})
        contacts += sum(sum(i["collisions"].values()) for i in info.values())
    assert contacts > 0
    clone = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    assert clone.agents == env.agents
    steps = 0
    while env.agents:
        actions = {a: int(rng.integers(3)) for a in env.agents}
        a, b = env.step(actions), clone.step(actions)
        for x, y in zip(a[0].values(), b[0].values()):
            np.testing.assert_array_equal(x, y)
        assert a[1:] == b[1:]  # rewards, terminations, truncations and infos (contacts) alike
        steps += 1
    assert steps == 600 and clone.agents == []
    np.testing.assert_array_equal(env.game_state().positions, clone.game_state().positions)
    assert env.reset(seed=9)[0]["robot_0"].tolist() == clone.reset(seed=9)[0]["robot_0"].tolist()
