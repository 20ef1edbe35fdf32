"""The model, equation by equation, against values worked out with plain scalar arithmetic."""

import math

import numpy as np
import pytest

from gt_tracking_env import model
from gt_tracking_env.model import GameState
from gt_tracking_env.params import Params


def make_state(n=3, seed=0, params=None, spread=1.5):
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-spread, spread, size=(n, 2))
    return GameState(
        positions=positions,
        prev_positions=positions - rng.uniform(-0.003, 0.003, size=(n, 2)),
        headings=rng.uniform(-np.pi, np.pi, n),
        prev_v=rng.uniform(0, 0.023, n),
        prev_omega=rng.choice(model.OMEGAS, n),
        target=np.array([0.2, 0.1]),
        prev_target=np.array([0.2, 0.1]) - rng.uniform(-0.002, 0.002, 2),
        target_heading=0.3,
        obstacles=rng.uniform(-2, 2, size=(2, 2)),
        params=params or Params(),
        formation_offsets=model.polygon_formation(n),
        iref3=np.array([0.0] + [0.04] * (n - 1)),
    )


def test_eq5_eq6_target_velocity_and_prediction():
    g, g_prev = np.array([2.0, 1.0]), np.array([1.998, 1.0015])
    v = model.target_velocity(g, g_prev, 0.1)
    assert v == pytest.approx([0.02, -0.015])
    assert model.predict_target(g, g_prev) == pytest.approx([2.002, 0.9985])


def test_eq7_route_direction_and_fallback():
    pos = np.array([[1.0, 1.0], [0.0, 0.0]])
    prev = np.array([[0.999, 0.999], [0.0, 0.0]])
    theta = model.route_directions(pos, prev, np.array([0.1, -2.0]))
    assert theta[0] == pytest.approx(math.pi / 4)
    assert theta[1] == -2.0  # no displacement: the true heading


def test_eq9_eq10_speed_with_limits():
    p = Params()
    g_hat = np.array([0.0, 0.0])
    pos = np.array([[0.5, 0.0], [0.0, 0.05], [3.0, 4.0]])
    v = model.commanded_speed(pos, g_hat, 0.017, p)
    expected0 = 0.3 * 0.017 + (0.5 - 0.09) / (10 * 0.09) * 0.8 * 0.023
    expected1 = max(0.0, 0.3 * 0.017 + (0.05 - 0.09) / 0.9 * 0.8 * 0.023)
    assert v[0] == pytest.approx(expected0)
    assert v[1] == pytest.approx(expected1)
    assert v[2] == 0.023  # limited to vmax
    assert model.commanded_speed(np.array([[0.0, 0.0]]), g_hat, 0.0, p)[0] == 0.0  # not negative


def test_eq11_predicted_positions_by_hand():
    s = make_state(n=2, seed=3)
    p = s.params
    g_hat = 2 * s.target - s.prev_target
    vg = math.hypot(*((s.target - s.prev_target) / p.dt))
    q = model.predict_positions(s)
    assert q.shape == (2, 3, 2)
    for i in range(2):
        dx, dy = s.positions[i] - s.prev_positions[i]
        theta = math.atan2(dy, dx)
        l = math.hypot(*(g_hat - s.positions[i]))
        v = min(max(p.kf * vg + (l - p.Dr) / (p.km * p.Dr) * p.kp * p.vmax, 0), p.vmax)
        a = theta + s.prev_omega[i] * p.T0
        for d, w in enumerate((-math.pi / 6, 0.0, math.pi / 6)):
            x = s.positions[i][0] + s.prev_v[i] * p.T0 * math.cos(a) + v * (p.dt - p.T0) * math.cos(a + w * (p.dt - p.T0))
            y = s.positions[i][1] + s.prev_v[i] * p.T0 * math.sin(a) + v * (p.dt - p.T0) * math.sin(a + w * (p.dt - p.T0))
            assert q[i, d] == pytest.approx([x, y], abs=1e-15)
    np.testing.assert_allclose(model.predicted_positions_reference(s), q, rtol=0, atol=1e-15)


def test_formation_polygon_robot0_behind():
    f = model.polygon_formation(3, 0.78)
    assert f[0] == pytest.approx([-0.78, 0.0])
    assert np.linalg.norm(f, axis=1) == pytest.approx([0.78] * 3)
    slots = model.formation_slots(np.array([1.0, 1.0]), math.pi / 2, f)
    assert slots[0] == pytest.approx([1.0, 1.0 - 0.78])  # behind a target heading +y


def test_slot_heading_fallback_when_target_still():
    assert model.slot_heading(np.array([1.0, 1.0]), np.array([1.0, 1.0]), 0.7) == 0.7
    assert model.slot_heading(np.array([1.0, 2.0]), np.array([1.0, 1.0]), 0.7) == pytest.approx(math.pi / 2)


def test_cost_terms_by_hand():
    robots = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    target = np.array([0.0, 2.0])
    obstacles = np.array([[0.0, -0.5]])
    slots = np.array([[0.0, 1.0], [1.0, 1.0]])
    iref3 = np.array([0.0, 0.04])
    t = model.cost_terms(robots, target, obstacles, slots, iref3)[0]
    # team centre (0.5, 0.0)
    l_cg = math.hypot(0.5, 2.0)
    # robot 0: nearest is the obstacle at 0.5; robot 1: robot 0 at 1.0 (obstacle at 1.118)
    assert t[0] == pytest.approx([1 / 0.5, 0.5, l_cg - 0.0, 1.0])
    assert t[1] == pytest.approx([1 / 1.0, 0.5, abs(l_cg - 0.04), 1.0])
    w = Params().weights(2)
    assert model.weighted_cost(t, w)[0] == pytest.approx(1.8 * 2 + 7 * 0.5 + 11 * l_cg + 2 * 1.0)
    np.testing.assert_allclose(model.cost_elements(robots[0], target, obstacles, slots, iref3), t, rtol=1e-15)


@pytest.mark.parametrize("n,seed", [(1, 0), (3, 1), (6, 2)])
def test_compiled_cost_terms_equal_the_definition(n, seed):
    rng = np.random.default_rng(seed)
    robots = rng.uniform(-2, 2, size=(20, n, 2))
    target, obstacles, slots = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, (3, 2)), rng.uniform(-2, 2, (n, 2))
    iref3 = rng.uniform(0, 0.1, n)
    fast = model.cost_terms(robots, target, obstacles, slots, iref3)
    for k in range(len(robots)):
        np.testing.assert_allclose(fast[k], model.cost_elements(robots[k], target, obstacles, slots, iref3), rtol=1e-13)


def test_team_centre_is_the_mean():
    points = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])
    assert model.team_centre(points) == pytest.approx([1.0, 1.0])


def test_i1_finite_when_points_coincide():
    robots = np.zeros((1, 2, 2))
    t = model.cost_terms(robots, np.zeros(2), np.zeros((0, 2)), np.zeros((2, 2)), np.zeros(2))
    assert np.all(np.isfinite(t)) and t[0, 0, 0] == pytest.approx(1e9)


@pytest.mark.parametrize("n,seed", [(1, 0), (2, 1), (3, 2), (3, 7), (4, 3), (5, 4)])
def test_cost_tensor_matches_loops(n, seed):
    s = make_state(n=n, seed=seed)
    c = model.cost_tensor(s)
    assert c.shape == (n,) + (3,) * n
    np.testing.assert_allclose(c, model.cost_tensor_reference(s), rtol=1e-12, atol=1e-12)


def test_cost_tensor_per_robot_weights():
    p = Params(K1=(1.0, 2.0, 3.0), K4=(0.0, 2.0, 5.0))
    s = make_state(n=3, seed=5, params=p)
    np.testing.assert_allclose(model.cost_tensor(s), model.cost_tensor_reference(s), rtol=1e-12)


def test_cost_tensor_rejects_too_many_robots():
    s = make_state(n=11, seed=0, spread=5)
    with pytest.raises(ValueError, match="N=11"):
        model.cost_tensor(s)


def test_realised_costs_use_real_positions():
    s = make_state(n=3, seed=9)
    terms = model.realised_cost_terms(s)
    slots = model.formation_slots(s.target, s.target_heading, s.formation_offsets)
    expected = model.cost_terms(s.positions[None], s.target, s.obstacles, slots, s.iref3)[0]
    np.testing.assert_array_equal(terms, expected)
    assert model.realised_costs(s) == pytest.approx(terms @ np.array([1.8, 7, 11, 2]))


def test_game_state_is_read_only():
    s = make_state()
    with pytest.raises(ValueError):
        s.positions[0, 0] = 1.0
    with pytest.raises(AttributeError):
        s.target_heading = 1.0


@pytest.mark.parametrize("n,seed", [(2, 1), (3, 2), (4, 3)])
def test_surface_gap_reading_of_i1_matches_its_definition(n, seed):
    surface = Params(I1_distance="surface")
    s = make_state(n=n, seed=seed, params=surface)
    np.testing.assert_allclose(model.cost_tensor(s), model.cost_tensor_reference(s), rtol=1e-12, atol=1e-12)
    centre = make_state(n=n, seed=seed)
    assert not np.allclose(model.cost_tensor(s), model.cost_tensor(centre))
    # I1 by hand: two robots 0.5 m apart, nothing else near
    robots = np.array([[0.0, 0.0], [0.5, 0.0]])
    terms = model.cost_elements(robots, np.array([0.0, 9.0]), np.zeros((0, 2)), robots, np.zeros(2),
                                tuple(model.i1_gaps(surface)))
    assert terms[0, 0] == pytest.approx(1 / (0.5 - 2 * 0.09))
    with pytest.raises(ValueError, match="I1_distance"):
        Params(I1_distance="edge")


@pytest.mark.parametrize("n,seed", [(1, 0), (2, 1), (3, 2), (5, 3), (6, 4)])
def test_profile_and_deviation_costs_equal_the_cost_tensor(n, seed):
    s = make_state(n=n, seed=seed)
    c = model.cost_tensor(s)
    rng = np.random.default_rng(seed)
    for _ in range(6):
        d = tuple(int(x) for x in rng.integers(0, 3, n))
        np.testing.assert_allclose(model.profile_costs(s, d), c[(slice(None),) + d], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(model.profile_costs_reference(s, d), c[(slice(None),) + d], rtol=1e-12, atol=1e-12)
        dev = model.deviation_costs(s, np.array(d))
        for i in range(n):
            for b in range(3):
                e = d[:i] + (b,) + d[i + 1:]
                assert dev[i, b] == pytest.approx(c[(i,) + e], rel=1e-12, abs=1e-12)


def test_profile_costs_need_no_tensor_at_large_n():
    s = make_state(n=40, seed=7, spread=6.0)
    d = tuple(int(x) for x in np.random.default_rng(0).integers(0, 3, 40))
    np.testing.assert_allclose(model.profile_costs(s, d), model.profile_costs_reference(s, d), rtol=1e-12)
    dev = model.deviation_costs(s, d)
    np.testing.assert_allclose(dev[np.arange(40), list(d)], model.profile_costs(s, d), rtol=1e-12)
    for bad in ((1, 2), [0] * 39 + [3], [0.0] * 40, [True] * 40, "x" * 40, None):
        with pytest.raises(ValueError, match="profile"):
            model.profile_costs(s, bad)


def test_realised_slots_of_worlds_equal_the_per_world_slots_bit_for_bit():
    from gt_tracking_env import model

    rng = np.random.default_rng(0)
    targets, headings = rng.normal(0, 3, (50, 2)), rng.uniform(-np.pi, np.pi, 50)
    offsets = model.default_formation(5, 0.19)
    many = model.realised_slots_of_worlds(targets, headings, offsets)
    for k in range(50):
        assert np.array_equal(many[k], model.formation_slots(targets[k], float(headings[k]), offsets))


def test_slots_of_worlds_step_after_step_equal_the_slots_computed_afresh():
    """`SlotsOfWorlds` keeps each world's turned offsets until its heading changes: over steps
    where some worlds turn a corner (one of them back to an earlier heading), one heading is
    NaN and then the number of worlds changes, the same bits as `realised_slots_of_worlds` every step."""
    from gt_tracking_env import model

    rng = np.random.default_rng(1)
    offsets = model.default_formation(4, 0.78)
    slots_of = model.SlotsOfWorlds(offsets)
    headings = rng.uniform(-np.pi, np.pi, 6)
    first = headings.copy()
    for step in range(8):
        if step == 3:
            headings[[1, 4]] += 0.5  # two corners
        if step == 5:
            headings[1] = first[1]  # back to its first heading
            headings[2] = np.nan
        targets = rng.normal(0, 3, (6, 2))
        got = slots_of(targets, headings)
        want = model.realised_slots_of_worlds(targets, headings, offsets)
        assert np.array_equal(got, want, equal_nan=True), step
    fewer = slots_of(np.zeros((2, 2)), np.zeros(2))
    assert np.array_equal(fewer, model.realised_slots_of_worlds(np.zeros((2, 2)), np.zeros(2), offsets))
