"""A saved PPO model behind the policy protocol (skipped without the train extra)."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gt_tracking_env  # noqa: E402
from experiments.vector import ParallelEnvVec  # noqa: E402


def make(max_cycles=5):
    return lambda: gt_tracking_env.parallel_env(max_cycles=max_cycles, init_noise=0.02)


def test_ppo_runs_and_learned_policy_acts(tmp_path):
    from stable_baselines3 import PPO

    from baselines.learned import LearnedPolicy

    venv = ParallelEnvVec([make(50)])
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=48, n_epochs=1, verbose=0, device="cpu")
    model.learn(total_timesteps=96)
    path = tmp_path / "m.zip"
    model.save(path)
    policy = LearnedPolicy.load(path)
    env = gt_tracking_env.parallel_env(max_cycles=20)
    obs, _ = env.reset(seed=0)
    while env.agents:
        act = policy.act(obs, env)
        assert set(act.values()) <= {0, 1, 2}
        obs, *_ = env.step(act)
    with pytest.raises(ValueError, match="does not match"):
        bigger = gt_tracking_env.parallel_env(n_robots=4)
        o, _ = bigger.reset(seed=0)
        policy.act(o, bigger)
    bad = tmp_path / "bad.zip"
    bad.write_text("not a zip")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 PPO zip"):
        LearnedPolicy.load(bad)
    with pytest.raises(ValueError, match="does not exist"):
        LearnedPolicy.load(tmp_path / "missing.zip")
