"""A saved PPO model behind the policy protocol (skipped without the train extra)."""

import pytest

pytest.importorskip("stable_baselines3")

import gt_tracking_env  # noqa: E402
from gt_tracking_harness.vector import ParallelEnvVec  # noqa: E402


def make(max_cycles=5):
    return lambda: gt_tracking_env.parallel_env(max_cycles=max_cycles, init_noise=0.02)


def test_ppo_runs_and_learned_policy_acts(tmp_path):
    from stable_baselines3 import PPO
    from gt_tracking_harness.training import without_log_folder

    from baselines.learned import LearnedPolicy

    venv = ParallelEnvVec([make(50)])
    model = without_log_folder(PPO("MlpPolicy", venv, n_steps=32, batch_size=48, n_epochs=1, verbose=0, device="cpu"))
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


def _zip_with(path, data: dict, files: dict[str, bytes]):
    import json
    import zipfile

    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        for name, content in files.items():
            z.writestr(name, content)
    return path


def _trained_zip(tmp_path):
    from stable_baselines3 import PPO
    from gt_tracking_harness.training import without_log_folder

    model = without_log_folder(PPO("MlpPolicy", ParallelEnvVec([make(20)]), n_steps=16, batch_size=48, n_epochs=1, device="cpu"))
    model.save(tmp_path / "good.zip")
    return tmp_path / "good.zip"


def test_loading_a_crafted_zip_runs_no_code_from_it(tmp_path):
    import base64
    import json
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    import cloudpickle

    from baselines.learned import LearnedPolicy

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (exec, (f"open({str(marker)!r}, 'w').write('x')",))

    payload = {":type:": "<class 'x'>", ":serialized:": base64.b64encode(cloudpickle.dumps(Evil())).decode()}
    good = _trained_zip(tmp_path)
    with zipfile.ZipFile(good) as z:
        data = json.loads(z.read("data"))
        files = {n: z.read(n) for n in z.namelist() if n != "data"}
    for key in ("lr_schedule", "clip_range", "observation_space", "policy_class", "_last_obs", "evil"):
        data[key] = {**(data.get(key) or {}), **payload}
    evil = _zip_with(tmp_path / "evil.zip", data, files)
    policy = LearnedPolicy.load(evil)  # loads: the weights are fine, the pickles are never opened
    env = gt_tracking_env.parallel_env(max_cycles=5)
    obs, _ = env.reset(seed=0)
    policy.act(obs, env)
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, str(root / "scripts" / "evaluate_baselines.py"), "--ppo", str(evil),
                    "--policies", "straight", "--seeds", "0", "--no-canonical", "--max-cycles", "10",
                    "--workers", "1", "--no-figures", "--quiet", "--out", str(tmp_path / "out")],
                   check=True, timeout=300, capture_output=True)
    assert not marker.exists()
    data["policy_kwargs"] = payload  # a network only pickle can describe: refused, not unpickled
    with pytest.raises(ValueError, match="unpickling them, which is refused"):
        LearnedPolicy.load(_zip_with(tmp_path / "evil2.zip", data, files))
    assert not marker.exists()
    from stable_baselines3 import PPO

    try:  # the zip is truly hostile: SB3's own loader runs its payload
        PPO.load(evil, device="cpu")
    except Exception:
        pass
    assert marker.exists()


@pytest.mark.parametrize("damage", ["truncated policy.pth", "no policy.pth", "not json", "wrong weights"])
def test_damaged_models_are_value_errors(tmp_path, damage):
    import json
    import zipfile

    from baselines.learned import LearnedPolicy

    good = _trained_zip(tmp_path)
    with zipfile.ZipFile(good) as z:
        data = json.loads(z.read("data"))
        files = {n: z.read(n) for n in z.namelist() if n != "data"}
    if damage == "truncated policy.pth":
        files["policy.pth"] = files["policy.pth"][:100]
    elif damage == "no policy.pth":
        del files["policy.pth"]
    elif damage == "wrong weights":
        data["policy_kwargs"] = {"net_arch": [8]}
    path = _zip_with(tmp_path / "bad.zip", data, files)
    if damage == "not json":
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("data", "{not json")
            z.writestr("policy.pth", files["policy.pth"])
    with pytest.raises(ValueError, match="not a Stable-Baselines3 PPO zip we can load"):
        LearnedPolicy.load(path)


def test_the_loaded_network_acts_as_sb3_predict_does(tmp_path):
    """`act_worlds` runs the loaded network's forward pass itself (no `predict`): the same
    actions as `predict`, deterministic and sampled (same torch seed), and no optimizer built
    (building one imports torch._dynamo)."""
    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from gt_tracking_harness.training import without_log_folder

    from baselines.learned import LearnedPolicy

    venv = ParallelEnvVec([make(50)])
    model = without_log_folder(PPO("MlpPolicy", venv, n_steps=32, batch_size=48, n_epochs=1, verbose=0, device="cpu"))
    model.learn(total_timesteps=96)
    model.save(tmp_path / "m.zip")
    obs = np.random.default_rng(0).normal(0, 2, (500, venv.observation_space.shape[0])).astype(np.float32)
    for deterministic in (True, False):
        policy = LearnedPolicy.load(tmp_path / "m.zip", deterministic=deterministic)
        assert policy.model.optimizer is None or not isinstance(policy.model.optimizer, torch.optim.Optimizer)
        torch.manual_seed(3)
        mine = policy.act_worlds(obs)
        torch.manual_seed(3)
        theirs, _ = policy.model.predict(obs, deterministic=deterministic)
        assert mine.tolist() == theirs.ravel().tolist()
        assert len(set(mine.tolist())) > 1  # the observations reach more than one action
