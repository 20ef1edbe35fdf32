"""Compiled (numba) loops of the equilibrium rules: regrets over all profiles, the candidate
set, the Eq. 23 scores, and the whole Nash decision in one call; then, for large teams, the
best-response search and the team optimum's coordinate descent on the model's geometry.

`baselines.equilibria` states the rules and calls these; each result is tested equal to the
brute-force definitions there (`regret_reference`, `nash_reference`,
`best_response_reference`, ...). Profiles are flattened in C order: `c` has shape (N, F) with
F = A_1·…·A_N.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gt_tracking_env import first_use
from gt_tracking_env._kernels import (
    EPS_DISTANCE, chosen_positions, deviation_costs, deviation_costs_using, distance, nearest_static, nearest_to,
    profile_costs, profile_costs_using, single_cost, single_cost_parts, weighted_cost,
)


@njit(cache=True, nogil=True)
def regrets(c: np.ndarray, shape: np.ndarray, players: np.ndarray) -> np.ndarray:  # pragma: no cover
    """ρ(d) over the flattened profiles; `shape` holds the action counts, `players` the
    (valid, checked by the caller) players whose deviations count.

    For player i, the profiles that differ only in d_i lie `stride` apart in the flat order,
    so each such line of A_i profiles is visited once: its minimum, then the gaps to it. The
    env's case A = 3 is unrolled (40 % faster than the general loop)."""
    n, total = c.shape
    rho = np.zeros(total)
    for i in players:
        row = c[i]
        a = shape[i]
        stride = 1
        for k in range(i + 1, n):
            stride *= shape[k]
        for start in range(0, total, stride * a):
            for base in range(start, start + stride):
                if a == 3:
                    x0, x1, x2 = row[base], row[base + stride], row[base + 2 * stride]
                    best = min(x0, min(x1, x2))
                    rho[base] = max(rho[base], x0 - best)
                    rho[base + stride] = max(rho[base + stride], x1 - best)
                    rho[base + 2 * stride] = max(rho[base + 2 * stride], x2 - best)
                    continue
                best = row[base]
                for t in range(1, a):
                    best = min(best, row[base + t * stride])
                for t in range(a):
                    rho[base + t * stride] = max(rho[base + t * stride], row[base + t * stride] - best)
    return rho


@njit(cache=True, nogil=True)
def candidates(rho: np.ndarray, tol: float) -> tuple[np.ndarray, float]:  # pragma: no cover
    """Pure equilibria (ρ <= tol), or the minimal-regret profiles when none exists
    ([resolved]): a boolean mask and ε (0 when a pure equilibrium exists)."""
    best = rho.min()
    if best <= tol:
        return rho <= tol, 0.0
    return rho <= best + tol, best


@njit(cache=True, nogil=True)
def selection_scores(c: np.ndarray) -> np.ndarray:  # pragma: no cover
    """Eqs. 23-24 over flattened profiles: Σ_i (I_i + |I_i − mean_j I_j|), c (P, F) → (F,)."""
    p, total = c.shape
    out = np.zeros(total)
    for f in range(total):
        mean = 0.0
        for i in range(p):
            mean += c[i, f]
        mean /= p
        for i in range(p):
            out[f] += c[i, f] + abs(c[i, f] - mean)
    return out


@njit(cache=True, nogil=True)
def best_scored(c: np.ndarray, tol: float) -> int:  # pragma: no cover
    """Index of the smallest Eq. 23 score among the columns of c (P, K); ties within `tol`
    go to the first (the lexicographically smallest profile, as columns are ascending)."""
    scores = selection_scores(c)
    best = scores.min()
    for k in range(scores.shape[0]):
        if scores[k] <= best + tol:
            return k
    return 0


@njit(cache=True, nogil=True)
def nash(c: np.ndarray, shape: np.ndarray, tol: float):  # pragma: no cover
    """The Nash decision on flattened profiles c (N, F) in one compiled call: (chosen flat
    index, ε, candidate flat indices ascending, ρ per profile). Scores only the candidates,
    and skips scoring when there is one."""
    rho = regrets(c, shape, np.arange(c.shape[0]))
    mask, eps = candidates(rho, tol)
    found = np.flatnonzero(mask)
    choice = found[0] if len(found) == 1 else found[best_scored(c[:, found], tol)]
    return choice, eps, found, rho


# --- Best-response search on the model's geometry (large teams: no 3^N tensor) -------------
#
# These read a `model.PredictedGame` (predicted positions p̂_{i,d} and what the costs depend
# on) and evaluate single costs I_i(b, d_−i) through the model's own compiled cost
# (`gt_tracking_env._kernels.single_cost`), O(N) each. `equilibria.best_response_reference`
# states the same dynamics on a cost tensor; the tests check that both walk the same path.

#: Relative tolerance of ties and zero regret (docs/model.md: tol = 1e-12·max(1, |C|max)).
RELATIVE_TOL = 1e-12


@njit(cache=True, nogil=True)
def best_response_path(
    predicted: np.ndarray, movers: np.ndarray, start: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray,
    slots: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, max_sweeps: int,
    known: np.ndarray,
):  # pragma: no cover - compiled; tested against equilibria.best_response_reference
    """Best-response dynamics from `start` (N,): in each sweep the robots with `movers[i]`, in
    index order, each take their best action against the others' current ones — keeping the
    current action when it is within tol of the best, else the lowest-index best. Stops when a
    sweep changes nothing (status 0: converged), when a sweep ends at a profile an earlier
    sweep ended at (1: cycle), after `max_sweeps` (2: budget), or when a sweep ends at one of
    the `known` profiles (K, N) — another start's path, whose end this one would repeat
    (3: merged, its last row the known profile).

    Returns (path, status, rho, tol): path (S + 1, N) holds the start and the profile after
    each of the S sweeps; rho and tol are the converged profile's regret over the movers and
    its tolerance, read off the last sweep (which evaluated every mover's three costs at that
    very profile, as `profile_regret` does; inf otherwise). A sweep costs 3·N single-cost
    evaluations of O(N + M) each; the team centre is kept as a running sum, so a deviation
    moves it by (q_b − q_i)/N."""
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    return best_response_path_using(predicted, movers, start, obstacles, g_hat, slots, iref3, weights, gaps,
                                    max_sweeps, known, static, slot_distance)


@njit(cache=True, nogil=True)
def best_response_path_using(
    predicted: np.ndarray, movers: np.ndarray, start: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray,
    slots: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, max_sweeps: int,
    known: np.ndarray, static: np.ndarray, slot_distance: np.ndarray,
):  # pragma: no cover - compiled; tested against equilibria.best_response_reference
    """`best_response_path` with `single_cost_parts` given (a search computes them once)."""
    n, a = predicted.shape[0], predicted.shape[1]
    d = start.copy()
    q = chosen_positions(predicted, d)
    path = np.empty((max_sweeps + 1, n), dtype=np.int64)
    path[0] = d
    costs = np.empty(a)
    for sweep in range(1, max_sweeps + 1):
        sx, sy = 0.0, 0.0
        for j in range(n):
            sx += q[j, 0]
            sy += q[j, 1]
        changed = False
        rho, largest = 0.0, 0.0
        for i in range(n):
            if not movers[i]:
                continue
            best, local = np.inf, 0.0
            for b in range(a):
                x, y = predicted[i, b, 0], predicted[i, b, 1]
                cx, cy = (sx - q[i, 0] + x) / n, (sy - q[i, 1] + y) / n
                costs[b] = single_cost(q, i, b, x, y, cx, cy, g_hat, iref3, weights, gaps, static, slot_distance)
                best = min(best, costs[b])
                local = max(local, abs(costs[b]))
            largest = max(largest, local)
            rho = max(rho, costs[d[i]] - best)
            if costs[d[i]] <= best + RELATIVE_TOL * max(1.0, local):
                continue
            b = 0
            while costs[b] > best:
                b += 1
            sx += predicted[i, b, 0] - q[i, 0]
            sy += predicted[i, b, 1] - q[i, 1]
            q[i, 0], q[i, 1] = predicted[i, b, 0], predicted[i, b, 1]
            d[i] = b
            changed = True
        path[sweep] = d
        if not changed:
            return path[:sweep + 1], 0, rho, RELATIVE_TOL * max(1.0, largest)
        if row_in(d, path[:sweep]):
            return path[:sweep + 1], 1, np.inf, np.inf
        if row_in(d, known):
            return path[:sweep + 1], 3, np.inf, np.inf
    return path, 2, np.inf, np.inf


@njit(cache=True, nogil=True)
def row_in(row: np.ndarray, rows: np.ndarray) -> bool:  # pragma: no cover - compiled
    for k in range(rows.shape[0]):
        same = True
        for j in range(row.shape[0]):
            if rows[k, j] != row[j]:
                same = False
                break
        if same:
            return True
    return False


@njit(cache=True, nogil=True)
def profile_regret(
    predicted: np.ndarray, movers: np.ndarray, profile: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray,
    slots: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray,
) -> tuple[float, float]:  # pragma: no cover - compiled; tested against equilibria.regret_reference
    """The exact check of Eq. 19 for one profile: (ρ over the movers, tol), from every mover's
    cost for each of its actions (`model.deviation_costs`); tol = 1e-12·max(1, the largest
    |cost| read). The profile is a pure equilibrium of the movers' game when ρ <= tol."""
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    return profile_regret_using(predicted, movers, profile, g_hat, iref3, weights, gaps, static, slot_distance)


@njit(cache=True, nogil=True)
def profile_regret_using(predicted: np.ndarray, movers: np.ndarray, profile: np.ndarray, g_hat: np.ndarray,
                         iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, static: np.ndarray,
                         slot_distance: np.ndarray) -> tuple[float, float]:  # pragma: no cover - compiled
    """`profile_regret` with `single_cost_parts` given."""
    dev = deviation_costs_using(predicted, profile, g_hat, iref3, weights, gaps, static, slot_distance)
    rho, largest = 0.0, 0.0
    for i in range(dev.shape[0]):
        if not movers[i]:
            continue
        best = dev[i, 0]
        for b in range(dev.shape[1]):
            best = min(best, dev[i, b])
            largest = max(largest, abs(dev[i, b]))
        rho = max(rho, dev[i, profile[i]] - best)
    return rho, RELATIVE_TOL * max(1.0, largest)


@njit(cache=True, nogil=True)
def search(
    predicted: np.ndarray, movers: np.ndarray, starts: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray,
    slots: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, max_sweeps: int,
):  # pragma: no cover - compiled; tested against equilibria.best_response_reference
    """`search_using` with `single_cost_parts` computed here (see there)."""
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    return search_using(predicted, movers, starts, obstacles, g_hat, slots, iref3, weights, gaps, max_sweeps, static,
                        slot_distance)


@njit(cache=True, nogil=True)
def search_using(
    predicted: np.ndarray, movers: np.ndarray, starts: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray,
    slots: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, max_sweeps: int,
    static: np.ndarray, slot_distance: np.ndarray,
):  # pragma: no cover - compiled; tested against equilibria.best_response_reference
    """`best_response_path` from each of the starts (S, N), each result checked exactly.

    Returns per start: the profile kept (S, N) — the converged one, or when the dynamics did
    not converge the least-regret profile of its path (first on ties) —, its regret ρ and
    tol, the sweeps used and the status (see `best_response_path`). A start whose path runs
    into an earlier start's converged path takes that start's result (the dynamics are
    deterministic, so it would end there too)."""
    s, n = starts.shape
    kept = np.empty((s, n), dtype=np.int64)
    rho, tol = np.empty(s), np.empty(s)
    sweeps, status = np.empty(s, dtype=np.int64), np.empty(s, dtype=np.int64)
    seen = np.empty((s * (max_sweeps + 1), n), dtype=np.int64)  # every earlier start's path
    owner = np.empty(s * (max_sweeps + 1), dtype=np.int64)
    n_seen = 0
    for k in range(s):
        path, status[k], r, e = best_response_path_using(predicted, movers, starts[k], obstacles, g_hat, slots,
                                                         iref3, weights, gaps, max_sweeps, seen[:n_seen], static,
                                                         slot_distance)
        sweeps[k] = path.shape[0] - 1
        last = path.shape[0] - 1
        if status[k] == 0:
            kept[k], rho[k], tol[k] = path[last], r, e
        elif status[k] == 3:
            for t in range(n_seen):
                if row_in(path[last], seen[t:t + 1]):
                    j = owner[t]
                    kept[k], rho[k], tol[k], status[k] = kept[j], rho[j], tol[j], status[j]
                    break
        else:  # no convergence: the least-regret profile met on the way
            rho[k] = np.inf
            for t in range(path.shape[0]):
                r, e = profile_regret_using(predicted, movers, path[t], g_hat, iref3, weights, gaps, static,
                                            slot_distance)
                if r < rho[k]:  # the first of least regret
                    kept[k], rho[k], tol[k] = path[t], r, e
        if status[k] == 0:  # only converged paths are merged into: their end is the answer
            for t in range(path.shape[0]):
                seen[n_seen], owner[n_seen] = path[t], k
                n_seen += 1
    return kept, rho, tol, sweeps, status


@njit(cache=True, nogil=True)
def _nearest_robots(q: np.ndarray, first: np.ndarray, nearest: np.ndarray, second: np.ndarray) -> None:  # pragma: no cover
    """For each robot j: its nearest other robot `first[j]`, and the squared distances to that
    one (`nearest[j]`) and to the next nearest (`second[j]`; inf with fewer than 3 robots)."""
    n = q.shape[0]
    for j in range(n):
        first[j], nearest[j], second[j] = -1, np.inf, np.inf
        for k in range(n):
            if k == j:
                continue
            dx, dy = q[j, 0] - q[k, 0], q[j, 1] - q[k, 1]
            d2 = dx * dx + dy * dy
            if d2 < nearest[j]:
                first[j], second[j], nearest[j] = k, nearest[j], d2
            elif d2 < second[j]:
                second[j] = d2


@njit(cache=True, nogil=True)
def _team_total(q: np.ndarray, i: int, x: float, y: float, static: np.ndarray, first: np.ndarray,
                nearest: np.ndarray, second: np.ndarray, g_hat: np.ndarray, obstacles: np.ndarray,
                slots: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray) -> float:  # pragma: no cover
    """Σ_j I_j with robot i moved to (x, y) and the others at q, in O(N + M): the others'
    nearest robot is the cached one unless that is i (then the second), or i's new place."""
    n = q.shape[0]
    sx, sy = x - q[i, 0], y - q[i, 1]
    for j in range(n):
        sx += q[j, 0]
        sy += q[j, 1]
    cx, cy = sx / n, sy / n
    to_target = distance(cx, cy, g_hat[0], g_hat[1])
    total = 0.0
    for j in range(n):
        if j == i:
            px, py = x, y
            near = nearest_to(q, i, x, y, g_hat, obstacles, gaps)
        else:
            px, py = q[j, 0], q[j, 1]
            d2 = second[j] if first[j] == i else nearest[j]
            dx, dy = px - x, py - y
            d2 = min(d2, dx * dx + dy * dy)
            near = min(static[j], math.sqrt(d2) - gaps[0])
        total += weighted_cost(weights, j, 1.0 / max(EPS_DISTANCE, near), distance(px, py, cx, cy),
                               abs(to_target - iref3[j]), distance(px, py, slots[j, 0], slots[j, 1]))
    return total


@njit(cache=True, nogil=True)
def coordinate_descent(
    predicted: np.ndarray, start: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
    iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, max_sweeps: int,
):  # pragma: no cover - compiled; tested: a checked local optimum of Σ_j I_j (profile_costs)
    """Coordinate descent on the team cost Σ_j I_j(d) from `start`: each robot in turn takes
    the action that lowers the total most (strictly by more than N·tol; else it keeps its
    own), until a sweep changes nothing or `max_sweeps`. Returns (profile, total, sweeps,
    converged), the total by `profile_costs`.

    A robot's move changes every robot's cost (the centre, the others' nearest robot), but with
    each robot's nearest and second-nearest robot cached a trial total is O(N + M), not a whole
    O(N²) `profile_costs`: a sweep is O(N²), plus O(N²) to refresh the cache per accepted
    move (at N = 64, about 1 ms a decision instead of 5.5-7 ms)."""
    n, a = predicted.shape[0], predicted.shape[1]
    d = start.copy()
    q = chosen_positions(predicted, d)
    static = np.empty(n)
    for j in range(n):
        static[j] = nearest_static(q[j, 0], q[j, 1], g_hat, obstacles, gaps)
    first, nearest, second = np.empty(n, dtype=np.int64), np.empty(n), np.empty(n)
    _nearest_robots(q, first, nearest, second)
    total = _team_total(q, 0, q[0, 0], q[0, 1], static, first, nearest, second, g_hat, obstacles, slots, iref3,
                        weights, gaps)
    converged, sweeps = False, max_sweeps
    for sweep in range(1, max_sweeps + 1):
        changed = False
        for i in range(n):
            own = d[i]
            best_b, best_total = own, total
            for b in range(a):
                if b == own:
                    continue
                t = _team_total(q, i, predicted[i, b, 0], predicted[i, b, 1], static, first, nearest, second, g_hat,
                                obstacles, slots, iref3, weights, gaps)
                if t < best_total - n * RELATIVE_TOL * max(1.0, abs(best_total)):
                    best_b, best_total = b, t
            if best_b != own:
                d[i] = best_b
                q[i, 0], q[i, 1] = predicted[i, best_b, 0], predicted[i, best_b, 1]
                static[i] = nearest_static(q[i, 0], q[i, 1], g_hat, obstacles, gaps)
                _nearest_robots(q, first, nearest, second)
                total = best_total
                changed = True
        if not changed:
            converged, sweeps = True, sweep
            break
    exact = 0.0
    for x in profile_costs(predicted, d, obstacles, g_hat, slots, iref3, weights, gaps):
        exact += x
    return d, exact, sweeps, converged


first_use.register(__name__, "baselines.policies:first_use_workload")  # interpreted until compiled, on a first use
