"""A user's own policy scored against the baselines: `gt_tracking_harness.score_policy` and the
evaluation script's `--policy module:callable`, with a policy written outside the package."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from baselines.policies import FunctionPolicy, as_policy, import_policy, make_policy
from gt_tracking_harness import score_policy
from gt_tracking_harness.episodes import episode_specs, run_many

ROOT = Path(__file__).resolve().parents[1]
ENV = {"max_cycles": 120}
TIMING = {"decision_time_ms"}

USER_MODULE = textwrap.dedent('''
    """A user's policies, in a folder of their own."""
    import numpy as np


    def towards_slot(observations, env):
        """Turn towards the robot's formation slot (egocentric x ahead, y to the left)."""
        layout = env.unwrapped.observation_layout.slices["slot"]
        actions = {}
        for agent, obs in observations.items():
            x, y = obs[layout]
            angle = np.arctan2(y, x)
            actions[agent] = 2 if angle > 0.1 else 0 if angle < -0.1 else 1
        return actions


    class Straight:
        """A policy class: instantiated by the harness, keeps every robot straight."""

        def __init__(self):
            self.info = {}
            self.resets = 0

        def reset(self, seed=None):
            self.resets += 1

        def act(self, observations, env):
            return {agent: 1 for agent in observations}
''')


@pytest.fixture
def user_folder(tmp_path, monkeypatch):
    (tmp_path / "my_policies.py").write_text(USER_MODULE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("my_policies", None)


def without_timing(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_a_function_is_scored_beside_the_baselines_on_their_episodes(user_folder):
    import my_policies

    scores = score_policy(my_policies.towards_slot, baselines=["nash"], seeds=[0, 1], env=ENV)
    assert [(r["policy"], r["episode"]) for r in scores.rows] == [
        ("towards_slot", "canonical"), ("towards_slot", "seed-0"), ("towards_slot", "seed-1"),
        ("nash", "canonical"), ("nash", "seed-0"), ("nash", "seed-1")]
    # the baselines' rows are the evaluation's own rows for the same episodes
    from gt_tracking_env import EnvConfig

    reference = run_many(episode_specs(("nash",), (0, 1), 0.05, True, EnvConfig(**ENV)))
    assert without_timing(scores.rows[3:]) == without_timing([r.metrics for r in reference])
    assert set(scores.summary) == {"towards_slot", "nash"}
    assert "| towards_slot | 3 |" in scores.table and "| nash | 3 |" in scores.table
    # the jittered episodes are jittered: the user's rows differ between seeds
    assert scores.rows[1]["i_max_mean"] != scores.rows[2]["i_max_mean"]


def test_the_script_gives_the_same_rows_for_module_callable(user_folder):
    import my_policies

    out = user_folder / "results"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate_baselines.py"), "--policies", "nash",
                          "--policy", "my_policies:towards_slot", "--policy", "my_policies:Straight", "--episodes", "2",
                          "--max-cycles", "120", "--workers", "2", "--no-figures", "--quiet", "--out", str(out)],
                         cwd=user_folder, capture_output=True, text=True,
                         env={**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"})
    assert res.returncode == 0, res.stderr[-3000:]
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    mine = [r for r in rows if r["policy"] == "my_policies:towards_slot"]
    assert [r["episode"] for r in mine] == ["canonical", "seed-0", "seed-1"]
    direct = score_policy(my_policies.towards_slot, baselines=[], seeds=[0, 1], env=ENV)
    for got, want in zip(mine, direct.rows):
        assert float(got["i_max_mean"]) == pytest.approx(want["i_max_mean"], rel=1e-12)
        assert int(got["collisions_robot"]) == want["collisions_robot"]
    assert len([r for r in rows if r["policy"] == "my_policies:Straight"]) == 3


def test_a_policy_class_and_an_object_are_taken_as_they_are(user_folder):
    import my_policies

    policy = as_policy(my_policies.Straight)
    assert isinstance(policy, my_policies.Straight) and policy.name == "Straight"
    scores = score_policy(policy, baselines=["straight"], seeds=[0], env=ENV, name="mine")
    assert policy.resets == 2  # once per episode
    mine, straight = scores.summary["mine"], scores.summary["straight"]
    assert mine["i_max_mean"] == straight["i_max_mean"]  # the same actions as the shipped rule
    assert isinstance(as_policy(lambda o, e: {}), FunctionPolicy)
    named = make_policy("my_policies:towards_slot")
    assert named.name == "my_policies:towards_slot"


@pytest.mark.parametrize("name,message", [
    ("no_such_module_here:act", "cannot import module 'no_such_module_here'"),
    ("my_policies:missing", "has no attribute 'missing'"),
    ("my_policies:", "expected module:attribute"),
])
def test_a_bad_module_callable_is_one_clear_error(user_folder, name, message):
    with pytest.raises(ValueError, match=message):
        import_policy(name)


def test_bad_policies_and_names_are_refused(user_folder):
    with pytest.raises(TypeError, match="got int"):
        as_policy(42)
    with pytest.raises(ValueError, match="is one of the baselines"):
        score_policy(lambda o, e: {a: 1 for a in o}, baselines=["nash"], seeds=[], env=ENV, name="nash")
    with pytest.raises(TypeError, match="env must be an EnvConfig"):
        score_policy(lambda o, e: {}, env=3)
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate_baselines.py"), "--policy",
                          "my_policies:nothing", "--out", str(user_folder / "r")], cwd=user_folder,
                         capture_output=True, text=True)
    assert res.returncode == 2 and "has no attribute 'nothing'" in res.stderr and "Traceback" not in res.stderr


def test_shipped_models_are_named(user_folder):
    with pytest.raises(ValueError, match=r"no shipped actor model named 'shipped-n8'; shipped: \['shipped-n3', 'shipped-rollout-n3'\]"):
        make_policy("actor:shipped-n8")


def test_a_shipped_model_loads_by_name(user_folder):
    pytest.importorskip("stable_baselines3")
    policy = make_policy("ppo:shipped-n3")
    assert policy.name == "ppo:shipped-n3"
