"""Physics: free-space arcs, the T0 delay, contacts and no interpenetration."""

import math

import numpy as np
import pytest

from gt_tracking_env.params import Params
from gt_tracking_env.physics import CONTACT_KINDS, World
from gt_tracking_env.scenarios import Scenario

FAR_ROUTE = np.array([[20.0, 20.0], [30.0, 20.0]])
ARENA = (-10.0, -10.0, 40.0, 40.0)


def world(positions, headings, obstacles=np.zeros((0, 2)), params=None, substeps=10):
    scenario = Scenario("test", FAR_ROUTE, np.asarray(obstacles, float).reshape(-1, 2), ARENA)
    return World(scenario, params or Params(), np.asarray(positions, float), np.asarray(headings, float), substeps)


def arc(p, theta, v, w, t):
    """Closed-form unicycle motion for time t."""
    if abs(w) < 1e-15:
        return p + v * t * np.array([math.cos(theta), math.sin(theta)]), theta
    return (
        p + v / w * np.array([math.sin(theta + w * t) - math.sin(theta), -math.cos(theta + w * t) + math.cos(theta)]),
        theta + w * t,
    )


@pytest.mark.parametrize("substeps", [2, 10, 40])
def test_free_space_matches_closed_form_arc(substeps):
    p = Params()
    w = world([[0.0, 0.0]], [0.4], params=p, substeps=substeps)
    rng = np.random.default_rng(0)
    pos, theta = np.zeros(2), 0.4
    prev_v, prev_w = 0.0, 0.0
    for _ in range(50):
        v, om = rng.uniform(0, p.vmax), rng.choice([-math.pi / 6, 0.0, math.pi / 6])
        pos, theta = arc(pos, theta, prev_v, prev_w, p.T0)
        pos, theta = arc(pos, theta, v, om, p.dt - p.T0)
        w.step(np.array([v]), np.array([om]))
        prev_v, prev_w = v, om
        assert np.linalg.norm(w.positions[0] - pos) < 1e-4
    assert np.linalg.norm(w.positions[0] - pos) < 1e-9  # in fact exact to rounding
    assert math.isclose(math.remainder(w.headings[0] - theta, 2 * math.pi), 0.0, abs_tol=1e-9)


def test_delay_T0_visible_in_trajectory():
    p = Params()
    w = world([[0.0, 0.0]], [0.0], params=p)
    w.step(np.array([0.02]), np.array([0.0]))  # previous command (0, 0) acts for T0
    assert w.positions[0, 0] == pytest.approx(0.02 * (p.dt - p.T0), abs=1e-12)
    w.step(np.array([0.0]), np.array([0.0]))  # the 0.02 m/s command still acts for T0
    assert w.positions[0, 0] == pytest.approx(0.02 * p.dt, abs=1e-12)
    no_delay = world([[0.0, 0.0]], [0.0], params=Params(T0=0.0), substeps=10)
    no_delay.step(np.array([0.02]), np.array([0.0]))
    assert no_delay.positions[0, 0] == pytest.approx(0.02 * 0.1, abs=1e-12)


def test_no_penetration_into_obstacle_and_contact_counted():
    p = Params()
    w = world([[0.0, 0.0]], [0.0], obstacles=[[0.5, 0.0]], params=p)
    contact = p.Dr + p.obstacle_radius
    counts = np.zeros(len(CONTACT_KINDS), int)
    for _ in range(300):  # 0.69 m at vmax: far past the obstacle if it did not stop us
        counts += w.step(np.array([p.vmax]), np.array([0.0]))[0]
        gap = np.linalg.norm(w.positions[0] - [0.5, 0.0]) - contact
        assert gap > -1e-3
    assert counts[CONTACT_KINDS.index("obstacle")] >= 1
    assert w.positions[0, 0] < 0.5 - contact + 1e-3


def test_robot_robot_contacts_counted_for_both():
    p = Params()
    w = world([[0.0, 0.0], [0.4, 0.0]], [0.0, math.pi], params=p)
    counts = np.zeros((2, len(CONTACT_KINDS)), int)
    for _ in range(200):
        counts += w.step(np.array([p.vmax, p.vmax]), np.zeros(2))
        assert np.linalg.norm(np.diff(w.positions, axis=0)) > 2 * p.Dr - 1e-3
    assert counts[0, 0] >= 1 and counts[1, 0] >= 1
    assert counts[:, 1:].sum() == 0


def test_walls_keep_robots_inside():
    p = Params()
    scenario = Scenario("test", np.array([[5.0, 5.0], [6.0, 5.0]]), np.zeros((0, 2)), (0.0, 0.0, 10.0, 10.0))
    w = World(scenario, p, np.array([[9.7, 2.0]]), np.array([0.0]))
    hits = 0
    for _ in range(300):
        hits += w.step(np.array([p.vmax]), np.array([0.0]))[0, CONTACT_KINDS.index("wall")]
    assert hits >= 1 and w.positions[0, 0] < 10.0 - p.Dr + 1e-3


def test_target_follows_route_at_vg():
    p = Params()
    scenario = Scenario("test", np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 1.0]]), np.zeros((0, 2)), ARENA)
    w = World(scenario, p, np.array([[-3.0, -3.0]]), np.array([0.0]))
    w.step(np.zeros(1), np.zeros(1))  # 0.0017 m: still on the first leg
    assert w.target == pytest.approx([p.vg * p.dt, 0.0], abs=1e-12)
    for _ in range(9):
        w.step(np.zeros(1), np.zeros(1))
    # 0.017 m travelled: 0.01 along x, then 0.007 along y, round the corner exactly
    assert w.target == pytest.approx([0.01, 0.007], abs=1e-12)
    assert w.target_heading() == pytest.approx(math.pi / 2)
    assert not w.target_finished
