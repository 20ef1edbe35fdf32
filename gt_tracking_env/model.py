"""The paper's estimation, prediction and cost model (Eqs. 4-18), in numpy.

This module is the single source of truth for the maths: the environment's reward and the
game-theoretic baselines both call it. Every function cites the equation it implements, with
the gaps the paper leaves resolved as in SPEC.md. Units: metres, seconds, radians. The loops
over robots and joint actions (Eq. 11, Eqs. 15-18, the 3^N joint actions of the cost tensor)
are compiled with numba: numpy would spend hundreds of small array operations on them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from .params import Params

#: Angular-velocity choices of Eq. 8 [rad/s], indexed by the action d in {0, 1, 2}.
OMEGAS = np.array([-np.pi / 6, 0.0, np.pi / 6])
#: Number of actions per robot.
N_ACTIONS = 3
#: Floor on distances inside I1 (Eq. 15), so that the inverse stays finite.
EPS_DISTANCE = 1e-9
#: Displacement below which Eq. 7's route direction falls back to the true heading [m].
MIN_DISPLACEMENT = 1e-9
#: Largest team for which the full cost tensor (3^N joint actions) is built.
MAX_TENSOR_ROBOTS = 10
_FLOAT64 = np.dtype(float)


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis of length 2 (cheaper than np.linalg.norm)."""
    return np.hypot(v[..., 0], v[..., 1])


@njit(cache=True, nogil=True)
def _distance(ax: float, ay: float, bx: float, by: float) -> float:  # pragma: no cover
    return math.sqrt((ax - bx) ** 2 + (ay - by) ** 2)  # sqrt: hypot's overflow care is 5x slower


@njit(cache=True, nogil=True)
def _nearest_static(x: float, y: float, target: np.ndarray, obstacles: np.ndarray) -> float:  # pragma: no cover
    """Distance from (x, y) to the nearest of the target and the obstacles (Eq. 15) [m]."""
    nearest = _distance(x, y, target[0], target[1])
    for o in range(obstacles.shape[0]):
        nearest = min(nearest, _distance(x, y, obstacles[o, 0], obstacles[o, 1]))
    return nearest


@dataclass(frozen=True, eq=False)
class GameState:
    """What every robot knows at t_n (the camera model of SPEC.md), as read-only arrays.

    Attributes:
        positions: p_i(t_n), shape (N, 2) [m].
        prev_positions: p_i(t_{n-1}), shape (N, 2) [m].
        headings: true headings θ_i(t_n), shape (N,) [rad].
        prev_v: v_i(t_{n-1}), shape (N,) [m/s].
        prev_omega: ω_i(t_{n-1}), shape (N,) [rad/s].
        target: g(t_n), shape (2,) [m].
        prev_target: g(t_{n-1}), shape (2,) [m].
        target_heading: direction of the target's current route leg [rad].
        obstacles: o_k, shape (M, 2) [m].
        params: the Table 1 parameters.
        formation_offsets: f_i in the target's frame (x forward), shape (N, 2) [m].
        iref3: Iref3_i, shape (N,) [m].
    """

    positions: np.ndarray
    prev_positions: np.ndarray
    headings: np.ndarray
    prev_v: np.ndarray
    prev_omega: np.ndarray
    target: np.ndarray
    prev_target: np.ndarray
    target_heading: float
    obstacles: np.ndarray
    params: Params
    formation_offsets: np.ndarray
    iref3: np.ndarray

    def __post_init__(self) -> None:
        for name in (
            "positions", "prev_positions", "headings", "prev_v", "prev_omega",
            "target", "prev_target", "obstacles", "formation_offsets", "iref3",
        ):
            value = getattr(self, name)
            if type(value) is np.ndarray and value.dtype is _FLOAT64 and not value.flags.writeable:
                continue  # already a frozen float array: share it
            arr = np.array(value, dtype=float)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "target_heading", float(self.target_heading))

    @property
    def n_robots(self) -> int:
        return self.positions.shape[0]

    @property
    def estimates(self) -> Estimates:
        """`estimate(self)`, computed on first use and kept (the state is frozen; so are the
        arrays), so that the env, the observations and a policy share one computation."""
        cached = self.__dict__.get("_estimates")
        if cached is None:
            cached = estimate(self)
            for value in cached:
                if isinstance(value, np.ndarray):
                    value.flags.writeable = False
            object.__setattr__(self, "_estimates", cached)
        return cached


# --- Estimation and prediction (Eqs. 4-12) -------------------------------------------------


def target_velocity(target: np.ndarray, prev_target: np.ndarray, dt: float) -> np.ndarray:
    """Eq. 5: the target's velocity estimated by a finite difference, shape (2,) [m/s]."""
    return (np.asarray(target) - np.asarray(prev_target)) / dt


def predict_target(target: np.ndarray, prev_target: np.ndarray) -> np.ndarray:
    """Eq. 6: the target one control period ahead, ĝ = g(t_n) + (g(t_n) − g(t_{n−1})), (2,)."""
    target = np.asarray(target)
    return 2.0 * target - np.asarray(prev_target)


def route_directions(
    positions: np.ndarray, prev_positions: np.ndarray, headings: np.ndarray
) -> np.ndarray:
    """Eq. 7: Θ_i = atan2 of p_i(t_n) − p_i(t_{n−1}), shape (N,) [rad].

    [resolved] A displacement shorter than `MIN_DISPLACEMENT` has no direction; the robot's
    true heading is used instead.
    """
    delta = np.asarray(positions) - np.asarray(prev_positions)
    moved = _norm(delta) >= MIN_DISPLACEMENT
    angles = np.arctan2(delta[:, 1], delta[:, 0])
    return angles if moved.all() else np.where(moved, angles, headings)


def commanded_speed(
    positions: np.ndarray, predicted_target: np.ndarray, target_speed: float, params: Params
) -> np.ndarray:
    """Eqs. 9-10: translational speed v_i(t_n), shape (N,) [m/s].

    `v = kf·|v_g| + (l_i − Dr)/(km·Dr)·kp·vmax` with `l_i = |ĝ − p_i(t_n)|`, limited to
    `[0, vmax]` ([resolved] the lower bound is SPEC's).
    """
    distance = _norm(np.asarray(predicted_target) - np.asarray(positions))
    p = params
    gain = p.kp * p.vmax / (p.km * p.Dr)  # scalars folded first: two array operations, not five
    raw = distance * gain + (p.kf * target_speed - p.Dr * gain)
    return np.minimum(np.maximum(raw, 0.0), p.vmax)


class Estimates(NamedTuple):
    """What every robot derives from a `GameState` before deciding (Eqs. 5-10, slots)."""

    predicted_target: np.ndarray  #: ĝ, Eq. 6, shape (2,) [m]
    target_speed: float  #: |v_g|, Eq. 5 [m/s]
    speed: np.ndarray  #: v_i(t_n), Eqs. 9-10, shape (N,) [m/s]
    route_direction: np.ndarray  #: Θ_i, Eq. 7, shape (N,) [rad]
    slots: np.ndarray  #: p'_i about ĝ ([resolved]), shape (N, 2) [m]


def estimate(state: GameState) -> Estimates:
    """Eqs. 5-10 and the formation slots about the predicted target, for one state."""
    p = state.params
    g_hat = predict_target(state.target, state.prev_target)
    v_g = target_velocity(state.target, state.prev_target, p.dt)
    target_speed = math.hypot(*v_g.tolist())
    heading = slot_heading(g_hat, state.target, state.target_heading)
    return Estimates(
        predicted_target=g_hat,
        target_speed=target_speed,
        speed=commanded_speed(state.positions, g_hat, target_speed, p),
        route_direction=route_directions(state.positions, state.prev_positions, state.headings),
        slots=formation_slots(g_hat, heading, state.formation_offsets),
    )


def predict_positions(state: GameState, estimates: Estimates | None = None) -> np.ndarray:
    """Eq. 11: each robot's position after one period for each action, shape (N, 3, 2) [m].

    The previous command (v_i(t_{n−1}), ω_i(t_{n−1})) acts for T0, then the new speed
    (Eq. 9) with ω_d for dt − T0; headings follow Eq. 7's route direction.
    """
    est = state.estimates if estimates is None else estimates
    p = state.params
    return _predict_kernel(state.positions, est.route_direction, state.prev_v, state.prev_omega, est.speed,
                           OMEGAS, p.T0, p.dt)


@njit(cache=True, nogil=True)
def _predict_kernel(
    positions: np.ndarray, route_direction: np.ndarray, prev_v: np.ndarray, prev_omega: np.ndarray,
    speed: np.ndarray, omegas: np.ndarray, t0: float, dt: float,
) -> np.ndarray:  # pragma: no cover - compiled; checked against the closed form in the tests
    """Eq. 11 for every robot and action, (N, A, 2)."""
    n, tail = positions.shape[0], dt - t0
    out = np.empty((n, omegas.shape[0], 2))
    for i in range(n):
        a = route_direction[i] + prev_omega[i] * t0  # heading after the delay phase
        x = positions[i, 0] + prev_v[i] * t0 * math.cos(a)
        y = positions[i, 1] + prev_v[i] * t0 * math.sin(a)
        for d in range(omegas.shape[0]):
            b = a + omegas[d] * tail
            out[i, d, 0] = x + speed[i] * tail * math.cos(b)
            out[i, d, 1] = y + speed[i] * tail * math.sin(b)
    return out


def team_centre(positions: np.ndarray) -> np.ndarray:
    """Eqs. 4 and 12: the mean of robot positions over the robot axis (-2), shape (..., 2)."""
    return positions.sum(axis=-2) / positions.shape[-2]  # sum/n: np.mean costs ~3 µs more


def slot_heading(anchor: np.ndarray, target: np.ndarray, fallback: float) -> float:
    """[resolved] Direction of `anchor − target` [rad], or `fallback` when they coincide."""
    dx, dy = (np.asarray(anchor) - np.asarray(target)).tolist()
    if math.hypot(dx, dy) < MIN_DISPLACEMENT:
        return float(fallback)
    return math.atan2(dy, dx)


def formation_slots(anchor: np.ndarray, heading: float, offsets: np.ndarray) -> np.ndarray:
    """[resolved] Desired slots p'_i = anchor + R(heading)·f_i, shape (N, 2) [m]."""
    # rotation as a complex product: (f_x + i f_y)·e^{i·heading}
    turned = np.ascontiguousarray(offsets, dtype=float).view(complex) * complex(math.cos(heading), math.sin(heading))
    return np.asarray(anchor) + turned.view(float)


def polygon_formation(n_robots: int, radius: float = 0.78) -> np.ndarray:
    """[resolved] Default offsets: a regular N-gon around the target, robot 0 behind, (N, 2).

    `f_i = r·(cos(π + 2πi/N), sin(π + 2πi/N))` in the target's frame (x forward) [m].
    """
    angles = np.pi + 2.0 * np.pi * np.arange(n_robots) / n_robots
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)


# --- Costs (Eqs. 13-18) ---------------------------------------------------------------------


def cost_terms(
    robots: np.ndarray,
    target: np.ndarray,
    obstacles: np.ndarray,
    slots: np.ndarray,
    iref3: np.ndarray,
) -> np.ndarray:
    """Eqs. 15-18: the four cost elements of every robot, for a batch of team configurations.

    Args:
        robots: robot positions, shape (K, N, 2): K configurations (joint actions) of N robots.
        target: the target point the costs refer to, shape (2,).
        obstacles: obstacle centres, shape (M, 2) (M may be 0).
        slots: desired formation slots p'_i, shape (N, 2).
        iref3: Iref3_i, shape (N,).

    Returns:
        Array of shape (K, N, 4) holding (I1, I2, I3, I4) for each configuration and robot:
        I1 = 1 / max(ε, min distance to other robots, obstacles and the target) (Eq. 15),
        I2 = |q_i − c| (Eq. 16), I3 = ||c − g| − Iref3_i| (Eq. 17), I4 = |q_i − p'_i| (Eq. 18).
    """
    robots = np.ascontiguousarray(robots, dtype=float)
    obstacles = np.ascontiguousarray(obstacles, dtype=float).reshape(-1, 2)
    terms = np.empty(robots.shape[:2] + (4,))
    _cost_terms_kernel(robots, np.asarray(target, dtype=float), obstacles, np.asarray(slots, dtype=float),
                       np.asarray(iref3, dtype=float), terms)
    return terms


@njit(cache=True, nogil=True)
def _cost_terms_kernel(
    robots: np.ndarray, target: np.ndarray, obstacles: np.ndarray, slots: np.ndarray, iref3: np.ndarray,
    terms: np.ndarray,
) -> None:  # pragma: no cover - compiled; checked against hand-computed values in the tests
    """`cost_terms` written into `terms` (K, N, 4), one configuration and robot at a time."""
    k, n = robots.shape[0], robots.shape[1]
    for c in range(k):
        cx, cy = 0.0, 0.0
        for i in range(n):
            cx += robots[c, i, 0]
            cy += robots[c, i, 1]
        cx, cy = cx / n, cy / n  # Eq. 12
        centre_to_target = _distance(cx, cy, target[0], target[1])
        for i in range(n):
            x, y = robots[c, i, 0], robots[c, i, 1]
            nearest = _nearest_static(x, y, target, obstacles)
            for j in range(n):
                if j != i:
                    nearest = min(nearest, _distance(x, y, robots[c, j, 0], robots[c, j, 1]))
            terms[c, i, 0] = 1.0 / max(EPS_DISTANCE, nearest)  # Eq. 15
            terms[c, i, 1] = _distance(x, y, cx, cy)  # Eq. 16
            terms[c, i, 2] = abs(centre_to_target - iref3[i])  # Eq. 17
            terms[c, i, 3] = _distance(x, y, slots[i, 0], slots[i, 1])  # Eq. 18


def weighted_cost(terms: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Eq. 14: I_i = Σ_k K_k,i · I_k,i, for terms (..., N, 4) and weights (N, 4) → (..., N)."""
    return (terms * weights).sum(axis=-1)


def cost_tensor(state: GameState) -> np.ndarray:
    """Eqs. 13-18 over every joint action: C[i, d_1, …, d_N] = I_i(d), shape (N, 3, …, 3).

    The predicted positions (Eq. 11) give per-(robot, action) tables: nearest obstacle or
    target (Eq. 15), distance to the slot (Eq. 18), robot-robot distances; the compiled loop
    over the 3^N joint actions (`_joint_costs`) adds the team centre (Eq. 12) of each.
    `cost_terms` states the same equations per configuration; the tests check both against
    plain loops.
    """
    n = state.n_robots
    if not 1 <= n <= MAX_TENSOR_ROBOTS:
        raise ValueError(
            f"cost_tensor supports 1..{MAX_TENSOR_ROBOTS} robots (3^N joint actions), got N={n}"
        )
    est = state.estimates
    q = predict_positions(state, est)  # (N, 3, 2), Eq. 11
    costs = _joint_costs(q, state.obstacles, est.predicted_target, est.slots, state.iref3, state.params.weights(n))
    return costs.reshape((n,) + (N_ACTIONS,) * n)


@njit(cache=True, nogil=True)
def _joint_costs(
    q: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
    iref3: np.ndarray, weights: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled; checked against loops in the tests
    """I_i(d) for every joint action d in C order, shape (N, A^N) (Eqs. 12, 14-18).

    Args: q (N, A, 2) predicted positions (Eq. 11); obstacles (M, 2); g_hat (2,) the
    predicted target; slots (N, 2); iref3 (N,); weights (N, 4) [m, -].
    """
    n, a = q.shape[0], N_ACTIONS  # a compile-time constant: the short loops unroll
    na = n * a
    # tables over r = i·A + d_i: position, the inverse distance to the nearest of target and
    # obstacles (Eq. 15: I1 = 1/max(ε, nearest) is the largest inverse, so the loop needs no
    # division), the weighted slot distance (Eq. 18), and robot-robot inverses per (r, s)
    qx, qy, inv_static, slot_term = np.empty(na), np.empty(na), np.empty(na), np.empty(na)
    for i in range(n):
        for di in range(a):
            x, y = q[i, di, 0], q[i, di, 1]
            r = i * a + di
            qx[r], qy[r] = x, y
            inv_static[r] = 1.0 / max(EPS_DISTANCE, _nearest_static(x, y, g_hat, obstacles))
            slot_term[r] = weights[i, 3] * _distance(x, y, slots[i, 0], slots[i, 1])
    inv_pair = np.empty((na, na))
    for r in range(na):
        for s in range(na):
            inv_pair[r, s] = 1.0 / max(EPS_DISTANCE, _distance(qx[r], qy[r], qx[s], qy[s]))
    total = a ** n
    out = np.empty((n, total))
    last = n - 1
    d = np.zeros(n, dtype=np.int64)  # robots 0..N-2 advance like an odometer (C order)
    rows = np.empty(n, dtype=np.int64)  # r = i·A + d_i of robots 0..N-2 in this prefix
    inv_near = np.empty(n)
    cx, cy, tt, inv_last = np.empty(a), np.empty(a), np.empty(a), np.empty(a)
    w0, w1, w2 = weights[:, 0].copy(), weights[:, 1].copy(), weights[:, 2].copy()
    for prefix in range(a ** last):
        # what does not depend on the last robot's action: partial centre, inverses among the others
        px, py = 0.0, 0.0
        for i in range(last):
            r = i * a + d[i]
            rows[i] = r
            px += qx[r]
            py += qy[r]
            inv_near[i] = inv_static[r]
        for i in range(last):
            ri = rows[i]
            for j in range(i + 1, last):
                v = inv_pair[ri, rows[j]]
                inv_near[i] = max(inv_near[i], v)
                inv_near[j] = max(inv_near[j], v)
        lb = last * a  # then the last robot's A actions: centre (Eq. 12) and its distance to ĝ
        for b in range(a):
            cx[b] = (px + qx[lb + b]) / n
            cy[b] = (py + qy[lb + b]) / n
            tt[b] = _distance(cx[b], cy[b], g_hat[0], g_hat[1])
            inv_last[b] = inv_static[lb + b]
        base = prefix * a
        for i in range(last):
            ri = rows[i]
            x, y, st, ni = qx[ri], qy[ri], slot_term[ri], inv_near[i]
            for b in range(a):
                v = inv_pair[ri, lb + b]
                inv_last[b] = max(inv_last[b], v)
                out[i, base + b] = (w0[i] * max(ni, v) + w1[i] * _distance(x, y, cx[b], cy[b])  # Eqs. 14-16
                                    + w2[i] * abs(tt[b] - iref3[i]) + st)  # Eqs. 17-18
        for b in range(a):
            r = lb + b
            out[last, base + b] = (w0[last] * inv_last[b] + w1[last] * _distance(qx[r], qy[r], cx[b], cy[b])
                                   + w2[last] * abs(tt[b] - iref3[last]) + slot_term[r])
        k = last - 1
        while k >= 0:
            d[k] += 1
            if d[k] < a:
                break
            d[k] = 0
            k -= 1
    return out


def realised_slots(state: GameState) -> np.ndarray:
    """[resolved] Formation slots about the real target with its route heading, (N, 2) [m]."""
    return formation_slots(state.target, state.target_heading, state.formation_offsets)


def realised_cost_terms(state: GameState) -> np.ndarray:
    """[resolved] The four cost elements on the real positions (the reward's basis), (N, 4)."""
    terms = cost_terms(
        state.positions[None], state.target, state.obstacles, realised_slots(state), state.iref3
    )
    return terms[0]


def realised_costs(state: GameState) -> np.ndarray:
    """[resolved] I_i evaluated on the real state (reward_i = −I_i), shape (N,)."""
    return weighted_cost(realised_cost_terms(state), state.params.weights(state.n_robots))
