"""Compiled (numba) forms of the model's loops: Eq. 11, Eqs. 12-18 per configuration and over
all joint actions, and the observation vector.

Each kernel computes exactly what a readable definition states — `model.predicted_positions_reference`,
`model.cost_elements`, `model.cost_tensor_reference`, `observations.observations_reference` — and
is tested equal to it (tests/test_model.py, tests/test_observations.py). Read the definitions to
learn the model; read this module to see how it is made fast. Speed notes sit in each kernel's
docstring: with a handful of robots, numpy would spend hundreds of small array operations per
step on these loops, while compiled scalar loops take microseconds.

All kernels are `cache=True`: they compile on first use (a few seconds) and are then loaded from
numba's on-disk cache.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import first_use

#: Floor on distances inside I1 (Eq. 15); the same constant as `model.EPS_DISTANCE`.
EPS_DISTANCE = 1e-9
#: Actions per robot; a compile-time constant, so the short loops over actions unroll.
N_ACTIONS = 3


@njit(cache=True, nogil=True)
def distance(ax: float, ay: float, bx: float, by: float) -> float:  # pragma: no cover - compiled
    """Euclidean distance; `sqrt` rather than `hypot`, whose overflow care is ~5x slower."""
    dx, dy = ax - bx, ay - by  # products, as numba compiles ** 2 (Python's ** calls pow(), a last bit apart)
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True, nogil=True)
def centre(points: np.ndarray) -> tuple[float, float]:  # pragma: no cover - compiled
    """Eqs. 4 and 12: the mean of the (N, 2) points."""
    n = points.shape[0]
    cx, cy = 0.0, 0.0
    for j in range(n):
        cx += points[j, 0]
        cy += points[j, 1]
    return cx / n, cy / n


@njit(cache=True, nogil=True)
def nearest_static(x: float, y: float, target: np.ndarray, obstacles: np.ndarray,
                   gaps: np.ndarray) -> float:  # pragma: no cover
    """Distance from (x, y) to the nearest of the target and the obstacles (Eq. 15) [m], each
    less its gap (`gaps` = (robot-robot, robot-target, robot-obstacle); zeros: centre distances)."""
    nearest = distance(x, y, target[0], target[1]) - gaps[1]
    for o in range(obstacles.shape[0]):
        nearest = min(nearest, distance(x, y, obstacles[o, 0], obstacles[o, 1]) - gaps[2])
    return nearest


@njit(cache=True, nogil=True)
def nearest_to(q: np.ndarray, i: int, x: float, y: float, target: np.ndarray, obstacles: np.ndarray,
               gaps: np.ndarray) -> float:  # pragma: no cover
    """Eq. 15's nearest distance for robot i at (x, y): the target, the obstacles and the other
    robots q[j] (j != i), each less its gap.

    The robots' nearest is found on squared distances with one square root at the end: the
    same bits as the minimum of `distance(...) − gap` (sqrt and subtracting one gap are
    monotone and correctly rounded), at a third of the cost, which is what a large team's
    best-response search spends its time on."""
    nearest_sq = math.inf
    for j in range(q.shape[0]):
        if j != i:
            dx, dy = x - q[j, 0], y - q[j, 1]
            nearest_sq = min(nearest_sq, dx * dx + dy * dy)
    return min(nearest_static(x, y, target, obstacles, gaps), math.sqrt(nearest_sq) - gaps[0])


@njit(cache=True, nogil=True)
def weighted_cost(weights: np.ndarray, i: int, i1: float, i2: float, i3: float, i4: float) -> float:  # pragma: no cover
    """Eq. 14 for robot i: K1·I1 + K2·I2 + K3·I3 + K4·I4, summed in that order (as numpy's
    `(terms * weights).sum(-1)` does, so both give the same bits)."""
    return weights[i, 0] * i1 + weights[i, 1] * i2 + weights[i, 2] * i3 + weights[i, 3] * i4


@njit(cache=True, nogil=True)
def predict_positions(
    positions: np.ndarray, route_direction: np.ndarray, prev_v: np.ndarray, prev_omega: np.ndarray,
    speed: np.ndarray, omegas: np.ndarray, t0: float, dt: float,
) -> np.ndarray:  # pragma: no cover - compiled; tested against model.predicted_positions_reference
    """Eq. 11 for every robot and action, shape (N, A, 2)."""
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


@njit(cache=True, nogil=True)
def cost_terms(
    robots: np.ndarray, target: np.ndarray, obstacles: np.ndarray, slots: np.ndarray, iref3: np.ndarray,
    gaps: np.ndarray, terms: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested against model.cost_elements
    """`model.cost_elements` for K configurations: robots (K, N, 2) → terms (K, N, 4), in place."""
    k, n = robots.shape[0], robots.shape[1]
    for c in range(k):
        cx, cy = centre(robots[c])
        centre_to_target = distance(cx, cy, target[0], target[1])
        for i in range(n):
            x, y = robots[c, i, 0], robots[c, i, 1]
            terms[c, i, 0] = 1.0 / max(EPS_DISTANCE, nearest_to(robots[c], i, x, y, target, obstacles, gaps))
            terms[c, i, 1] = distance(x, y, cx, cy)
            terms[c, i, 2] = abs(centre_to_target - iref3[i])
            terms[c, i, 3] = distance(x, y, slots[i, 0], slots[i, 1])


@njit(cache=True, nogil=True)
def _single_action_tables(q: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
                          gaps: np.ndarray) -> tuple:  # pragma: no cover - compiled
    """`joint_costs`' tables over r = i·A + d_i: each robot's predicted x and y, its inverse
    distance to the nearest of target and obstacles, its slot distance, and the robot-robot
    inverses for each pair (r, s)."""
    n, a = q.shape[0], N_ACTIONS
    na = n * a
    qx, qy, inv_static, slot_distance = np.empty(na), np.empty(na), np.empty(na), np.empty(na)
    for i in range(n):
        for di in range(a):
            x, y = q[i, di, 0], q[i, di, 1]
            r = i * a + di
            qx[r], qy[r] = x, y
            inv_static[r] = 1.0 / max(EPS_DISTANCE, nearest_static(x, y, g_hat, obstacles, gaps))
            slot_distance[r] = distance(x, y, slots[i, 0], slots[i, 1])
    inv_pair = np.empty((na, na))
    for r in range(na):
        for s in range(na):
            inv_pair[r, s] = 1.0 / max(EPS_DISTANCE, distance(qx[r], qy[r], qx[s], qy[s]) - gaps[0])
    return qx, qy, inv_static, slot_distance, inv_pair


@njit(cache=True, nogil=True)
def joint_costs(
    q: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
    iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled; tested against model.cost_tensor_reference
    """I_i(d) for every joint action d in C order, shape (N, A^N): `model.cost_tensor_reference`.

    Args: q (N, A, 2) predicted positions (Eq. 11); obstacles (M, 2); g_hat (2,) the
    predicted target; slots (N, 2); iref3 (N,); weights (N, 4); gaps (3,) subtracted from
    robot-robot, robot-target and robot-obstacle distances in Eq. 15 (zeros: centre distances).

    How it is fast (17 µs for 729 joint actions × 6 robots; a structure-of-arrays variant was
    slower): everything that depends on one robot's action alone is tabulated once over
    r = i·A + d_i — the position, the inverse distance to the nearest of target and obstacles
    (I1 = 1/max(ε, nearest) is the largest inverse, so the inner loop needs no division), the
    slot distance — and the robot-robot inverses once per pair (r, s). The joint actions are
    walked as an odometer over robots 0..N-2, with the last robot's A actions innermost: what
    does not depend on the last robot (the partial team centre, the inverses among the others)
    is computed once per prefix, so the team centre (Eq. 12) is a running sum, not `centre`.
    """
    n, a = q.shape[0], N_ACTIONS
    qx, qy, inv_static, slot_distance, inv_pair = _single_action_tables(q, obstacles, g_hat, slots, gaps)
    out = np.empty((n, a ** n))
    last = n - 1
    d = np.zeros(n, dtype=np.int64)  # actions of robots 0..N-2 (odometer, C order)
    rows = np.empty(n, dtype=np.int64)  # r = i·A + d_i of robots 0..N-2 in this prefix
    inv_near = np.empty(n)
    cx, cy, tt, inv_last = np.empty(a), np.empty(a), np.empty(a), np.empty(a)
    for prefix in range(a ** last):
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
        lb = last * a
        for b in range(a):  # the last robot's actions: team centre and its distance to ĝ
            cx[b] = (px + qx[lb + b]) / n
            cy[b] = (py + qy[lb + b]) / n
            tt[b] = distance(cx[b], cy[b], g_hat[0], g_hat[1])
            inv_last[b] = inv_static[lb + b]
        base = prefix * a
        for i in range(last):
            ri = rows[i]
            x, y, sd, ni = qx[ri], qy[ri], slot_distance[ri], inv_near[i]
            for b in range(a):
                v = inv_pair[ri, lb + b]
                inv_last[b] = max(inv_last[b], v)
                out[i, base + b] = weighted_cost(
                    weights, i, max(ni, v), distance(x, y, cx[b], cy[b]), abs(tt[b] - iref3[i]), sd
                )
        for b in range(a):
            r = lb + b
            out[last, base + b] = weighted_cost(
                weights, last, inv_last[b], distance(qx[r], qy[r], cx[b], cy[b]), abs(tt[b] - iref3[last]),
                slot_distance[r],
            )
        k = last - 1
        while k >= 0:
            d[k] += 1
            if d[k] < a:
                break
            d[k] = 0
            k -= 1
    return out


@njit(cache=True, nogil=True)
def chosen_positions(predicted: np.ndarray, profile: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Each robot's predicted position under `profile`, (N, 2)."""
    n = predicted.shape[0]
    q = np.empty((n, 2))
    for i in range(n):
        q[i, 0], q[i, 1] = predicted[i, profile[i], 0], predicted[i, profile[i], 1]
    return q


@njit(cache=True, nogil=True)
def single_cost_parts(predicted: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
                      gaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """What robot i's cost at its predicted position p̂_{i,b} takes from i and b alone, (N, A)
    each: the distance to the nearest of target and obstacles (Eq. 15, less their gaps) and to
    its slot (Eq. 18), computed once per decision instead of once per evaluation of a cost."""
    n, a = predicted.shape[0], predicted.shape[1]
    static, slot_distance = np.empty((n, a)), np.empty((n, a))
    for i in range(n):
        for b in range(a):
            x, y = predicted[i, b, 0], predicted[i, b, 1]
            static[i, b] = nearest_static(x, y, g_hat, obstacles, gaps)
            slot_distance[i, b] = distance(x, y, slots[i, 0], slots[i, 1])
    return static, slot_distance


@njit(cache=True, nogil=True)
def single_cost(q: np.ndarray, i: int, b: int, x: float, y: float, cx: float, cy: float, g_hat: np.ndarray,
                iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, static: np.ndarray,
                slot_distance: np.ndarray) -> float:  # pragma: no cover - compiled
    """Robot i's cost (Eq. 14) at its predicted position (x, y) = p̂_{i,b} with the others at
    q[j] (j != i) and the team centre (cx, cy); the parts that depend on (i, b) alone come from
    `single_cost_parts`. The nearest robot is found on squared distances, one square root at
    the end (the same bits as the minimum of the distances: sqrt is monotone and correctly
    rounded)."""
    nearest_sq = math.inf
    for j in range(q.shape[0]):
        if j != i:
            dx, dy = x - q[j, 0], y - q[j, 1]
            nearest_sq = min(nearest_sq, dx * dx + dy * dy)
    near = min(static[i, b], math.sqrt(nearest_sq) - gaps[0])
    return weighted_cost(weights, i, 1.0 / max(EPS_DISTANCE, near), distance(x, y, cx, cy),
                         abs(distance(cx, cy, g_hat[0], g_hat[1]) - iref3[i]), slot_distance[i, b])


@njit(cache=True, nogil=True)
def profile_costs(
    predicted: np.ndarray, profile: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
    iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled; tested against model.cost_tensor
    """Every robot's cost for one joint action (`model.profile_costs`): predicted (N, A, 2),
    profile (N,) → (N,). O(N²), no 3^N."""
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    return profile_costs_using(predicted, profile, g_hat, iref3, weights, gaps, static, slot_distance)


@njit(cache=True, nogil=True)
def deviation_costs(
    predicted: np.ndarray, profile: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
    iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled; tested against model.cost_tensor
    """Robot i's cost for each of its actions b with the others held at `profile`
    (`model.deviation_costs`): (N, A). O(A·N²), no 3^N: the team centre moves by the deviation
    only, (q_b − q_i)/N."""
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    return deviation_costs_using(predicted, profile, g_hat, iref3, weights, gaps, static, slot_distance)


@njit(cache=True, nogil=True)
def deviation_costs_using(predicted: np.ndarray, profile: np.ndarray, g_hat: np.ndarray, iref3: np.ndarray,
                          weights: np.ndarray, gaps: np.ndarray, static: np.ndarray,
                          slot_distance: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """`model.deviation_costs` (the kernel's arithmetic) with `single_cost_parts` given."""
    n, a = predicted.shape[0], predicted.shape[1]
    q = chosen_positions(predicted, profile)
    sx, sy = 0.0, 0.0
    for j in range(n):
        sx += q[j, 0]
        sy += q[j, 1]
    out = np.empty((n, a))
    for i in range(n):
        for b in range(a):
            x, y = predicted[i, b, 0], predicted[i, b, 1]
            cx, cy = (sx - q[i, 0] + x) / n, (sy - q[i, 1] + y) / n
            out[i, b] = single_cost(q, i, b, x, y, cx, cy, g_hat, iref3, weights, gaps, static, slot_distance)
    return out


@njit(cache=True, nogil=True)
def profile_costs_using(predicted: np.ndarray, profile: np.ndarray, g_hat: np.ndarray, iref3: np.ndarray,
                        weights: np.ndarray, gaps: np.ndarray, static: np.ndarray,
                        slot_distance: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """`model.profile_costs` (the kernel's arithmetic) with `single_cost_parts` given."""
    q = chosen_positions(predicted, profile)
    cx, cy = centre(q)
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        out[i] = single_cost(q, i, profile[i], q[i, 0], q[i, 1], cx, cy, g_hat, iref3, weights, gaps, static,
                             slot_distance)
    return out


@njit(cache=True, nogil=True)
def fill_observations(
    out: np.ndarray, positions: np.ndarray, headings: np.ndarray, prev_v: np.ndarray, prev_omega: np.ndarray,
    speed: np.ndarray, target: np.ndarray, g_hat: np.ndarray, slots: np.ndarray, obstacles: np.ndarray,
    obs_fields: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested against observations.observations_reference
    """Writes `ObservationLayout`'s fields row by row; speeds and turn rates come normalised.
    `obs_fields` = (K obstacles, k robots or −1 for every other robot in index order, 1 to add
    the observed robots' headings and commands), as `ObservationLayout.fields()` gives them.

    Compiled because with numpy this small gather-and-rotate costs ~30 array operations per
    step; the K nearest obstacles (and k nearest robots) are found by passes of selection."""
    fill_observations_using(out, positions, headings, prev_v, prev_omega, speed, target, g_hat, slots, obstacles,
                            obs_fields, np.zeros(max(obstacles.shape[0], positions.shape[0]), dtype=np.bool_))


@njit(cache=True, nogil=True)
def fill_observations_using(
    out: np.ndarray, positions: np.ndarray, headings: np.ndarray, prev_v: np.ndarray, prev_omega: np.ndarray,
    speed: np.ndarray, target: np.ndarray, g_hat: np.ndarray, slots: np.ndarray, obstacles: np.ndarray,
    obs_fields: np.ndarray, taken: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested against observations.observations_reference
    """`fill_observations` with its scratch array (max(M, N),) bool given: the batched engine
    calls it for thousands of worlds per step, where an allocation per call would cost ~10 %
    of a step."""
    n = positions.shape[0]
    m = obstacles.shape[0]
    k_obstacles, k_robots, robot_state = obs_fields[0], obs_fields[1], obs_fields[2] != 0
    k = min(k_obstacles, m)
    nearest_robots = k_robots >= 0
    r_slots = k_robots if nearest_robots else n - 1  # places for other robots
    r_seen = min(r_slots, n - 1)
    cx, cy = centre(positions)
    for i in range(n):
        px, py = positions[i, 0], positions[i, 1]
        c, s = math.cos(headings[i]), math.sin(headings[i])
        row = out[i]
        row[0], row[1], row[2], row[3], row[4] = c, s, prev_v[i], prev_omega[i], speed[i]
        col = 5

        def put(x: float, y: float, col: int) -> int:  # rotation by −θ_i into the robot's frame
            row[col] = c * (x - px) + s * (y - py)
            row[col + 1] = c * (y - py) - s * (x - px)
            return col + 2

        col = put(target[0], target[1], col)
        col = put(g_hat[0], g_hat[1], col)
        col = put(slots[i, 0], slots[i, 1], col)
        col = put(cx, cy, col)
        taken[:] = False
        taken[i] = True
        for t in range(r_seen):  # the other robots: in index order, or the k nearest first (ties: lower index)
            best = -1
            if nearest_robots:
                best_d = math.inf
                for j in range(n):
                    dx, dy = positions[j, 0] - px, positions[j, 1] - py
                    d = dx * dx + dy * dy
                    if not taken[j] and d < best_d:
                        best, best_d = j, d
            else:
                best = t if t < i else t + 1
            taken[best] = True
            put(positions[best, 0], positions[best, 1], col + 2 * t)
            at = col + 2 * r_slots
            if robot_state:  # robot_headings (egocentric: θ_j − θ_i), robot_commands
                cj, sj = math.cos(headings[best]), math.sin(headings[best])
                row[at + 2 * t], row[at + 2 * t + 1] = c * cj + s * sj, c * sj - s * cj
                row[at + 2 * r_slots + 2 * t], row[at + 2 * r_slots + 2 * t + 1] = prev_v[best], prev_omega[best]
                at += 4 * r_slots
            if nearest_robots:
                row[at + t] = 1.0  # robot_mask
        col += 2 * r_slots + (4 * r_slots if robot_state else 0) + (r_slots if nearest_robots else 0)
        taken[:] = False
        for t in range(k):  # the k nearest obstacles, nearest first (ties: lower index)
            best, best_d = -1, math.inf
            for o in range(m):
                dx, dy = obstacles[o, 0] - px, obstacles[o, 1] - py
                d = dx * dx + dy * dy
                if not taken[o] and d < best_d:
                    best, best_d = o, d
            taken[best] = True
            put(obstacles[best, 0], obstacles[best, 1], col + 2 * t)
            row[col + 2 * k_obstacles + t] = 1.0  # obstacle_mask


first_use.register(__name__, "gt_tracking_env.env:first_use_workload")  # interpreted until compiled, on a first use
