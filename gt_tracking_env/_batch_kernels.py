"""Compiled (numba) step of many worlds at once: the engine's whole control period.

`step_worlds` does for every world what `physics.World.step` and the model do in Python —
Eq. 9's commanded speed, the unicycle chord velocities (`World.command_velocities`), the
target's velocities along its route (`World.target_velocities`), the pymunk substeps
(`World.integrate`, through chipmunk's C functions called by address), the record of the new
state, the realised costs (`model.realised_cost_terms`) and the observations
(`observations.build_observations`) — with the same floating-point operations in the same
order (tested against them in tests/test_batched.py). Each world keeps its own pymunk space,
so contacts are resolved and counted by pymunk. The single env and `BatchedEnv` both step
through it.

**Free space.** pymunk integrates a body without contacts as p + v·h per substep; when no
contact can begin in a control period (`no_contact_possible`: every gap larger than what the
two bodies can travel in it) and none was possible in the previous one (so chipmunk holds no
cached contact), the kernel integrates the bodies itself with those operations — the same
bits — and skips the world's ten space steps, writing the positions back into the bodies
when contact becomes possible again. In free space the trajectories are bit-identical to
`World`'s; after a contact, chipmunk's internal order (its broad phase and contact cache have
seen fewer steps) can differ from `World`'s always-stepped space by about 1e-15 m
(measured; the bound the tests hold is 1e-9 m).

Timing (B = 1,024, N = 3, one core): a world's ten pymunk substeps cost ~7 µs; in free space
its whole period, reports included, ~2 µs. Called from Python each chipmunk call would cost
~1 µs more.
"""

from __future__ import annotations

import math

import numpy as np
from numba import literal_unroll, njit, prange

from ._chipmunk import BODY_BIAS_OFFSET, BODY_POSITION_OFFSET, call_set_vector, call_space_step, read_double, write_double
from ._kernels import cost_terms, fill_observations_using, weighted_cost

_POSITION, _BIAS = BODY_POSITION_OFFSET, BODY_BIAS_OFFSET


@njit(cache=True)
def commanded_speeds(pos: np.ndarray, target: np.ndarray, prev_target: np.ndarray, dt: float, gain: float,
                     kf: float, dr: float, vmax: float, g_hat: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """Eqs. 5, 6 and 9 for one world, as `model.estimate` computes them: ĝ into `g_hat` (2,),
    each robot's commanded speed into `out` (N,)."""
    g_hat[0] = 2.0 * target[0] - prev_target[0]
    g_hat[1] = 2.0 * target[1] - prev_target[1]
    target_speed = math.hypot((target[0] - prev_target[0]) / dt, (target[1] - prev_target[1]) / dt)
    offset = kf * target_speed - dr * gain
    for i in range(pos.shape[0]):
        raw = math.hypot(g_hat[0] - pos[i, 0], g_hat[1] - pos[i, 1]) * gain + offset
        out[i] = min(max(raw, 0.0), vmax)


@njit(cache=True)
def formation_slots(ax: float, ay: float, heading: float, offsets: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """`model.formation_slots`: anchor + R(heading)·f_i into `out` (N, 2)."""
    c, s = math.cos(heading), math.sin(heading)
    for i in range(offsets.shape[0]):
        out[i, 0] = ax + (offsets[i, 0] * c - offsets[i, 1] * s)
        out[i, 1] = ay + (offsets[i, 0] * s + offsets[i, 1] * c)


@njit(cache=True)
def _interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:  # pragma: no cover
    """`np.interp` for one x within [xp[0], xp[-1]], the same arithmetic (numpy's
    compiled_base.c: slope·(x − xp[j]) + fp[j], exact at the knots)."""
    last = xp.shape[0] - 1
    if x >= xp[last]:
        return fp[last]
    j = 0
    while xp[j + 1] <= x:
        j += 1
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


@njit(cache=True)
def no_contact_possible(pos: np.ndarray, tgt: np.ndarray, obstacles: np.ndarray, arena: np.ndarray,
                        scalars: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Whether no contact can begin in this control period: every gap between two bodies that
    pymunk collides (robot-robot, robot-target, robot-obstacle, robot-wall) exceeds what both
    can travel in one period (a robot at most vmax·dt: its chord is at most its arc; the
    target vg·dt), plus 1 µm."""
    vg, vmax, dr, dt, r_obstacle, r_wall = scalars[0], scalars[1], scalars[2], scalars[6], scalars[8], scalars[9]
    reach = vmax * dt + 1e-6
    n = pos.shape[0]
    for i in range(n):
        x, y = pos[i, 0], pos[i, 1]
        if min(x - arena[0], arena[2] - x, y - arena[1], arena[3] - y) - dr - r_wall <= reach:
            return False
        if math.hypot(x - tgt[0], y - tgt[1]) - 2.0 * dr <= reach + vg * dt:
            return False
        for o in range(obstacles.shape[0]):
            if math.hypot(x - obstacles[o, 0], y - obstacles[o, 1]) - dr - r_obstacle <= reach:
                return False
        for j in range(i + 1, n):
            if math.hypot(x - pos[j, 0], y - pos[j, 1]) - 2.0 * dr <= 2.0 * reach:
                return False
    return True


@njit(cache=True)
def free_substeps(w: int, pos: np.ndarray, phase_v: np.ndarray, phase_steps: np.ndarray,
                  durations: np.ndarray) -> None:  # pragma: no cover
    """The robots' substeps of a period in which no contact is possible, as chipmunk integrates
    a body without forces (cpBodyUpdatePosition: p + (v + v_bias)·h, v_bias = 0), so the
    positions are the bits pymunk would give."""
    n = pos.shape[1]
    k = 0
    for phase in range(2):
        for _ in range(phase_steps[phase]):
            h = durations[k]
            for i in range(n):
                pos[w, i, 0] = pos[w, i, 0] + (phase_v[phase, i, 0] + 0.0) * h
                pos[w, i, 1] = pos[w, i, 1] + (phase_v[phase, i, 1] + 0.0) * h
            k += 1


@njit(cache=True, nogil=True)
def step_worlds(
    lo: int, hi: int, f_step: int, f_velocity: int, f_position: int,
    spaces: np.ndarray, robots: np.ndarray, targets: np.ndarray,
    turns: np.ndarray, omegas: np.ndarray,
    pos: np.ndarray, prev_pos: np.ndarray, head: np.ndarray, prev_v: np.ndarray, prev_w: np.ndarray,
    speed: np.ndarray, tgt: np.ndarray, prev_tgt: np.ndarray, g_hat: np.ndarray,
    target_s: np.ndarray, leg: np.ndarray, last_tv: np.ndarray, has_last_tv: np.ndarray,
    waypoints: np.ndarray, cumulative: np.ndarray, units: np.ndarray, headings: np.ndarray,
    n_points: np.ndarray, length: np.ndarray,
    obstacles: np.ndarray, offsets: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray,
    scalars: np.ndarray, phase_steps: np.ndarray, durations: np.ndarray, ends: np.ndarray,
    obs_fields: np.ndarray, arena: np.ndarray, clear_before: np.ndarray, free: np.ndarray,
    obs: np.ndarray, terms: np.ndarray, costs: np.ndarray, distance: np.ndarray, finished: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested against the single env
    """One control period of worlds lo..hi−1 (see the module docstring), in place.

    `turns` (B, N) are the actions; `speed` (B, N) holds Eq. 9's speeds of the current state
    and `g_hat` (B, 2) its ĝ, both updated for the new state. `scalars` = (vg, vmax, Dr, kf,
    gain, T0, dt, ω_max, obstacle radius, wall radius); `phase_steps` = (substeps in the delay
    phase, in the new-command phase) and `durations` their lengths, `ends` the cumulative
    substep ends (S + 1,). `arena` (B, 4) holds each world's walls; `clear_before` (B,) whether
    no contact was possible in the world's previous period (updated); `free` (B,) whether the
    world's last period ran in free space (`no_contact_possible`), updated (False for a new
    world: its bodies are where the arrays say)."""
    vg, vmax, dr, kf, gain, t0, dt, omega_max = (
        scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5], scalars[6], scalars[7])
    n = pos.shape[1]
    tail = dt - t0
    n_sub = durations.shape[0]
    phase_v = np.empty((2, n, 2))
    new_head = np.empty(n)
    omega = np.empty(n)
    tv = np.empty((n_sub, 2))
    slots = np.empty((n, 2))
    scratch, taken = np.empty((3, n)), np.zeros(max(obstacles.shape[1], n), dtype=np.bool_)
    tx, ty = np.empty(n_sub + 1), np.empty(n_sub + 1)
    for w in range(lo, hi):
        # --- command_velocities: each phase's chord velocity, the heading at the period's end
        for i in range(n):
            omega[i] = omegas[turns[w, i]]
            h, v0, w0, v1, w1 = head[w, i], prev_v[w, i], prev_w[w, i], speed[w, i], omega[i]
            h1 = h + w0 * t0
            for k in range(2):
                start, spd, turn, duration = (h, v0, w0, t0) if k == 0 else (h1, v1, w1, tail)
                half = 0.5 * turn * duration
                chord = spd * math.sin(half) / half if half != 0.0 else spd
                phase_v[k, i, 0] = chord * math.cos(start + half)
                phase_v[k, i, 1] = chord * math.sin(start + half)
            new_head[i] = (h1 + w1 * tail + math.pi) % (2 * math.pi) - math.pi
        # --- target_velocities: constant along a leg; a corner period follows the polyline
        j = leg[w]
        s1 = target_s[w] + vg * dt
        if s1 < cumulative[w, j + 1]:
            target_s[w] = s1
            t = s1 - cumulative[w, j]
            ux, uy = units[w, j, 0], units[w, j, 1]
            end_x, end_y = waypoints[w, j, 0] + t * ux, waypoints[w, j, 1] + t * uy
            for k in range(n_sub):
                tv[k, 0], tv[k, 1] = vg * ux, vg * uy
        else:
            p = n_points[w]
            for k in range(n_sub + 1):
                s = min(target_s[w] + vg * ends[k], length[w])
                tx[k] = _interp(s, cumulative[w, :p], waypoints[w, :p, 0])
                ty[k] = _interp(s, cumulative[w, :p], waypoints[w, :p, 1])
                if k == n_sub:
                    target_s[w] = s
            for k in range(n_sub):
                tv[k, 0] = (tx[k + 1] - tx[k]) / durations[k]
                tv[k, 1] = (ty[k + 1] - ty[k]) / durations[k]
            s = min(target_s[w], length[w] - 1e-12)  # Route.segment: the leg holding s
            j = 0
            while j < p - 2 and cumulative[w, j + 1] <= s:
                j += 1
            leg[w] = j
            end_x, end_y = tx[n_sub], ty[n_sub]
        # --- integrate: in free space the bodies' own motion, else the world's pymunk space
        was_free = free[w]
        clear = no_contact_possible(pos[w], tgt[w], obstacles[w], arena[w], scalars)
        free[w] = clear and clear_before[w]
        clear_before[w] = clear
        for i in range(n):  # t_n becomes t_{n-1}
            prev_pos[w, i, 0], prev_pos[w, i, 1] = pos[w, i, 0], pos[w, i, 1]
        prev_tgt[w, 0], prev_tgt[w, 1] = tgt[w, 0], tgt[w, 1]
        if free[w]:
            free_substeps(w, pos, phase_v, phase_steps, durations)
            tgt[w, 0], tgt[w, 1] = end_x, end_y  # pinned on the route, as in pymunk
            has_last_tv[w] = False  # the target body's velocity goes stale
        else:
            if was_free:  # the bodies have stood still while the world ran in free space
                for i in range(n):
                    call_set_vector(f_position, robots[w, i], pos[w, i, 0], pos[w, i, 1])
                call_set_vector(f_position, targets[w], tgt[w, 0], tgt[w, 1])
            k = 0
            for phase in range(2):
                for i in range(n):
                    call_set_vector(f_velocity, robots[w, i], phase_v[phase, i, 0], phase_v[phase, i, 1])
                for _ in range(phase_steps[phase]):
                    if not has_last_tv[w] or tv[k, 0] != last_tv[w, 0] or tv[k, 1] != last_tv[w, 1]:
                        last_tv[w, 0], last_tv[w, 1] = tv[k, 0], tv[k, 1]
                        has_last_tv[w] = True
                        call_set_vector(f_velocity, targets[w], tv[k, 0], tv[k, 1])
                    call_space_step(f_step, spaces[w], durations[k])
                    k += 1
            call_set_vector(f_position, targets[w], end_x, end_y)  # pin exactly on the route
            for i in range(n):
                pos[w, i, 0] = read_double(robots[w, i] + _POSITION)
                pos[w, i, 1] = read_double(robots[w, i] + _POSITION + 8)
            tgt[w, 0] = read_double(targets[w] + _POSITION)
            tgt[w, 1] = read_double(targets[w] + _POSITION + 8)
        # --- record: the new headings and the command just applied
        for i in range(n):
            head[w, i] = new_head[i]
            prev_v[w, i] = speed[w, i]
            prev_w[w, i] = omega[i]
        finished[w] = target_s[w] >= length[w] - 1e-12
        observe(w, pos, head, prev_v, prev_w, speed, tgt, prev_tgt, g_hat, leg, headings, obstacles, offsets,
                iref3, weights, gaps, scalars, obs_fields, slots, scratch, taken, obs, terms, costs, distance)


@njit(cache=True, nogil=True, parallel=True)
def step_worlds_parallel(n_ranges: int, *arrays) -> None:  # pragma: no cover - compiled
    """`step_worlds` of every world, split into `n_ranges` contiguous ranges run on numba's
    threads (`prange`); `arrays` are `step_worlds`' arguments after lo and hi. The same result
    for any split: worlds are independent, each its own chipmunk space."""
    n_worlds = arrays[3].shape[0]
    for t in prange(n_ranges):
        step_worlds(t * n_worlds // n_ranges, (t + 1) * n_worlds // n_ranges, *arrays)


@njit(cache=True)
def observe(
    w: int, pos: np.ndarray, head: np.ndarray, prev_v: np.ndarray, prev_w: np.ndarray, speed: np.ndarray,
    tgt: np.ndarray, prev_tgt: np.ndarray, g_hat: np.ndarray, leg: np.ndarray, headings: np.ndarray,
    obstacles: np.ndarray, offsets: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray,
    scalars: np.ndarray, obs_fields: np.ndarray, slots: np.ndarray, scratch: np.ndarray, taken: np.ndarray,
    obs: np.ndarray, terms: np.ndarray, costs: np.ndarray, distance: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested bit-identical to the single env
    """World w's reports at its current state: `realised_costs` then `observations`; `slots`
    (N, 2), `scratch` (3, N) and `taken` (M,) are work arrays, allocated once per step."""
    realised_costs(w, pos, tgt, leg, headings, obstacles, offsets, iref3, weights, gaps, slots, terms, costs, distance)
    observations(w, pos, head, prev_v, prev_w, speed, tgt, prev_tgt, g_hat, leg, headings, obstacles, offsets,
                 scalars, obs_fields, slots, obs, scratch, taken)


@njit(cache=True)
def realised_costs(
    w: int, pos: np.ndarray, tgt: np.ndarray, leg: np.ndarray, headings: np.ndarray, obstacles: np.ndarray,
    offsets: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray, slots: np.ndarray,
    terms: np.ndarray, costs: np.ndarray, distance: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested bit-identical to the single env
    """The model's part: world w's realised cost terms and costs (about the real target and its
    route heading) and each robot's distance to the target."""
    n = pos.shape[1]
    formation_slots(tgt[w, 0], tgt[w, 1], headings[w, leg[w]], offsets, slots)
    cost_terms(pos[w:w + 1], tgt[w], obstacles[w], slots, iref3, gaps, terms[w:w + 1])
    for i in range(n):
        costs[w, i] = weighted_cost(weights, i, terms[w, i, 0], terms[w, i, 1], terms[w, i, 2], terms[w, i, 3])
        distance[w, i] = math.hypot(pos[w, i, 0] - tgt[w, 0], pos[w, i, 1] - tgt[w, 1])


@njit(cache=True)
def observations(
    w: int, pos: np.ndarray, head: np.ndarray, prev_v: np.ndarray, prev_w: np.ndarray, speed: np.ndarray,
    tgt: np.ndarray, prev_tgt: np.ndarray, g_hat: np.ndarray, leg: np.ndarray, headings: np.ndarray,
    obstacles: np.ndarray, offsets: np.ndarray, scalars: np.ndarray, obs_fields: np.ndarray, slots: np.ndarray,
    obs: np.ndarray, scratch: np.ndarray, taken: np.ndarray,
) -> None:  # pragma: no cover - compiled; tested bit-identical to the single env
    """The observations' part: Eq. 9's speeds and ĝ for the next step, then world w's
    observations (slots about ĝ)."""
    vmax, dr, kf, gain, dt, omega_max = scalars[1], scalars[2], scalars[3], scalars[4], scalars[6], scalars[7]
    n = pos.shape[1]
    commanded_speeds(pos[w], tgt[w], prev_tgt[w], dt, gain, kf, dr, vmax, g_hat[w], speed[w])
    dx, dy = g_hat[w, 0] - tgt[w, 0], g_hat[w, 1] - tgt[w, 1]
    slot_heading = headings[w, leg[w]] if math.hypot(dx, dy) < 1e-9 else math.atan2(dy, dx)
    formation_slots(g_hat[w, 0], g_hat[w, 1], slot_heading, offsets, slots)
    v_norm, w_norm, s_norm = scratch[0], scratch[1], scratch[2]
    for i in range(n):
        v_norm[i], w_norm[i], s_norm[i] = prev_v[w, i] / vmax, prev_w[w, i] / omega_max, speed[w, i] / vmax
    obs[w] = 0.0
    taken[:] = False
    fill_observations_using(obs[w], pos[w], head[w], v_norm, w_norm, s_norm, tgt[w], g_hat[w], slots, obstacles[w],
                            obs_fields, taken)


@njit(cache=True)
def time_reports(
    part: int, pos: np.ndarray, head: np.ndarray, prev_v: np.ndarray, prev_w: np.ndarray, speed: np.ndarray,
    tgt: np.ndarray, prev_tgt: np.ndarray, g_hat: np.ndarray, leg: np.ndarray, headings: np.ndarray,
    obstacles: np.ndarray, offsets: np.ndarray, iref3: np.ndarray, weights: np.ndarray, gaps: np.ndarray,
    scalars: np.ndarray, obs_fields: np.ndarray, obs: np.ndarray, terms: np.ndarray, costs: np.ndarray,
    distance: np.ndarray,
) -> None:  # pragma: no cover - compiled; the benchmark's time breakdown
    """`realised_costs` (part 0) or `observations` (part 1) for every world, as a step computes
    them: for the benchmark's split of a step's time."""
    slots = np.empty((pos.shape[1], 2))
    scratch, taken = np.empty((3, pos.shape[1])), np.zeros(max(obstacles.shape[1], pos.shape[1]), dtype=np.bool_)
    for w in range(pos.shape[0]):
        if part == 0:
            realised_costs(w, pos, tgt, leg, headings, obstacles, offsets, iref3, weights, gaps, slots, terms, costs,
                           distance)
        else:
            observations(w, pos, head, prev_v, prev_w, speed, tgt, prev_tgt, g_hat, leg, headings, obstacles, offsets,
                         scalars, obs_fields, slots, obs, scratch, taken)


# --- snapshots: one world's state packed into one float64 row and back ---------------------
#
# `state` is the tuple of the engine's per-world arrays in `batched._WORLD_STATE` order: the
# dynamic state (positions, previous positions, headings, previous commands v and ω, target,
# previous target, the target's arc length and leg, the episode step, finished, clear_before,
# free), then the reports derived from it (Eq. 9's speeds, ĝ, observations, cost terms, costs,
# distances), copied rather than recomputed: a copy is cheaper than `observe`. Integers, flags
# and float32 observations are exact in float64.


@njit(cache=True)
def pack_world(w: int, state: tuple, robots: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """World w's rows of every array of `state`, one after another, then its robot bodies' bias
    velocities (2N: what the solver's position correction carries into the next step), into
    `out`."""
    k = 0
    for a in literal_unroll(state):
        for x in a[w:w + 1].reshape(-1):  # a view: the worlds' rows are contiguous
            out[k] = x
            k += 1
    for i in range(robots.shape[1]):
        out[k] = read_double(robots[w, i] + _BIAS)
        out[k + 1] = read_double(robots[w, i] + _BIAS + 8)
        k += 2


@njit(cache=True)
def unpack_worlds(targets: np.ndarray, row: np.ndarray, state: tuple, f_position: int, robots: np.ndarray,
                  target_bodies: np.ndarray) -> None:  # pragma: no cover - compiled
    """`row` (of `pack_world`) into each world of `targets`: its arrays, and its bodies moved to
    it with their bias velocities (the velocities are set by the next step)."""
    for j in targets:
        k = 0
        for a in literal_unroll(state):
            flat = a[j:j + 1].reshape(-1)
            for x in range(flat.size):
                flat[x] = row[k]
                k += 1
        pos, tgt = state[0], state[5]
        for i in range(pos.shape[1]):
            call_set_vector(f_position, robots[j, i], pos[j, i, 0], pos[j, i, 1])
            write_double(robots[j, i] + _BIAS, row[k])
            write_double(robots[j, i] + _BIAS + 8, row[k + 1])
            k += 2
        call_set_vector(f_position, target_bodies[j], tgt[j, 0], tgt[j, 1])
