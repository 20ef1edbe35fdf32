"""The large-team task (`EnvConfig(task="large_team")`, `gt_tracking_env.tasks`): its rules as
stated, the paper's task untouched, stored configs that rebuild the same task, and the flag."""

import json
import math

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env import EnvConfig, Params, model, tasks
from gt_tracking_harness.cli import env_config


def test_the_paper_task_is_the_default_and_large_team_starts_at_six():
    for n in (1, 2, 3, 4, 5):
        assert EnvConfig(n_robots=n, task="large_team").params == Params()
        assert (EnvConfig(n_robots=n, task="large_team").formation_offsets == EnvConfig(n_robots=n).formation_offsets).all()
    assert EnvConfig(n_robots=16).params == Params() and EnvConfig(n_robots=16).task == "paper"
    assert EnvConfig(n_robots=6, task="large_team").params != Params()


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8, 16])
def test_rule_2s_threshold_is_where_neighbours_shadow_the_target(n):
    """On the N-gon, from N = 6 on a robot's nearest neighbour is as near as the target or
    nearer (Eq. 15's minimum no longer sees the target); below, the target is nearest."""
    f = model.polygon_formation(n)
    neighbour = np.linalg.norm(f[1] - f[0])
    assert (neighbour <= np.linalg.norm(f[0]) + 1e-12) == (n >= tasks.SCALED_FROM)


@pytest.mark.parametrize("n", [8, 16, 64])
def test_the_large_team_rules_as_stated(n):
    cfg, table1 = EnvConfig(n_robots=n, task="large_team"), Params()
    p, r = cfg.params, float(np.min(np.linalg.norm(cfg.formation_offsets, axis=1)))
    assert r == pytest.approx(0.78)
    assert p.K2 == pytest.approx(table1.K2 * (2 / 3) / (1 - 1 / n))
    assert p.K3 == pytest.approx(table1.K3 * n / 3)
    assert p.K4 == pytest.approx(2 * table1.K4 + table1.K1 / r**2)
    assert p.kp == pytest.approx(3 * table1.kp)
    # l*, where Eq. 9 gives the target's speed, moves in to 0.28 m
    l_star = p.Dr + p.km * p.Dr * (1 - p.kf) * p.vg / (p.kp * p.vmax)
    assert l_star == pytest.approx(0.284, abs=1e-3) if n <= 19 else l_star < 0.284
    assert (p.K1, p.vmax, p.Dr, p.km, p.dt) == (table1.K1, table1.vmax, table1.Dr, table1.km, table1.dt)
    # the outer ring catches up (vmax − vg per metre of radius) as the first ring does at Table 1's vg
    outer = float(np.max(np.linalg.norm(cfg.formation_offsets, axis=1)))
    assert (p.vmax - p.vg) / outer == pytest.approx((table1.vmax - table1.vg) / r)
    assert (p.vg == table1.vg) == (n <= 19)
    # Ith keeps the margin Table 1's Ith has over the undisturbed formation's I_MAX at N = 3
    margin = table1.Ith - tasks.undisturbed_i_max(table1, model.polygon_formation(3))
    assert p.Ith - tasks.undisturbed_i_max(p, cfg.formation_offsets) == pytest.approx(margin)
    # each robot's pull towards the team centre, K2·(1 − 1/N), is the one it has at N = 3
    assert p.K2 * (1 - 1 / n) == pytest.approx(table1.K2 * (1 - 1 / 3))


def test_undisturbed_i_max_reads_the_formation_at_rest():
    """At N = 3 with Table 1: each robot 0.78 m from the target (I1 = 1/0.78, the target the
    nearest), I2 = 0.78 from the centre on the target, I3 = Iref3, I4 = 0."""
    p = Params()
    expected = p.K1 / 0.78 + p.K2 * 0.78 + p.K3 * 0.04
    assert tasks.undisturbed_i_max(p, model.polygon_formation(3)) == pytest.approx(expected)


def test_large_team_rings_keep_their_neighbours_apart():
    for n in (28, 32, 64):
        f = EnvConfig(n_robots=n, task="large_team").formation_offsets
        gaps = np.linalg.norm(f[:, None] - f[None], axis=-1) + np.eye(n) * 9
        assert gaps.min() >= tasks.SLOT_GAP - 1e-9, n
        assert np.linalg.norm(f, axis=1).max() <= 1.9
    assert np.linalg.norm(EnvConfig(n_robots=64).formation_offsets, axis=1).max() == pytest.approx(1.342, abs=1e-3)


def test_per_robot_weights_are_scaled_robot_by_robot():
    k2 = tuple(float(v) for v in np.linspace(6, 8, 8))
    p = EnvConfig(n_robots=8, task="large_team", params={"K2": k2}).params
    assert p.K2 == pytest.approx(tuple(v * (2 / 3) / (1 - 1 / 8) for v in k2))


def test_a_stored_or_copied_large_team_config_is_the_same_task():
    """`params` holds the rules' result; to_dict, kwargs and replace hand back what was given,
    so the rules are not applied twice."""
    cfg = EnvConfig(n_robots=16, task="large_team", params={"K1": 2.0}, scenario="random")
    assert cfg.given_params == Params(K1=2.0)
    again = EnvConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.params == cfg.params
    assert cfg.replace(init_noise=0.05).params == cfg.params
    assert EnvConfig(**cfg.kwargs()) == cfg
    env = gt_tracking_env.parallel_env(**cfg.kwargs())
    assert env.unwrapped.params == cfg.params
    batch = gt_tracking_env.batched_env(2, **cfg.kwargs())
    assert batch.params == cfg.params
    batch.close()


def test_the_flags_apply_to_the_given_parameters():
    base = EnvConfig(n_robots=16, task="large_team")
    changed = env_config(base, {"params": {"K1": 3.0}})
    assert changed.given_params == Params(K1=3.0)
    assert changed.params.K4 == pytest.approx(2 * Params().K4 + 3.0 / 0.78**2)
    assert changed.params.K3 == pytest.approx(Params().K3 * 16 / 3)
    assert env_config(EnvConfig(n_robots=16), {"task": "large_team"}).params == base.params


def test_kept_episodes_of_a_task_follow_its_rules(monkeypatch):
    """A study's kept episode is keyed by the parameters the rules made, not only by what was
    given: after a change of the rules, --resume runs the episode again."""
    from gt_tracking_harness.episodes import EpisodeLog, EpisodeSpec

    def key():
        return EpisodeLog.key(EpisodeSpec("nash", "seed-0", 0, 0.05, EnvConfig(n_robots=8, task="large_team")))

    before = key()
    monkeypatch.setattr(tasks, "KP_FACTOR", tasks.KP_FACTOR + 1)
    assert key() != before


def test_a_bad_task_is_refused_by_name():
    with pytest.raises(ValueError, match=r"task must be one of \['paper', 'large_team'\], got 'large'"):
        EnvConfig(task="large")


def test_the_large_team_env_steps_and_its_switching_reads_its_threshold():
    from baselines.policies import make_policy

    env = gt_tracking_env.parallel_env(n_robots=8, task="large_team", scenario="random", max_cycles=30)
    obs, _ = env.reset(seed=1)
    policy = make_policy("switching")
    policy.reset(seed=1)
    assert env.unwrapped.game_state().params.Ith == pytest.approx(EnvConfig(n_robots=8, task="large_team").params.Ith)
    while env.agents:
        obs, rewards, *_ = env.step(policy.act(obs, env))
        assert all(math.isfinite(v) for v in rewards.values())


def test_the_evaluation_runs_the_large_team_task(tmp_path):
    """`--task` reaches the evaluation's env (as every script's env flags): its summary's
    config names the task and keeps the parameters as given."""
    from gt_tracking_harness.commands.evaluate_baselines import main

    assert main(["--task", "large_team", "--n-robots", "6", "--scenario", "random", "--max-cycles", "20",
                 "--policies", "nash", "--seeds", "0", "--no-canonical", "--no-figures", "--quiet",
                 "--out", str(tmp_path)]) == 0
    env = EnvConfig.from_dict(json.loads((tmp_path / "summary.json").read_text())["config"]["env"])
    assert env.task == "large_team" and env.given_params == Params() and env.params.K3 == pytest.approx(22.0)
