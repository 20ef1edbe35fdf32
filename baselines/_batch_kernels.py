"""Compiled decisions of the game-theoretic controllers for every world of a batched env.

`decide_worlds` does for each chosen world what a `GamePolicy` does from its `GameState` —
Eq. 7's route directions, Eq. 11's predictions (`_kernels.predict_positions`), the slots
about ĝ, the cost tensor (`_kernels.joint_costs`) and the decision rule of
`baselines.equilibria` (`nash_details`, `stackelberg_details`, `switching_details`,
`team_optimum_details`) — from the engine's arrays (`BatchedEnv.game_arrays()`), with the same
floating-point operations in the same order, so the joint actions and their reports are the
per-world policies' bit for bit (tests/test_batch_decisions.py). No `GameState` is built.

Worlds are independent: with `parallel=True` numba spreads them over its threads (`prange`),
and the result does not depend on the thread count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from gt_tracking_env._kernels import joint_costs, predict_positions

from ._kernels import RELATIVE_TOL, best_scored, candidates, nash, regrets

#: Rule codes of `decide_worlds` (the policies' names).
RULES = ("nash", "stackelberg", "switching", "team_optimum")
#: Mode codes written to `modes`.
MODES = ("nash", "stackelberg", "team_optimum")
#: Status codes: decided, or a cost that is not finite (NaN or inf; the caller raises).
OK, NOT_FINITE = 0, 1
#: Eq. 7's displacement below which the true heading is used [m] (`model.MIN_DISPLACEMENT`).
MIN_DISPLACEMENT = 1e-9


@njit(cache=True, nogil=True)
def world_game(w: int, positions: np.ndarray, prev_positions: np.ndarray, headings: np.ndarray,
               prev_v: np.ndarray, prev_omega: np.ndarray, speed: np.ndarray, target: np.ndarray,
               g_hat: np.ndarray, route_heading: np.ndarray, offsets: np.ndarray, omegas: np.ndarray,
               t0: float, dt: float, slots: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """World w's predicted positions p̂_{i,d} (N, 3, 2) and, into `slots` (N, 2), the slots about
    ĝ: `model.estimate` and `model.predict_positions` on the engine's arrays (the speeds of
    Eq. 9 and ĝ are the engine's own, computed with `model.commanded_speed`'s operations)."""
    n = positions.shape[1]
    direction = np.empty(n)
    for i in range(n):  # Eq. 7, [resolved] fallback to the true heading
        dx, dy = positions[w, i, 0] - prev_positions[w, i, 0], positions[w, i, 1] - prev_positions[w, i, 1]
        direction[i] = math.atan2(dy, dx) if math.hypot(dx, dy) >= MIN_DISPLACEMENT else headings[w, i]
    gx, gy = g_hat[w, 0], g_hat[w, 1]
    ax, ay = gx - target[w, 0], gy - target[w, 1]
    heading = route_heading[w] if math.hypot(ax, ay) < MIN_DISPLACEMENT else math.atan2(ay, ax)
    c, s = math.cos(heading), math.sin(heading)
    for i in range(n):  # model.formation_slots
        slots[i, 0] = gx + (offsets[i, 0] * c - offsets[i, 1] * s)
        slots[i, 1] = gy + (offsets[i, 0] * s + offsets[i, 1] * c)
    return predict_positions(positions[w], direction, prev_v[w], prev_omega[w], speed[w], omegas, t0, dt)


@njit(cache=True, nogil=True)
def _scored_first(c: np.ndarray, columns: np.ndarray, players: np.ndarray, tol: float) -> int:  # pragma: no cover
    """`equilibria._best_column` over the flat `columns` of c (N, F): Eq. 23 over `players`,
    ties within `tol` → the first; one column or nobody to score → the first."""
    k = columns.shape[0]
    if k == 1 or players.shape[0] == 0:
        return 0
    rows = np.empty((players.shape[0], k))
    for a in range(players.shape[0]):
        for b in range(k):
            rows[a, b] = c[players[a], columns[b]]
    return best_scored(rows, tol)


@njit(cache=True, nogil=True)
def stackelberg_flat(c: np.ndarray, shape: np.ndarray, leader: int, leader_ties: bool,
                     tol: float):  # pragma: no cover - compiled; tested against equilibria.stackelberg_details
    """`equilibria.stackelberg_details` on the flat tensor c (N, F): (flat index of the profile,
    ε of the chosen leader action, ρ over the followers at the profile)."""
    n, total = c.shape
    followers = np.empty(n - 1, dtype=np.int64)
    k = 0
    for i in range(n):
        if i != leader:
            followers[k] = i
            k += 1
    rho = regrets(c, shape, followers)
    stride = 1
    for i in range(leader + 1, n):
        stride *= shape[i]
    a_l = shape[leader]
    sub = total // a_l
    best_cost, best_flat, best_eps = np.inf, -1, 0.0
    members = np.empty(sub, dtype=np.int64)  # flat indices with d_L fixed, ascending
    rho_l = np.empty(sub)
    for d_l in range(a_l):
        m = 0
        for f in range(total):
            if (f // stride) % a_l == d_l:
                members[m] = f
                rho_l[m] = rho[f]
                m += 1
        mask, eps = candidates(rho_l, tol)
        if leader_ties:
            min_cost = np.inf
            for t in range(sub):
                if mask[t]:
                    min_cost = min(min_cost, c[leader, members[t]])
            count = 0
            for t in range(sub):
                if mask[t] and c[leader, members[t]] <= min_cost + tol:
                    count += 1
            kept = np.empty(count, dtype=np.int64)
            count = 0
            for t in range(sub):
                if mask[t] and c[leader, members[t]] <= min_cost + tol:
                    kept[count] = members[t]
                    count += 1
            flat = kept[_scored_first(c, kept, followers, tol)]
        else:
            kept = members[mask]
            flat = kept[_scored_first(c, kept, followers, tol)]
            min_cost = c[leader, flat]
        if best_flat < 0 or min_cost < best_cost - tol:
            best_cost, best_flat, best_eps = min_cost, flat, eps
    return best_flat, best_eps, rho[best_flat]


@njit(cache=True, nogil=True)
def _unravel(flat: int, n: int, a: int, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for i in range(n - 1, -1, -1):
        out[i] = flat % a
        flat //= a


@njit(cache=True, nogil=True)
def team_optimum_flat(c: np.ndarray, tol: float) -> int:  # pragma: no cover - compiled
    """`equilibria.team_optimum_details` on the flat tensor c (N, F): the first profile whose
    Σ_i I_i (summed in robot order, as numpy's sum over axis 0) is within N·tol of the least."""
    n, total = c.shape
    totals = np.zeros(total)
    for i in range(n):
        for f in range(total):
            totals[f] += c[i, f]
    low = totals.min()
    flat = 0
    while totals[flat] > low + tol * n:
        flat += 1
    return flat


@njit(cache=True, nogil=True)
def decide_flat(c: np.ndarray, rule: int, threshold: float, leader: int, leader_ties: bool):  # pragma: no cover
    """The decision of `RULES[rule]` on the flat cost tensor c (N, 3^N), as `equilibria`'s
    rules take it: (flat index of the profile, mode code, leader or −1, ρ, ε, I_MAX at the Nash
    decision (NaN for the team optimum), status). `leader` >= 0 overrides the switching rule's
    leader (the "realised" reading); −1 keeps argmax_i I_i(S_N) (ties → lowest index)."""
    n, total = c.shape
    largest = 0.0
    for i in range(n):
        for f in range(total):
            if not math.isfinite(c[i, f]):
                return 0, 0, -1, np.nan, np.nan, np.nan, NOT_FINITE
            largest = max(largest, abs(c[i, f]))
    tol = RELATIVE_TOL * max(1.0, largest)
    shape = np.full(n, 3, dtype=np.int64)
    if rule == 3:
        flat = team_optimum_flat(c, tol)
        rho = regrets(c, shape, np.arange(n))
        return flat, 2, -1, rho[flat], 0.0, np.nan, OK
    flat, eps, _, rho = nash(c, shape, tol)
    top = -np.inf
    lead = 0
    for i in range(n):
        top = max(top, c[i, flat])
        if c[i, flat] > c[lead, flat]:
            lead = i
    if rule == 0 or (rule == 2 and top < threshold):
        return flat, 0, -1, rho[flat], eps, top, OK
    if leader >= 0:
        lead = leader
    flat, eps, r = stackelberg_flat(c, shape, lead, leader_ties, tol)
    return flat, 1, lead, r, eps, top, OK


@njit(cache=True, nogil=True, parallel=True)
def decide_worlds(
    worlds: np.ndarray, rule: int, threshold: float, realised_leader: bool, leader_ties: bool,
    positions: np.ndarray, prev_positions: np.ndarray, headings: np.ndarray, prev_v: np.ndarray,
    prev_omega: np.ndarray, speed: np.ndarray, target: np.ndarray, g_hat: np.ndarray, route_heading: np.ndarray,
    obstacles: np.ndarray, realised: np.ndarray,
    offsets: np.ndarray, omegas: np.ndarray, t0: float, dt: float, iref3: np.ndarray, weights: np.ndarray,
    gaps: np.ndarray,
    profiles: np.ndarray, modes: np.ndarray, leaders: np.ndarray, costs: np.ndarray, regret: np.ndarray,
    epsilon: np.ndarray, i_max: np.ndarray, status: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested against the per-world policies
    """The exhaustive decision of `RULES[rule]` (`decide_flat`) for each world of `worlds`, into
    row w of the outputs: the joint action `profiles` (B, N), `modes` (index into `MODES`),
    `leaders` (−1: none), each robot's cost at the profile `costs` (B, N), ρ `regret`, the
    fallback's ε `epsilon` (0: a pure equilibrium), `i_max` (max cost at the Nash decision;
    NaN for the team optimum) and `status` (`OK`, or `NOT_FINITE`: the caller raises).

    `threshold` is the switching rule's Ith; `realised_leader` picks the leader as argmax of
    the realised costs (`realised`, (B, N); ties → lowest index) instead of the predicted
    ones; `leader_ties` is the "leader" reading of the followers' ties."""
    n = positions.shape[1]
    for t in prange(worlds.shape[0]):
        w = worlds[t]
        slots = np.empty((n, 2))
        q = world_game(w, positions, prev_positions, headings, prev_v, prev_omega, speed, target, g_hat,
                       route_heading, offsets, omegas, t0, dt, slots)
        c = joint_costs(q, obstacles[w], g_hat[w], slots, iref3, weights, gaps)
        leader = -1
        if realised_leader:
            leader = 0
            for i in range(1, n):
                if realised[w, i] > realised[w, leader]:
                    leader = i
        flat, modes[w], leaders[w], regret[w], epsilon[w], i_max[w], status[w] = decide_flat(
            c, rule, threshold, leader, leader_ties)
        _unravel(flat, n, omegas.shape[0], profiles[w])
        for i in range(n):
            costs[w, i] = c[i, flat]
