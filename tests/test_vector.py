"""The SB3 VecEnv adapter (skipped without the train extra)."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gt_tracking_env  # noqa: E402
from gt_tracking_env.vector import ParallelEnvVec  # noqa: E402


def make(max_cycles=5):
    return lambda: gt_tracking_env.parallel_env(max_cycles=max_cycles, init_noise=0.02)


def test_slots_and_truncation_passed_as_truncation():
    venv = ParallelEnvVec([make(), make()])
    assert venv.num_envs == 6
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (6, 29) and obs.dtype == np.float32
    for k in range(5):
        obs, rew, done, infos = venv.step(np.ones(6, dtype=int))
    assert done.all() and rew.shape == (6,)
    assert all(i["TimeLimit.truncated"] is True for i in infos)
    assert all(i["terminal_observation"].shape == (29,) for i in infos)
    assert not np.array_equal(obs, np.stack([i["terminal_observation"] for i in infos]))  # reset happened


def test_seeding_reproducible_and_copies_differ():
    a = ParallelEnvVec([make(), make()])
    b = ParallelEnvVec([make(), make()])
    a.seed(7)
    b.seed(7)
    oa, ob = a.reset(), b.reset()
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa[:3], oa[3:])  # copy 1 seeded 7, copy 2 seeded 10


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


def test_evaluation_script_with_ppo_model(tmp_path):
    import csv
    import subprocess
    import sys
    from pathlib import Path

    from stable_baselines3 import PPO

    root = Path(__file__).resolve().parents[1]
    venv = ParallelEnvVec([lambda: gt_tracking_env.parallel_env(scenario="random", max_cycles=40)])
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=48, n_epochs=1, verbose=0, device="cpu")
    model.learn(total_timesteps=64)
    model.save(tmp_path / "m.zip")
    script = [sys.executable, str(root / "scripts" / "evaluate_baselines.py"), "--ppo", str(tmp_path / "m.zip")]
    subprocess.run(script + ["--policies", "nash", "--seeds", "0", "--max-cycles", "40", "--workers", "2",
                             "--no-figures", "--quiet", "--out", str(tmp_path / "out")], check=True, timeout=300)
    rows = list(csv.DictReader(open(tmp_path / "out" / "metrics.csv")))
    assert {r["policy"] for r in rows} == {"nash", f"ppo:{tmp_path / 'm.zip'}"}
    res = subprocess.run(script + ["--n-robots", "4", "--quiet"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "does not match" in res.stderr and len(res.stderr.strip().splitlines()) == 1
