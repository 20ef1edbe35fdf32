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
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from gt_tracking_env import first_use
from gt_tracking_env._batch_kernels import Engine, formation_slots, step_worlds, work_arrays
from gt_tracking_env.batched import GameArrays
from gt_tracking_env._kernels import joint_costs, predict_positions, profile_costs

from ._kernels import (
    RELATIVE_TOL, row_in, best_scored, candidates, coordinate_descent, deviation_costs_using, nash,
    profile_costs_using, profile_regret, profile_regret_using, regrets, search_using, single_cost_parts,
)

#: Rule codes of `decide_worlds` (the policies' names).
RULES = ("nash", "stackelberg", "switching", "team_optimum")
#: Mode codes written to `modes`.
MODES = ("nash", "stackelberg", "team_optimum")
#: Status codes: decided, or a cost that is not finite (NaN or inf; the caller raises).
OK, NOT_FINITE = 0, 1
#: Eq. 7's displacement below which the true heading is used [m] (`model.MIN_DISPLACEMENT`).
MIN_DISPLACEMENT = 1e-9


class Rule(NamedTuple):
    """A decision rule and its settings (`BatchPolicy`'s template policy)."""

    code: int  #: index into `RULES`
    threshold: float  #: the switching rule's Ith (−inf for the other rules)
    realised_leader: bool  #: the leader is argmax of the realised costs (ties → lowest index), not the predicted
    leader_ties: bool  #: the "leader" reading of the followers' ties
    max_sweeps: int  #: best-response sweeps at most (`equilibria.MAX_SWEEPS`; the searched decisions)


class TeamModel(NamedTuple):
    """The model's constants the decisions need (the same in every world)."""

    offsets: np.ndarray  #: formation offsets f_i (N, 2)
    omegas: np.ndarray  #: the turning rates of the three actions (3,)
    t0: float  #: the command delay T0
    dt: float  #: the control period
    iref3: np.ndarray  #: Iref3_i (N,)
    weights: np.ndarray  #: K1..K4 (N, 4)
    gaps: np.ndarray  #: Eq. 15's gaps (3,)


class BatchDecisions(NamedTuple):
    """The compiled decisions of the last `act`, one row per world (rows of worlds not decided
    in that call keep their earlier values)."""

    profiles: np.ndarray  #: the joint actions, (B, N) int64
    modes: np.ndarray  #: index into `MODES` ("nash", "stackelberg", "team_optimum"), (B,)
    leaders: np.ndarray  #: the Stackelberg leader, −1 for none, (B,)
    costs: np.ndarray  #: each robot's predicted cost I_i at the profile, (B, N)
    regret: np.ndarray  #: ρ of the profile over the deciding robots, (B,)
    epsilon: np.ndarray  #: the fallback's ε (0: a pure equilibrium), (B,)
    i_max: np.ndarray  #: max_i I_i at the Nash decision (NaN for the team optimum), (B,)
    status: np.ndarray  #: `OK` or `NOT_FINITE`, (B,)
    sweeps: np.ndarray  #: best-response sweeps used (0 for the exhaustive rules), (B,)
    pure: np.ndarray  #: a checked pure equilibrium (team optimum: the optimum, or a checked local one), (B,)


@njit(cache=True, nogil=True)
def world_game(w: int, g: GameArrays, route_heading: float, m: TeamModel,
               slots: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """World w's predicted positions p̂_{i,d} (N, 3, 2) and, into `slots` (N, 2), the slots about
    ĝ: `model.estimate` and `model.predict_positions` on the engine's arrays (the speeds of
    Eq. 9 and ĝ are the engine's own, computed with `model.commanded_speed`'s operations);
    `route_heading` is the direction of the world's route leg."""
    positions, prev_positions, offsets = g.positions, g.prev_positions, m.offsets
    n = positions.shape[1]
    direction = np.empty(n)
    for i in range(n):  # Eq. 7, [resolved] fallback to the true heading
        dx, dy = positions[w, i, 0] - prev_positions[w, i, 0], positions[w, i, 1] - prev_positions[w, i, 1]
        direction[i] = math.atan2(dy, dx) if math.hypot(dx, dy) >= MIN_DISPLACEMENT else g.headings[w, i]
    gx, gy = g.predicted_target[w, 0], g.predicted_target[w, 1]
    ax, ay = gx - g.target[w, 0], gy - g.target[w, 1]
    heading = route_heading if math.hypot(ax, ay) < MIN_DISPLACEMENT else math.atan2(ay, ax)
    c, s = math.cos(heading), math.sin(heading)
    for i in range(n):  # model.formation_slots
        slots[i, 0] = gx + (offsets[i, 0] * c - offsets[i, 1] * s)
        slots[i, 1] = gy + (offsets[i, 0] * s + offsets[i, 1] * c)
    return predict_positions(positions[w], direction, g.prev_v[w], g.prev_omega[w], g.speed[w], m.omegas, m.t0, m.dt)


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
def _followers(n: int, leader: int) -> np.ndarray:  # pragma: no cover - compiled
    """The robots other than the leader, in index order."""
    out = np.empty(n - 1, dtype=np.int64)
    k = 0
    for i in range(n):
        if i != leader:
            out[k] = i
            k += 1
    return out


@njit(cache=True, nogil=True)
def stackelberg_flat(c: np.ndarray, shape: np.ndarray, leader: int, leader_ties: bool,
                     tol: float):  # pragma: no cover - compiled; tested against equilibria.stackelberg_details
    """`equilibria.stackelberg_details` on the flat tensor c (N, F): (flat index of the profile,
    ε of the chosen leader action, ρ over the followers at the profile)."""
    n, total = c.shape
    followers = _followers(n, leader)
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
def realised_leader_of(realised: np.ndarray, w: int) -> int:  # pragma: no cover - compiled
    """The "realised" reading's leader of world w: argmax of its realised costs, ties → lowest."""
    leader = 0
    for i in range(1, realised.shape[1]):
        if realised[w, i] > realised[w, leader]:
            leader = i
    return leader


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
def decide_worlds(worlds: np.ndarray, rule: Rule, g: GameArrays, m: TeamModel,
                  out: BatchDecisions) -> None:  # pragma: no cover - compiled; tested against the per-world policies
    """The exhaustive decision of `RULES[rule.code]` (`decide_flat`) for each world of `worlds`,
    into row w of `out`: the joint action, the mode (index into `MODES`), the leader (−1: none),
    each robot's cost at the profile, ρ, the fallback's ε (0: a pure equilibrium), I_max (max
    cost at the Nash decision; NaN for the team optimum) and the status (`OK`, or `NOT_FINITE`:
    the caller raises); `sweeps` and `pure` are left to the caller."""
    n = g.positions.shape[1]
    # the outputs as locals: numba's parfor loses writes made through a tuple's fields
    profiles, modes, leaders, costs, regret, epsilon, i_max, status = out[:8]
    for t in prange(worlds.shape[0]):
        w = worlds[t]
        slots = np.empty((n, 2))
        q = world_game(w, g, g.route_heading[w], m, slots)
        c = joint_costs(q, g.obstacles[w], g.predicted_target[w], slots, m.iref3, m.weights, m.gaps)
        leader = realised_leader_of(g.realised_costs, w) if rule.realised_leader else -1
        flat, modes[w], leaders[w], regret[w], epsilon[w], i_max[w], status[w] = decide_flat(
            c, rule.code, rule.threshold, leader, rule.leader_ties)
        _unravel(flat, n, m.omegas.shape[0], profiles[w])
        for i in range(n):
            costs[w, i] = c[i, flat]


@njit(cache=True, nogil=True)
def played_regret(w: int, g: GameArrays, m: TeamModel, profile: np.ndarray,
                  slots: np.ndarray) -> tuple[np.ndarray, float]:  # pragma: no cover - compiled
    """World w's predicted positions (`world_game`, its slots into `slots`) and ρ of the joint
    action `profile`: the most a robot's predicted cost (Eq. 14, the game the controllers play)
    falls when it alone changes its action (Eq. 19's check, every robot deciding); 0 at a pure
    equilibrium."""
    q = world_game(w, g, g.route_heading[w], m, slots)
    movers = np.ones(profile.shape[0], dtype=np.bool_)
    rho = profile_regret(q, movers, profile, g.obstacles[w], g.predicted_target[w], slots, m.iref3, m.weights,
                         m.gaps)[0]
    return q, rho


@njit(cache=True, nogil=True, parallel=True)
def regret_worlds(worlds: np.ndarray, g: GameArrays, m: TeamModel, profiles: np.ndarray,
                  out: np.ndarray) -> None:  # pragma: no cover - compiled; tested against model.deviation_costs
    """`played_regret` of each world's joint action `profiles[w]` into `out[w]`, for the worlds of `worlds`."""
    n = g.positions.shape[1]
    for t in prange(worlds.shape[0]):
        w = worlds[t]
        out[w] = played_regret(w, g, m, profiles[w], np.empty((n, 2)))[1]


@njit(cache=True, nogil=True, parallel=True)
def view_worlds(worlds: np.ndarray, g: GameArrays, m: TeamModel, played: np.ndarray, switching: Rule,
                regret: np.ndarray, same_nash: np.ndarray,
                same_switching: np.ndarray) -> None:  # pragma: no cover - compiled; tested against the policies
    """For each world of `worlds` and its joint action `played[w]`: its regret (`played_regret`)
    and whether it is the exhaustive Nash decision and the `switching` rule's (`decide_worlds`'
    decisions, from the same tensor): one pass over the world's game."""
    n = g.positions.shape[1]
    for t in prange(worlds.shape[0]):
        w = worlds[t]
        slots = np.empty((n, 2))
        q, regret[w] = played_regret(w, g, m, played[w], slots)
        c = joint_costs(q, g.obstacles[w], g.predicted_target[w], slots, m.iref3, m.weights, m.gaps)
        flat = 0
        for i in range(n):  # `_unravel`'s order: robot 0's action most significant
            flat = flat * m.omegas.shape[0] + played[w, i]
        same_nash[w] = decide_flat(c, 0, -np.inf, -1, switching.leader_ties)[0] == flat
        same_switching[w] = decide_flat(c, 2, switching.threshold, -1, switching.leader_ties)[0] == flat


# --- Large teams: the searched decisions (`equilibria.*_search_details`), compiled ----------


@njit(cache=True, nogil=True)
def _lex_less(a: np.ndarray, b: np.ndarray) -> bool:  # pragma: no cover - compiled
    for j in range(a.shape[0]):
        if a[j] != b[j]:
            return a[j] < b[j]
    return False


@njit(cache=True, nogil=True)
def search_starts(predicted: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
                  iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, fixed: int, fixed_action: int,
                  previous: np.ndarray, has_previous: bool, first: np.ndarray, has_first: bool, static: np.ndarray,
                  slot_distance: np.ndarray) -> np.ndarray:  # pragma: no cover
    """`equilibria.search_starts`: `first`, the previous decision, all straight and (without
    `first`) each robot's individually best action against all straight, the robot `fixed`
    (−1: none) held at `fixed_action`; distinct rows, first occurrences in order."""
    n = predicted.shape[0]
    rows = np.empty((4, n), dtype=np.int64)
    count = 0
    if has_first:
        rows[count] = first
        count += 1
    if has_previous:
        rows[count] = previous
        count += 1
    straight = np.ones(n, dtype=np.int64)
    if fixed >= 0:
        straight[fixed] = fixed_action
    rows[count] = straight
    count += 1
    if not has_first:
        dev = deviation_costs_using(predicted, straight, g_hat, iref3, weights, gaps, static, slot_distance)
        for i in range(n):
            best = 0
            for b in range(1, dev.shape[1]):
                if dev[i, b] < dev[i, best]:
                    best = b
            rows[count, i] = best
        count += 1
    if fixed >= 0:
        for k in range(count):
            rows[k, fixed] = fixed_action
    keep = np.empty((count, n), dtype=np.int64)
    kept = 0
    for k in range(count):
        if not row_in(rows[k], keep[:kept]):
            keep[kept] = rows[k]
            kept += 1
    return keep[:kept]


@njit(cache=True, nogil=True)
def searched_candidates(predicted: np.ndarray, movers: np.ndarray, starts: np.ndarray, obstacles: np.ndarray,
                        g_hat: np.ndarray, slots: np.ndarray, iref3: np.ndarray, weights: np.ndarray,
                        gaps: np.ndarray, max_sweeps: int, static: np.ndarray,
                        slot_distance: np.ndarray):  # pragma: no cover - compiled
    """`equilibria._search`: the candidates (equilibria found, or the least-regret fallback) as
    distinct rows in ascending profile order, ε, the sweeps used, and the candidates' costs
    (N, K) (`equilibria._costs_of`)."""
    kept, rho, tol, sweeps, _ = search_using(predicted, movers, starts, obstacles, g_hat, slots, iref3, weights,
                                             gaps, max_sweeps, static, slot_distance)
    s, n = kept.shape
    any_pure = False
    for k in range(s):
        any_pure = any_pure or rho[k] <= tol[k]
    floor, widest = np.inf, 0.0
    for k in range(s):
        floor = min(floor, rho[k])
        widest = max(widest, tol[k])
    rows = np.empty((s, n), dtype=np.int64)
    count = 0
    for k in range(s):
        chosen = rho[k] <= tol[k] if any_pure else rho[k] <= floor + widest
        if chosen and not row_in(kept[k], rows[:count]):
            at = count  # insertion into ascending order
            while at > 0 and _lex_less(kept[k], rows[at - 1]):
                rows[at] = rows[at - 1]
                at -= 1
            rows[at] = kept[k]
            count += 1
    rows = rows[:count]
    costs = np.empty((n, count))
    for k in range(count):
        costs[:, k] = profile_costs_using(predicted, rows[k], g_hat, iref3, weights, gaps, static, slot_distance)
    used = 0
    for k in range(s):
        used += sweeps[k]
    return rows, 0.0 if any_pure else floor, used, costs


@njit(cache=True, nogil=True)
def _eq23_columns(costs: np.ndarray, columns: np.ndarray, players: np.ndarray) -> int:  # pragma: no cover
    """`equilibria._eq23` over `columns` of costs (N, K): Eq. 23 over `players` with the
    tolerance of those columns' own costs (all robots), ties → the first."""
    largest = 0.0
    for i in range(costs.shape[0]):
        for b in range(columns.shape[0]):
            largest = max(largest, abs(costs[i, columns[b]]))
    return _scored_first(costs, columns, players, RELATIVE_TOL * max(1.0, largest))


@njit(cache=True, nogil=True)
def nash_searched(predicted: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
                  iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, previous: np.ndarray,
                  has_previous: bool, max_sweeps: int):  # pragma: no cover - compiled
    """`equilibria.nash_search_details`: (profile, its costs, ε, ρ, sweeps)."""
    n = predicted.shape[0]
    movers = np.ones(n, dtype=np.bool_)
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    starts = search_starts(predicted, obstacles, g_hat, slots, iref3, weights, gaps, -1, 0, previous,
                           has_previous, previous, False, static, slot_distance)
    rows, eps, used, costs = searched_candidates(predicted, movers, starts, obstacles, g_hat, slots, iref3, weights,
                                                 gaps, max_sweeps, static, slot_distance)
    k = _eq23_columns(costs, np.arange(rows.shape[0]), np.arange(n))
    rho, _ = profile_regret_using(predicted, movers, rows[k], g_hat, iref3, weights, gaps, static, slot_distance)
    return rows[k].copy(), costs[:, k].copy(), eps, rho, used


@njit(cache=True, nogil=True)
def stackelberg_searched(predicted: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
                         iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, leader: int, leader_ties: bool,
                         nash_profile: np.ndarray, previous: np.ndarray, has_previous: bool,
                         max_sweeps: int):  # pragma: no cover - compiled
    """`equilibria.stackelberg_search_details` with the Nash decision as the followers' first
    start: (profile, its costs, ε, ρ over the followers, sweeps)."""
    n = predicted.shape[0]
    movers = np.ones(n, dtype=np.bool_)
    movers[leader] = False
    followers = _followers(n, leader)
    best_cost, best_eps, used = np.inf, 0.0, 0
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    best = np.empty(n, dtype=np.int64)
    best_costs = np.empty(n)
    found = False
    for d_l in range(predicted.shape[1]):
        starts = search_starts(predicted, obstacles, g_hat, slots, iref3, weights, gaps, leader, d_l, previous,
                               has_previous, nash_profile, True, static, slot_distance)
        rows, eps, sweeps, costs = searched_candidates(predicted, movers, starts, obstacles, g_hat, slots, iref3,
                                                       weights, gaps, max_sweeps, static, slot_distance)
        used += sweeps
        largest = 0.0
        for i in range(n):
            for b in range(rows.shape[0]):
                largest = max(largest, abs(costs[i, b]))
        tol = RELATIVE_TOL * max(1.0, largest)
        if leader_ties:
            low = np.inf
            for b in range(rows.shape[0]):
                low = min(low, costs[leader, b])
            count = 0
            for b in range(rows.shape[0]):
                count += costs[leader, b] <= low + tol
            kept = np.empty(count, dtype=np.int64)
            count = 0
            for b in range(rows.shape[0]):
                if costs[leader, b] <= low + tol:
                    kept[count] = b
                    count += 1
            k = kept[_eq23_columns(costs, kept, followers)]
        else:
            k = _eq23_columns(costs, np.arange(rows.shape[0]), followers)
        if not found or costs[leader, k] < best_cost - tol:
            found = True
            best_cost, best_eps = costs[leader, k], eps
            best[:] = rows[k]
            best_costs[:] = costs[:, k]
    rho, _ = profile_regret_using(predicted, movers, best, g_hat, iref3, weights, gaps, static, slot_distance)
    return best, best_costs, best_eps, rho, used


@njit(cache=True, nogil=True)
def team_optimum_searched(predicted: np.ndarray, obstacles: np.ndarray, g_hat: np.ndarray, slots: np.ndarray,
                          iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, previous: np.ndarray,
                          has_previous: bool, max_sweeps: int):  # pragma: no cover - compiled
    """`equilibria.team_optimum_search_details`: (profile, its costs, converged, ρ, sweeps)."""
    n = predicted.shape[0]
    static, slot_distance = single_cost_parts(predicted, obstacles, g_hat, slots, gaps)
    starts = search_starts(predicted, obstacles, g_hat, slots, iref3, weights, gaps, -1, 0, previous, has_previous,
                           previous, False, static, slot_distance)
    s = starts.shape[0]
    profiles = np.empty((s, n), dtype=np.int64)
    totals, converged = np.empty(s), np.empty(s, dtype=np.bool_)
    used = 0
    for k in range(s):
        d, total, sweeps, done = coordinate_descent(predicted, starts[k], obstacles, g_hat, slots, iref3, weights,
                                                    gaps, max_sweeps)
        profiles[k], totals[k], converged[k] = d, total, done
        used += sweeps
    low = totals.min()
    pick = -1
    for k in range(s):  # the smallest profile among the totals within N·tol of the least
        if totals[k] <= low + n * RELATIVE_TOL * max(1.0, abs(low)):
            if pick < 0 or _lex_less(profiles[k], profiles[pick]):
                pick = k
    movers = np.ones(n, dtype=np.bool_)
    rho, _ = profile_regret_using(predicted, movers, profiles[pick], g_hat, iref3, weights, gaps, static,
                                  slot_distance)
    costs = profile_costs(predicted, profiles[pick], obstacles, g_hat, slots, iref3, weights, gaps)
    return profiles[pick].copy(), costs, converged[pick], rho, used


@njit(cache=True, nogil=True, parallel=True)
def search_worlds(worlds: np.ndarray, rule: Rule, g: GameArrays, m: TeamModel, previous: np.ndarray,
                  has_previous: np.ndarray, out: BatchDecisions) -> None:  # pragma: no cover - compiled
    """`decide_worlds` by best-response search (`method="best_response"`, any N): the searched
    decisions of `equilibria` for each world of `worlds`, starting from `previous` (B, N) where
    `has_previous`; also `sweeps` and `pure` (a checked equilibrium, or for the team optimum a
    checked local optimum). `previous` and `has_previous` are updated to the decisions. Tested
    against the per-world policies."""
    n = g.positions.shape[1]
    iref3, weights, gaps, max_sweeps = m.iref3, m.weights, m.gaps, rule.max_sweeps
    profiles, modes, leaders, costs, regret, epsilon, i_max, status, sweeps, pure = out  # locals: see decide_worlds
    for t in prange(worlds.shape[0]):
        w = worlds[t]
        slots = np.empty((n, 2))
        q = world_game(w, g, g.route_heading[w], m, slots)
        finite = True
        for i in range(n):
            for b in range(q.shape[1]):
                finite = finite and math.isfinite(q[i, b, 0]) and math.isfinite(q[i, b, 1])
        if not finite:
            status[w] = NOT_FINITE
            continue
        ob, gh, prev, has = g.obstacles[w], g.predicted_target[w], previous[w], has_previous[w]
        leaders[w] = -1
        if rule.code == 3:
            d, c, done, rho, used = team_optimum_searched(q, ob, gh, slots, iref3, weights, gaps, prev, has,
                                                          max_sweeps)
            modes[w], epsilon[w], i_max[w], pure[w] = 2, 0.0, np.nan, done
        else:
            d, c, eps, rho, used = nash_searched(q, ob, gh, slots, iref3, weights, gaps, prev, has, max_sweeps)
            top, lead = -np.inf, 0
            for i in range(n):
                top = max(top, c[i])
                if c[i] > c[lead]:
                    lead = i
            i_max[w] = top
            modes[w], epsilon[w] = 0, eps
            if rule.code == 1 or (rule.code == 2 and not top < rule.threshold):
                if rule.realised_leader:
                    lead = realised_leader_of(g.realised_costs, w)
                nash_sweeps = used
                d, c, eps, rho, used = stackelberg_searched(q, ob, gh, slots, iref3, weights, gaps, lead,
                                                            rule.leader_ties, d, prev, has, max_sweeps)
                used += nash_sweeps
                modes[w], leaders[w], epsilon[w] = 1, lead, eps
            pure[w] = epsilon[w] == 0.0
        finite = math.isfinite(rho)
        for i in range(n):
            finite = finite and math.isfinite(c[i])
        status[w] = OK if finite else NOT_FINITE
        profiles[w], costs[w], regret[w], sweeps[w] = d, c, rho, used
        previous[w], has_previous[w] = d, True


# --- rollouts: the base controller steering every world for H periods, in one call -----------


@njit(cache=True, nogil=True)
def rollout_worlds(horizon: int, rules: np.ndarray, first: int, rule: Rule, formation_weight: float,
                   terminal_weight: float, e: Engine, game: GameArrays, m: TeamModel,
                   totals: np.ndarray) -> None:  # pragma: no cover
    """`horizon` control periods of every world of a batched engine, in place: in periods
    before `first` (0 or 1) each world plays the joint action already in the engine's `turns`
    (a candidate), in the others the exhaustive decision of its rule `RULES[rules[w]]` with
    `rule`'s settings (as `decide_worlds`, world by world on this thread); `totals` (B,) gains each period's max_i I_i
    plus `formation_weight` × the robots' mean distance from their realised slots, and after the
    last period `terminal_weight` × that distance. `e` is the engine's arrays
    (`BatchedEnv.kernel_arguments`), `game` views of them (`BatchedEnv.game_arrays`: the
    decisions read it, its `route_heading` aside, as the engine steps)."""
    s, turns, costs = e.worlds, e.turns, e.reports.costs
    pos, tgt, leg, leg_headings, offsets = s.pos, s.tgt, s.leg, e.routes.leg_headings, m.offsets
    b, n = turns.shape
    slots = np.empty((n, 2))
    work = work_arrays(n, e.scene.obstacles.shape[1], e.substeps.durations.shape[0])
    for t in range(horizon):
        if t >= first:
            for w in range(b):
                q = world_game(w, game, leg_headings[w, leg[w]], m, slots)
                c = joint_costs(q, e.scene.obstacles[w], s.g_hat[w], slots, m.iref3, m.weights, m.gaps)
                leader = realised_leader_of(costs, w) if rule.realised_leader else -1
                flat = decide_flat(c, rules[w], rule.threshold, leader, rule.leader_ties)[0]
                _unravel(flat, n, m.omegas.shape[0], turns[w])
        step_worlds(0, b, e, work)
        for w in range(b):
            top = costs[w, 0]
            for i in range(1, n):
                top = max(top, costs[w, i])
            totals[w] += top
            weight = formation_weight + (terminal_weight if t == horizon - 1 else 0.0)
            if weight != 0.0:
                formation_slots(tgt[w, 0], tgt[w, 1], leg_headings[w, leg[w]], offsets, slots)
                error = 0.0
                for i in range(n):
                    error += math.hypot(pos[w, i, 0] - slots[i, 0], pos[w, i, 1] - slots[i, 1])
                totals[w] += weight * error / n


first_use.register(__name__, "baselines.policies:first_use_workload")  # interpreted until compiled, on a first use
