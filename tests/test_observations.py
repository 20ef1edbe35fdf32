"""Observations: the layout, values worked out by hand, and the compiled builder against its
plain-loop definition (`observations_reference`)."""

import math

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env.observations import observations_reference


def test_observation_layout_slices_and_values():
    env = gt_tracking_env.parallel_env(n_robots=3)
    layout = env.observation_layout
    sl = layout.slices
    assert sl["heading"].start == 0 and sl["obstacle_mask"].stop == layout.size
    assert layout.size == env.observation_space("robot_0").shape[0] == 13 + 2 * 2 + 3 * 4
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, *_ = env.step({a: 2 for a in env.agents})
    s = env.game_state()
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent]
        th = s.headings[i]
        rot = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
        np.testing.assert_allclose(o[sl["heading"]], [math.cos(th), math.sin(th)], atol=1e-6)
        np.testing.assert_allclose(o[sl["target"]], rot @ (s.target - s.positions[i]), atol=1e-6)
        others = [j for j in range(3) if j != i]
        np.testing.assert_allclose(
            o[sl["robots"]], np.concatenate([rot @ (s.positions[j] - s.positions[i]) for j in others]), atol=1e-6
        )
        d = np.linalg.norm(s.obstacles - s.positions[i], axis=1)
        nearest = s.obstacles[np.argsort(d)[0]]
        np.testing.assert_allclose(o[sl["obstacles"]][:2], rot @ (nearest - s.positions[i]), atol=1e-5)
        np.testing.assert_array_equal(o[sl["obstacle_mask"]], [1, 1, 0, 0])  # 2 of K=4
        np.testing.assert_allclose(o[sl["prev_command"]], [s.prev_v[i] / 0.023, 1.0], atol=1e-6)
        assert o.dtype == np.float32


OPTIONS = [{}, {"observation": "team"}, {"observe_robots": 2}, {"observe_robots": 6, "observation": "team"},
           {"observe_robots": 0}]


@pytest.mark.parametrize("options", OPTIONS, ids=[str(o) for o in OPTIONS])
@pytest.mark.parametrize("n_robots, n_obstacles", [(1, 0), (4, 6), (5, 3)])
def test_observations_equal_their_definition(n_robots, n_obstacles, options):
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=n_robots, n_obstacles=n_obstacles,
                                       init_noise=0.05, obs_obstacles=4, **options)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
    expected = observations_reference(env.game_state(), env.observation_layout)
    for i, agent in enumerate(env.possible_agents):
        np.testing.assert_allclose(obs[agent], expected[i], atol=2e-6)
        assert obs[agent].dtype == np.float32
        assert env.observation_space(agent).contains(obs[agent])


def test_nearest_robots_order_ties_and_mask():
    """Robots 1 and 2 exactly as far from robot 0 (a crafted state, headings 0): robot 0 sees
    robot 1 first (the lower index); with k = 3 > N − 1 the last place is padding. The compiled
    builder and the definition agree."""
    import dataclasses

    from gt_tracking_env.observations import ObservationLayout, build_observations

    env = gt_tracking_env.parallel_env()
    env.reset(seed=0)
    base = env.game_state()
    positions = base.target + np.array([[0.0, 0.0], [0.0, 0.5], [0.0, -0.5]]) + [2.0, 0.0]
    state = dataclasses.replace(base, positions=positions, prev_positions=positions, headings=np.zeros(3))
    layout = ObservationLayout(3, 4, k_robots=3, robot_state=True)
    sl = layout.slices
    for obs in (build_observations(state, layout), observations_reference(state, layout)):
        np.testing.assert_allclose(obs[0, sl["robots"]], [0.0, 0.5, 0.0, -0.5, 0.0, 0.0], atol=1e-6)
        np.testing.assert_array_equal(obs[0, sl["robot_mask"]], [1, 1, 0])
        np.testing.assert_allclose(obs[0, sl["robot_headings"]], [1, 0, 1, 0, 0, 0], atol=1e-6)
        np.testing.assert_allclose(obs[1, sl["robots"]][:4], [0.0, -0.5, 0.0, -1.0], atol=1e-6)  # 0 then 2
    np.testing.assert_array_equal(build_observations(state, layout), observations_reference(state, layout))


def test_robot_state_after_different_turns():
    env = gt_tracking_env.parallel_env(observation="team")
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step({"robot_0": 0, "robot_1": 2, "robot_2": 1})
    s, sl = env.game_state(), env.observation_layout.slices
    o = obs["robot_0"]
    dh = s.headings[[1, 2]] - s.headings[0]
    np.testing.assert_allclose(o[sl["robot_headings"]], np.stack([np.cos(dh), np.sin(dh)], 1).ravel(), atol=1e-6)
    expected = np.stack([s.prev_v[[1, 2]] / s.params.vmax, s.prev_omega[[1, 2]] / (math.pi / 6)], 1).ravel()
    np.testing.assert_allclose(o[sl["robot_commands"]], expected, atol=1e-6)
    np.testing.assert_allclose(o[sl["robot_commands"]][1::2], [1.0, 0.0], atol=1e-6)  # robot 1 turns left, 2 straight


def test_nearest_robots_make_the_observation_size_independent_of_n():
    sizes = {gt_tracking_env.parallel_env(scenario="random", n_robots=n, observe_robots=4).observation_space("robot_0").shape
             for n in (2, 3, 8, 16)}
    assert len(sizes) == 1


@pytest.mark.parametrize("key,value", [("observe_robots", -1), ("observe_robots", 65), ("observe_robots", 1.5),
                                       ("observe_robots", True), ("observation", True), ("observation", "Team"),
                                       ("observation", "global")])
def test_bad_observation_options(key, value):
    with pytest.raises(ValueError, match=rf"{key} must be .*got {value!r}"):
        gt_tracking_env.parallel_env(**{key: value})


def test_a_stored_config_with_the_old_observation_keys_loads_in_todays_names():
    """Result sets and run folders written before the rename (obs_robots, obs_robot_state)
    still load; the old and the new name for one key at once keep the new."""
    from gt_tracking_env import EnvConfig

    old = {**EnvConfig().to_dict(), "obs_robots": 3, "obs_robot_state": True}
    del old["observe_robots"], old["observation"]
    config = EnvConfig.from_dict(old)
    assert (config.observe_robots, config.observation) == (3, "team")
    assert EnvConfig.from_dict({**old, "obs_robot_state": False}).observation == "local"
    with pytest.raises(ValueError, match="obs_robot_state must be true or false, got 'yes'"):
        EnvConfig.from_dict({**old, "obs_robot_state": "yes"})
