"""The env through other RL libraries' own PettingZoo integrations (each skipped when the
library is not installed; `make test` installs TorchRL, CI runs RLlib in its own venv)."""

import numpy as np
import pytest

import gt_tracking_env


def test_torchrl_wrapper_checker_and_rollout_carry_the_infos():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(gt_tracking_env.parallel_env(info_format="flat", max_cycles=60),
                            return_state=True, categorical_actions=True, seed=0)
    check_env_specs(env)
    td = env.rollout(150, break_when_any_done=False)  # two auto-resets
    robots = td["next", "robot"]
    info = robots["info"]
    assert set(info.keys()) == {"cost", "I1", "I2", "I3", "I4", "collisions_robot", "collisions_target",
                                "collisions_obstacle", "collisions_wall", "distance_to_target", "TimeLimit.truncated"}
    np.testing.assert_allclose(info["cost"].numpy(), -robots["reward"].squeeze(-1).numpy(), rtol=1e-6)
    assert info["cost"].shape == (150, 3) and bool(td["next", "truncated"].any())
    assert (info["distance_to_target"] > 0).all() and td["next", "state"].shape == (150, 28)


def torchrl_policy(seed):
    """A seeded random policy for TorchRL rollouts: the same actions for the single env."""
    import torch

    gen = torch.Generator().manual_seed(seed)

    def act(td):
        shape = td["robot", "observation"].shape[:-1]
        td["robot", "action"] = torch.randint(0, 3, shape, generator=gen)
        return td

    return act


def test_native_torchrl_env_checks_and_matches_the_single_env_through_resets():
    """The batched engine as one TorchRL env (batch_size [B]): check_env_specs passes, and each
    world's rollout (observations, rewards, dones, infos, states) is the single env's seeded
    s + k, through two episode ends."""
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from gt_tracking_env.torchrl_env import INFO_KEYS, TargetTrackingTorchRLEnv

    config = dict(scenario="random", n_robots=3, max_cycles=9)
    env = TargetTrackingTorchRLEnv(n_worlds=3, return_state=True, **config)
    check_env_specs(env)
    env.set_seed(5)
    td = env.rollout(20, torchrl_policy(1), break_when_any_done=False)
    assert td.batch_size == (3, 20) and td["next", "done"].squeeze(-1).sum(1).tolist() == [2, 2, 2]
    for k in range(3):
        single = gt_tracking_env.parallel_env(info_format="flat", **config)
        obs, _ = single.reset(seed=5 + k)
        for t in range(20):
            step = td[k, t]
            np.testing.assert_array_equal(step["robot", "observation"].numpy(), np.stack(list(obs.values())))
            np.testing.assert_array_equal(step["state"].numpy(), single.state())
            actions = dict(zip(single.agents, step["robot", "action"].tolist()))
            obs, rewards, terms, truncs, infos = single.step(actions)
            nxt = step["next"]
            np.testing.assert_array_equal(nxt["robot", "observation"].numpy(), np.stack(list(obs.values())))
            np.testing.assert_allclose(nxt["robot", "reward"].squeeze(-1).numpy(), list(rewards.values()), rtol=1e-6)
            np.testing.assert_array_equal(nxt["state"].numpy(), single.state())
            for key in INFO_KEYS:
                np.testing.assert_allclose(nxt["robot", "info", key].numpy(),
                                           [infos[a][key] for a in single.possible_agents], rtol=1e-6)
            assert bool(nxt["truncated"]) == any(truncs.values()) and bool(nxt["terminated"]) == any(terms.values())
            if not single.agents:
                obs, _ = single.reset()  # the single env's next episode continues its generator


def test_native_torchrl_env_restarts_a_running_world_on_request():
    pytest.importorskip("torchrl")
    import torch
    from torchrl.envs.utils import step_mdp

    from gt_tracking_env.torchrl_env import TargetTrackingTorchRLEnv

    env = TargetTrackingTorchRLEnv(n_worlds=2, seed=0, max_cycles=50)
    td = env.reset()
    for _ in range(3):
        td = step_mdp(env.rand_step(td))
    running = env.engine.game_state(1)
    env.reset(td.set("_reset", torch.tensor([[True], [False]])))
    now = env.engine.game_state(1)  # untouched
    np.testing.assert_array_equal(now.positions, running.positions)
    np.testing.assert_array_equal(now.prev_positions, running.prev_positions)
    restarted = env.engine.game_state(0)
    np.testing.assert_array_equal(restarted.positions, restarted.prev_positions)  # at a start
    assert not np.array_equal(running.positions, running.prev_positions)


def test_benchmarl_task_runs_mappo_on_the_native_env(tmp_path):
    """Where BenchMARL 1.5 is installed (its own venv: it pins torchrl < 0.12, CI does not
    build it; docs/recipes/benchmarl_native.py is the hand-run comparison)."""
    pytest.importorskip("benchmarl")
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from gt_tracking_env.benchmarl_task import TrackingTask

    task = TrackingTask.TRACKING.get_task({"scenario": "random", "n_robots": 3, "max_cycles": 30})
    env = task.get_env_fun(num_envs=4, continuous_actions=False, seed=0, device="cpu")()
    assert env.batch_size == (4,) and task.group_map(env) == {"robot": ["robot_0", "robot_1", "robot_2"]}
    assert "state" in task.state_spec(env).keys() and ("robot", "observation") in task.observation_spec(env).keys(True)
    with pytest.raises(ValueError, match="discrete"):
        task.get_env_fun(num_envs=4, continuous_actions=True, seed=0, device="cpu")
    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = "cpu"
    config.max_n_frames = config.on_policy_collected_frames_per_batch = 120
    config.on_policy_n_envs_per_worker, config.on_policy_minibatch_size = 4, 60
    config.evaluation, config.loggers, config.render, config.checkpoint_at_end = False, [], False, False
    config.save_folder = str(tmp_path)
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
                            critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=config)
    experiment.run()
    assert experiment.total_frames == 120
