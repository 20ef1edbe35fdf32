"""Large teams: the best-response search against its definition and the exhaustive rules, the
policies' `method`, and the env up to 64 robots."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gt_tracking_env
from baselines import _kernels
from baselines import equilibria as eq
from baselines.policies import AUTO_EXHAUSTIVE_MAX, NashPolicy, SwitchingPolicy, TeamOptimumPolicy, make_policy
from gt_tracking_env import EnvConfig, model
from gt_tracking_harness import metrics
from gt_tracking_env.config import MAX_ROBOTS, SLOT_CLEARANCE
from test_model import make_state

STATUS = {0: "converged", 1: "cycle", 2: "budget"}


def env_states(n, scenario, episodes, steps, every=1):
    """Game states along switching-controlled episodes (seeds 0..episodes-1)."""
    out = []
    for seed in range(episodes):
        env = gt_tracking_env.parallel_env(n_robots=n, scenario=scenario, max_cycles=steps, init_noise=0.03)
        obs, _ = env.reset(seed=seed)
        policy = SwitchingPolicy()
        k = 0
        while env.agents:
            if k % every == 0:
                out.append(env.unwrapped.game_state())
            obs, *_ = env.step(policy.act(obs, env))
            k += 1
    return out


# --- the compiled search walks the path its definition states ------------------------------


@pytest.mark.parametrize("n,seed", [(1, 0), (2, 1), (3, 2), (4, 3), (5, 4), (6, 5)])
def test_best_response_path_equals_its_definition(n, seed):
    s = make_state(n=n, seed=seed)
    c, game = model.cost_tensor(s), model.predicted_game(s)
    rng = np.random.default_rng(seed)
    none = np.empty((0, n), dtype=np.int64)
    for _ in range(8):
        start = rng.integers(0, 3, n)
        movers = rng.random(n) < 0.8 if n > 1 else np.ones(1, dtype=bool)
        path, status, rho, tol = _kernels.best_response_path(game.predicted, movers, start, *game[1:], 5, none)
        players = [int(i) for i in np.flatnonzero(movers)]
        ref_path, ref_status = eq.best_response_reference(c, tuple(int(x) for x in start), players, 5)
        assert [tuple(p) for p in path.tolist()] == ref_path and STATUS[status] == ref_status
        if ref_status == "converged":  # the last sweep's regret is the exact check's
            assert (rho, tol) == _kernels.profile_regret(game.predicted, movers, path[-1], *game[1:])
            assert rho <= tol and eq.regret_reference(c, ref_path[-1], players) <= eq.tolerance(c)


@pytest.mark.parametrize("n,seed", [(2, 1), (3, 2), (4, 3), (5, 4), (6, 5), (6, 6)])
def test_nash_search_equals_its_definition(n, seed):
    s = make_state(n=n, seed=seed)
    c, game = model.cost_tensor(s), model.predicted_game(s)
    for previous in (None, (0,) * n, (2,) * n):
        starts = [tuple(int(x) for x in row) for row in eq.search_starts(game, previous=previous)]
        found, decision, eps = eq.nash_search_reference(c, starts)
        d = eq.nash_search_details(s, previous)
        assert d.profile == decision and d.equilibria == (found or d.equilibria) and d.pure == bool(found)
        assert d.method == "best_response" and d.sweeps >= len(starts) - 1
        assert d.epsilon == pytest.approx(eps, abs=1e-12)
        np.testing.assert_allclose(d.costs, c[(slice(None),) + d.profile], rtol=1e-12)


games = st.integers(1, 4).flatmap(
    lambda n: st.tuples(st.just(n), st.lists(st.integers(0, 6), min_size=n * 3**n, max_size=n * 3**n))
)


@settings(max_examples=200, deadline=None)
@given(games)
def test_searched_profiles_have_zero_regret_on_random_games(game):
    n, values = game
    c = np.array(values, float).reshape((n,) + (3,) * n)
    starts = [(1,) * n, (0,) * n, (2,) * n]
    found, decision, eps = eq.nash_search_reference(c, starts)
    rho = eq.regrets(c)
    for d in found:
        assert rho[d] == 0.0
    assert rho[decision] == eps  # the fallback reports its ε exactly
    for start in starts:  # a converged best-response path ends at a pure equilibrium
        path, status = eq.best_response_reference(c, start)
        assert status != "converged" or rho[path[-1]] == 0.0


# --- against the exhaustive rules on env states ---------------------------------------------


@pytest.mark.parametrize("n,scenario", [(3, "paper"), (3, "random"), (5, "random"), (8, "random")])
def test_search_agrees_with_the_exhaustive_rules_on_env_states(n, scenario):
    states = env_states(n, scenario, episodes=2, steps=150)
    found = pure = same_nash = same_switching = 0
    for s in states:
        c = model.cost_tensor(s)
        exact, searched = eq.nash_details(c), eq.nash_search_details(s)
        pure += exact.pure
        found += exact.pure and searched.pure
        same_nash += exact.profile == searched.profile
        same_switching += (eq.switching_details(c, 7.96).profile
                           == eq.switching_search_details(s, 7.96).profile)
        if searched.pure:  # verified means verified: the tensor agrees
            assert eq.regret_reference(c, searched.profile) <= eq.tolerance(c)
    assert found == pure == len(states)  # the goal: 100 % where the exhaustive rule finds one
    assert same_nash >= 0.97 * len(states) and same_switching >= 0.97 * len(states)


def test_stackelberg_search_keeps_eq22_and_the_leader_fixed():
    for s in env_states(16, "random", episodes=1, steps=60, every=6):
        nash = eq.nash_search_details(s)
        for leader in (0, 7, 15):
            st_ = eq.stackelberg_search_details(s, leader, nash=nash)
            assert st_.leader == leader and st_.mode == "stackelberg"
            if nash.pure and st_.pure:
                assert st_.costs[leader] <= nash.costs[leader] + 1e-9  # Eq. 22 (Nash is among the starts)
            dev = model.deviation_costs(s, st_.profile)
            followers = [i for i in range(16) if i != leader]
            regret = max(dev[i, st_.profile[i]] - dev[i].min() for i in followers)
            assert regret == pytest.approx(st_.regret, abs=1e-12)
            if st_.pure:
                assert regret <= 1e-12 * max(1.0, np.abs(dev).max())


@pytest.mark.parametrize("n,seed", [(3, 1), (5, 2), (6, 3)])
def test_team_optimum_search_is_a_checked_local_optimum(n, seed):
    s = make_state(n=n, seed=seed)
    c = model.cost_tensor(s)
    d = eq.team_optimum_search_details(s)
    total = c[(slice(None),) + d.profile].sum()
    assert d.pure and total >= c.sum(axis=0).min() - 1e-12  # no better than the global optimum
    for i in range(n):
        for b in range(3):
            other = d.profile[:i] + (b,) + d.profile[i + 1:]
            assert c[(slice(None),) + other].sum() >= total - 1e-9


def test_team_optimum_search_at_large_n():
    s = env_states(32, "random", episodes=1, steps=20, every=19)[-1]
    d = eq.team_optimum_search_details(s)
    total = model.profile_costs(s, d.profile).sum()
    assert d.pure and total == pytest.approx(d.costs.sum())
    for i in range(32):
        for b in range(3):
            other = d.profile[:i] + (b,) + d.profile[i + 1:]
            assert model.profile_costs(s, other).sum() >= total - 1e-9


def test_search_input_is_checked():
    s = make_state(n=4)
    with pytest.raises(ValueError, match="GameState"):
        eq.nash_search_details(np.zeros((4, 3, 3, 3, 3)))
    for bad in ((1, 1, 1), (1, 1, 1, 3), (0.0, 1.0, 1.0, 1.0), "0111"):
        with pytest.raises(ValueError, match=r"previous (must be 4 integer actions|actions must be in)"):
            eq.nash_search_details(s, previous=bad)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="max_sweeps"):
            eq.nash_search_details(s, max_sweeps=bad)
    with pytest.raises(ValueError, match="leader"):
        eq.stackelberg_search_details(s, 4)
    with pytest.raises(ValueError, match="threshold"):
        eq.switching_search_details(s, float("nan"))


# --- policies ---------------------------------------------------------------------------------


def test_policy_methods():
    assert NashPolicy().method == "auto" and NashPolicy().method_for(AUTO_EXHAUSTIVE_MAX) == "exhaustive"
    assert NashPolicy().method_for(AUTO_EXHAUSTIVE_MAX + 1) == "best_response"
    with pytest.raises(ValueError, match="method must be one of"):
        NashPolicy(method="fast")
    with pytest.raises(ValueError, match=r"policy 'switching\(method=fast\)': method must be one of"):
        make_policy("switching(method=fast)")
    with pytest.raises(ValueError, match="method='exhaustive' handles at most 10 robots"):
        NashPolicy(method="exhaustive").method_for(11)


@pytest.mark.parametrize("name", ["nash", "switching", "stackelberg", "team_optimum"])
def test_best_response_policies_match_the_exhaustive_ones_at_n3(name):
    env = gt_tracking_env.parallel_env(max_cycles=120)
    exact, searched = make_policy(name), make_policy(f"{name}(method=best_response)")
    obs, _ = env.reset(seed=0)
    same = 0
    while env.agents:
        a, b = exact.act(obs, env), searched.act(obs, env)
        assert exact.info["method"] == "exhaustive" and searched.info["method"] == "best_response"
        assert searched.info["verified"] and searched.info["sweeps"] >= 1
        same += a == b
        obs, *_ = env.step(a)
    assert same >= 0.95 * 120


def test_64_robots_run_with_every_game_policy():
    env = gt_tracking_env.parallel_env(n_robots=64, scenario="random", n_obstacles=6, max_cycles=25, init_noise=0.02)
    for policy in (NashPolicy(), SwitchingPolicy(), TeamOptimumPolicy()):
        obs, _ = env.reset(seed=4)
        space = env.observation_space(env.agents[0])
        while env.agents:
            actions = policy.act(obs, env)
            info = policy.info
            assert info["method"] == "best_response" and info["verified"] and len(info["costs"]) == 64
            assert info["messages"] in (0, 65) and info["decision_time"] < 1.0
            obs, rewards, *_ = env.step(actions)
            assert all(space.contains(o) for o in obs.values()) and env.state_space.contains(env.state())
            assert all(np.isfinite(r) for r in rewards.values())


# --- the env up to 64 robots ------------------------------------------------------------------


def test_default_formation_is_valid_for_every_team_size():
    gap = 2 * 0.09 + SLOT_CLEARANCE
    for n in range(1, MAX_ROBOTS + 1):
        f = EnvConfig(n_robots=n).formation_offsets  # the config's own slot check passes
        if n <= 27:  # the default N-gon where it is valid (Table 1's Dr)
            np.testing.assert_array_equal(f, model.polygon_formation(n))
        pair = np.linalg.norm(f[:, None] - f[None], axis=-1) + np.eye(n) * 9
        assert pair.min() >= gap and np.linalg.norm(f, axis=1).min() >= gap
    radii = np.round(np.linalg.norm(EnvConfig(n_robots=64).formation_offsets, axis=1), 3)
    assert sorted(set(radii.tolist())) == [0.78, 1.061, 1.342]
    assert [int((radii == r).sum()) for r in (0.78, 1.061, 1.342)] == [17, 23, 24]
    with pytest.raises(ValueError, match="n_robots must be in 1..64"):
        EnvConfig(n_robots=65)


@pytest.mark.parametrize("n_obstacles", [2, 12, 32])
def test_random_scenario_places_obstacles_around_a_large_team(n_obstacles):
    env = gt_tracking_env.parallel_env(n_robots=64, scenario="random", n_obstacles=n_obstacles, init_noise=0.02)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        s = env.unwrapped.game_state()
        clearance = np.linalg.norm(s.positions[:, None] - s.obstacles[None], axis=-1).min()
        assert len(s.obstacles) == n_obstacles and clearance > 0.09 + 0.1
        assert all(env.observation_space(a).contains(o) for a, o in obs.items())


# --- the study script and the evaluation at large N -------------------------------------------

ROOT = Path(__file__).resolve().parents[1]


def run(script, *args, check=True):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True,
                          text=True, check=check, cwd=ROOT)


@pytest.mark.slow
def test_large_team_study_script(tmp_path):
    run("large_teams.py", "agreement", "--sizes", "3,4", "--episodes", "1", "--max-cycles", "30", "--out", str(tmp_path))
    rows = json.loads((tmp_path / "agreement.json").read_text())["rows"]
    assert [(r["n_robots"], r["scenario"], r["states"]) for r in rows] == [
        (3, "paper", 30), (3, "random", 30), (4, "paper", 30), (4, "random", 30)]
    assert all(r["search_verified_where_pure_share"] == 1.0 for r in rows)
    run("large_teams.py", "scaling", "--sizes", "3,12", "--episodes", "2", "--max-cycles", "20", "--policies",
        "nash,switching", "--ppo", "baselines/models/ppo_n3.zip", "--out", str(tmp_path), "--figure", str(tmp_path / "s.png"))
    rows = json.loads((tmp_path / "scaling.json").read_text())["rows"]
    assert [(r["n_robots"], r["policy"]) for r in rows] == [
        (3, "nash"), (3, "switching"), (3, "ppo:baselines/models/ppo_n3.zip"), (12, "nash"), (12, "switching")]
    assert (tmp_path / "s.png").stat().st_size > 10_000
    again = run("large_teams.py", "scaling", "--out", str(tmp_path), check=False)
    assert again.returncode == 2 and "scaling.json' exists: pass --resume" in again.stderr
    bad = run("large_teams.py", "episodes", "--sizes", "16", "--out", str(tmp_path / "x"), check=False)
    assert bad.returncode == 2 and "at most 10" in bad.stderr


@pytest.mark.slow
def test_evaluation_script_at_16_robots(tmp_path):
    run("evaluate_baselines.py", "--scenario", "random", "--n-robots", "16", "--seeds", "0", "--no-canonical",
        "--max-cycles", "40", "--policies", "nash,switching(leader_from=realised,method=best_response)",
        "--no-figures", "--quiet", "--out", str(tmp_path))
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["policy"] for r in rows] == ["nash", "switching(leader_from=realised,method=best_response)"]
    bad = run("evaluate_baselines.py", "--n-robots", "16", "--policies", "nash(method=exhaustive)",
              "--out", str(tmp_path / "y"), check=False)
    assert bad.returncode == 2 and "method='exhaustive' handles at most 10 robots" in bad.stderr


def test_outer_rings_have_their_own_lost_distance():
    f = EnvConfig(n_robots=64).formation_offsets
    limits = metrics.lost_distances(f)
    assert limits[:17] == pytest.approx(1.5) and limits[-1] == pytest.approx(1.5 + 1.342 - 0.78, abs=1e-3)
    assert metrics.lost_distances(model.polygon_formation(3)) == pytest.approx(1.5)


@pytest.mark.parametrize("term", [0, 1, 2, 3])
def test_the_deciding_term_is_the_only_weighted_one(term):
    """With every weight but one at zero, that term decides every robot's turn (the others'
    differences across actions are 0)."""
    from gt_tracking_harness import large_teams as lt

    weights = dict.fromkeys(("K1", "K2", "K3", "K4"), 0.0) | {f"K{term + 1}": 1.0}
    env = gt_tracking_env.parallel_env(n_robots=5, scenario="random", init_noise=0.05, params=weights)
    env.reset(seed=3)
    for _ in range(5):
        env.step({a: 2 for a in env.agents})  # robots turning: every term moves with the action
    state = env.unwrapped.game_state()
    assert lt.deciding_terms(state, [0, 1, 2, 1, 0]).tolist() == [term] * 5


def test_a_breakup_summary_names_the_first_robot_lost():
    from gt_tracking_harness import large_teams as lt

    distance = np.full((10, 3), 0.8)
    distance[6:, 2] = 1.6  # robot 2 beyond 1.5 m from step 6
    distance[8:, 0] = 1.7
    trace = {"distance": distance, "lost_distance": np.full(3, 1.5), "deciding_term": np.zeros((10, 3), dtype=int),
             "centre": np.tile([-0.3, 0.0], (10, 1))}
    s = lt.breakup_summary(trace, window=4)
    assert (s["first_lost_step"], s["first_lost_robot"], s["lost_steps"]) == (6, 2, 4)
    assert s["centre_lag_at_first_lost_m"] == pytest.approx(0.3) and s["deciding_I1_share"] == 1.0


@pytest.mark.parametrize("seed", [0, 1])
def test_the_deciding_term_equals_its_definition(seed):
    """`deciding_terms` against its definition written with the readable Eqs. 15-18
    (`model.cost_elements`): per robot, the weighted term whose value spreads most across its
    three actions, the others held."""
    from gt_tracking_harness import large_teams as lt

    env = gt_tracking_env.parallel_env(n_robots=8, scenario="random", init_noise=0.05)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(40):
        env.step({a: int(rng.integers(3)) for a in env.agents})
    state = env.unwrapped.game_state()
    profile = rng.integers(0, 3, size=8)
    e, w = state.estimates, state.params.weights(8)
    predicted = model.predict_positions(state)
    expected = []
    for i in range(8):
        values = []
        for b in range(3):
            q = predicted[np.arange(8), profile].copy()
            q[i] = predicted[i, b]
            values.append(model.cost_elements(q, e.predicted_target, state.obstacles, e.slots, state.iref3,
                                              tuple(model.i1_gaps(state.params)))[i] * w[i])
        values = np.array(values)
        expected.append(int(np.argmax(values.max(axis=0) - values.min(axis=0))))
    assert lt.deciding_terms(state, profile).tolist() == expected
    assert len(set(expected)) > 1  # the state decides robots by different terms
