"""RLlib (Ray) as the scale-out path: scripts/train_rllib.py trains, checkpoints, resumes, and its
checkpoint joins the evaluation through RLlibPolicy (skipped without ray[rllib]; `make
test-rllib` runs it in its own venv, where Ray's gymnasium 1.2.2 is installed)."""

import csv
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import gt_tracking_env  # noqa: E402
from baselines.learned import RLLIB_MODULE_STATE, RLlibPolicy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # Ray starts in subprocesses
TINY = ["--train-batch-size", "200", "--batch-size", "200", "--n-epochs", "1", "--eval-every", "1",
        "--checkpoint-every", "1", "--eval-max-cycles", "40", "--max-cycles", "100", "--no-progress",
        "--num-cpus", "2"]


# a cluster address where nothing runs, as a stale `ray start` leaves one: the scripts without
# --address must start their own Ray and not join it (ray.init() alone joins, or fails on num_cpus)
NO_CLUSTER = {**os.environ, "RAY_ADDRESS": "127.0.0.1:9"}


def script(name, *args, check=True):
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / name), *args], capture_output=True, text=True,
                         timeout=600, cwd=ROOT, env=NO_CLUSTER)
    if check:
        assert res.returncode == 0, f"{name} exited with {res.returncode}:\n{res.stderr[-3000:]}"
    return res


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rllib") / "run"
    res = script("train_rllib.py", "--out", str(out), "--iterations", "2", "--num-env-runners", "1",
                 "--num-envs-per-env-runner", "2", *TINY)
    assert "trained" in res.stdout, res.stderr[-2000:]
    return out


def test_training_writes_checkpoints_and_records(run):
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["iter_000001", "iter_000002"]
    info = json.loads((run / "run.json").read_text())
    assert info["timesteps"] == 2 * 200 * 3 and info["num_env_runners"] == 1 and info["agent_steps_per_s"] > 0
    assert info["num_envs_per_env_runner"] == 2
    rows = list(csv.DictReader(open(run / "evaluations.csv")))
    assert [float(r["iteration"]) for r in rows] == [0, 1, 2] and all(np.isfinite(float(r["i_max_mean"])) for r in rows)


def test_checkpoint_joins_the_evaluation_and_acts_like_rllib(run, tmp_path):
    checkpoint = run / "checkpoints" / "iter_000002"
    res = script("evaluate_baselines.py", "--rllib", str(checkpoint), "--policies", "straight", "--seeds", "0",
                 "--max-cycles", "40", "--workers", "2", "--no-figures", "--quiet", "--out", str(tmp_path / "eval"))
    policies = {r["policy"] for r in csv.DictReader(open(tmp_path / "eval" / "metrics.csv"))}
    assert policies == {"straight", f"rllib:{checkpoint}"}, res.stderr

    import ray
    import torch
    from ray.rllib.algorithms.algorithm import Algorithm
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    ours = RLlibPolicy.load(checkpoint)
    ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        register_env("gt_tracking", lambda cfg: ParallelPettingZooEnv(
            gt_tracking_env.parallel_env(**gt_tracking_env.EnvConfig.from_dict(cfg).kwargs())))
        module = Algorithm.from_checkpoint(str(checkpoint)).get_module("shared")
        obs = torch.from_numpy(np.random.default_rng(0).uniform(-2, 2, (64, 29)).astype(np.float32))
        with torch.no_grad():
            theirs = module.forward_inference({"obs": obs})["action_dist_inputs"]
            mine = ours.model.forward_inference({"obs": obs})["action_dist_inputs"]
        torch.testing.assert_close(mine, theirs)
    finally:
        ray.shutdown()
    env = gt_tracking_env.parallel_env(max_cycles=10)
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, *_ = env.step(ours.act(obs, env))
    # the contract, and a batched evaluation deciding every world in one call (act_worlds)
    from baselines import policy_api_test
    from baselines.batch import BatchPolicy

    assert "act_worlds" in policy_api_test(ours, gt_tracking_env.EnvConfig(max_cycles=20), steps=5)
    batched = BatchPolicy(lambda: ours, 3)
    assert batched.shared is ours and "one info per world" in policy_api_test(batched, steps=3)


def test_resume_continues_and_refuses_another_network(run):
    res = script("train_rllib.py", "--out", str(run), "--resume", "--iterations", "3", "--no-progress")
    assert "resuming from" in res.stdout and json.loads((run / "run.json").read_text())["resumed_from_iteration"] == 2
    res = script("train_rllib.py", "--out", str(run), "--resume", "--iterations", "4", "--net-arch", "8", check=False)
    assert res.returncode == 2 and "cannot resume" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_a_module_state_with_code_is_refused(run, tmp_path):
    import shutil

    checkpoint = tmp_path / "evil" / "checkpoints" / "iter_000001"
    shutil.copytree(run / "checkpoints" / "iter_000002", checkpoint)
    shutil.copy(run / "args.json", tmp_path / "evil" / "args.json")
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (exec, (f"open({str(marker)!r}, 'w').write('x')",))

    (checkpoint / RLLIB_MODULE_STATE).write_bytes(pickle.dumps({"w": Evil()}))
    with pytest.raises(ValueError, match="refused to load builtins.exec"):
        RLlibPolicy.load(checkpoint)
    assert not marker.exists()


def test_the_worlds_of_an_env_runner_differ_and_repeat_per_seed():
    """`--num-envs-per-env-runner 3`: RLlib seeds each copy of the env apart (no two worlds
    alike), and the same seed samples the same episodes again (the same observations and
    actions), another seed others."""
    import ray

    from gt_tracking_harness import rllib
    from gt_tracking_harness.commands.train_rllib import parse

    def sample(seed):
        args = parse(["--seed", str(seed), "--num-envs-per-env-runner", "3", "--max-cycles", "20",
                      "--train-batch-size", "60", "--batch-size", "60"])
        algo = rllib.ppo_config(args).build_algo()
        try:
            episodes = algo.env_runner.sample(num_timesteps=60)
        finally:
            algo.stop()
        return [(np.asarray(e.agent_episodes["robot_0"].get_observations()),
                 np.asarray(e.agent_episodes["robot_0"].get_actions())) for e in episodes]

    ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        rllib.register()
        first, again, other = sample(3), sample(3), sample(4)
    finally:
        ray.shutdown()
    assert len(first) >= 3
    starts = [obs[0] for obs, _ in first[:3]]
    assert not any(np.array_equal(starts[a], starts[b]) for a in range(3) for b in range(a + 1, 3)), \
        "two worlds of one env runner start alike"
    assert len(again) == len(first)
    for (obs, act), (obs2, act2) in zip(first, again):
        np.testing.assert_array_equal(obs, obs2)
        np.testing.assert_array_equal(act, act2)
    assert not np.array_equal(first[0][0][0], other[0][0][0]), "another seed starts the same world"


def test_neighbouring_env_runners_draw_different_worlds():
    """RLlib resets copy k of env runner r with seed + r + k: runner 1's second copy and runner
    2's first get the same seed. Our env creator mixes the runner in, so they differ; the same
    runner and seed repeat."""
    from ray.rllib.env.env_context import EnvContext

    from gt_tracking_harness import rllib

    config = gt_tracking_env.EnvConfig(scenario="random").to_dict()

    def start(runner, seed):
        obs, _ = rllib.make_env(EnvContext(config, worker_index=runner)).reset(seed=seed)
        return obs["robot_0"]

    assert not np.array_equal(start(1, 7 + 1 + 1), start(2, 7 + 2 + 0))
    np.testing.assert_array_equal(start(1, 9), start(1, 9))
