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
its whole period, reports included, ~1.6 µs (2.0-2.3 µs with numba's reference counts, which
`step_worlds` and `observe_worlds` are compiled without). Called from Python each chipmunk call
would cost ~1 µs more.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import literal_unroll, njit, prange

from . import _chipmunk, first_use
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


# --- the engine's arrays, in named groups (numba compiles namedtuples of arrays) ------------


class Chipmunk(NamedTuple):
    """chipmunk's C functions (addresses, `_chipmunk.function_address`) and each world's space
    and bodies (addresses)."""

    space_step: int  #: cpSpaceStep
    set_velocity: int  #: cpBodySetVelocity
    set_position: int  #: cpBodySetPosition
    spaces: np.ndarray  #: (B,); 0 for a world whose space is not built yet (`BatchedEnv`: built lazily)
    robot_bodies: np.ndarray  #: (B, N)
    target_bodies: np.ndarray  #: (B,)
    needs_space: np.ndarray  #: set for a world skipped for want of its space (B,) bool


class WorldArrays(NamedTuple):
    """Each world's dynamic state (a row per world), Eq. 9's speeds and ĝ of it included."""

    pos: np.ndarray  #: p_i(t_n) (B, N, 2)
    prev_pos: np.ndarray  #: p_i(t_{n-1}) (B, N, 2)
    head: np.ndarray  #: θ_i(t_n) (B, N)
    prev_v: np.ndarray  #: v_i(t_{n-1}) (B, N)
    prev_w: np.ndarray  #: ω_i(t_{n-1}) (B, N)
    speed: np.ndarray  #: Eq. 9's v_i(t_n) (B, N)
    tgt: np.ndarray  #: g(t_n) (B, 2)
    prev_tgt: np.ndarray  #: g(t_{n-1}) (B, 2)
    g_hat: np.ndarray  #: ĝ, Eq. 6 (B, 2)
    target_s: np.ndarray  #: the target's arc length along its route (B,)
    leg: np.ndarray  #: the route leg holding it (B,) int64
    last_tv: np.ndarray  #: the target body's velocity last set (B, 2)
    has_last_tv: np.ndarray  #: whether `last_tv` is the body's (B,) bool
    clear_before: np.ndarray  #: no contact was possible in the previous period (B,) bool
    free: np.ndarray  #: the last period ran in free space (B,) bool
    finished: np.ndarray  #: the target has reached its route's end (B,) bool


class Routes(NamedTuple):
    """Each world's target route, padded to the longest (P waypoints)."""

    waypoints: np.ndarray  #: (B, P, 2)
    cumulative: np.ndarray  #: arc length at each waypoint (B, P), inf beyond the route
    units: np.ndarray  #: each leg's unit direction (B, P, 2)
    leg_headings: np.ndarray  #: each leg's direction (B, P) [rad]
    n_points: np.ndarray  #: waypoints of the route (B,) int64
    length: np.ndarray  #: the route's length (B,)


class Scene(NamedTuple):
    """Each world's obstacles and walls."""

    obstacles: np.ndarray  #: o_k (B, M, 2)
    arena: np.ndarray  #: x_min, y_min, x_max, y_max (B, 4)


class Team(NamedTuple):
    """The team's model constants (the same in every world) and the observation's fields."""

    omegas: np.ndarray  #: the turning rates of the three actions (3,)
    offsets: np.ndarray  #: formation offsets f_i (N, 2)
    iref3: np.ndarray  #: Iref3_i (N,)
    weights: np.ndarray  #: K1..K4 (N, 4)
    gaps: np.ndarray  #: Eq. 15's gaps (3,)
    obs_fields: np.ndarray  #: `ObservationLayout.fields()`


class Physics(NamedTuple):
    """The period's constants (Table 1 and the engine's)."""

    vg: float  #: target speed
    vmax: float  #: robots' top speed
    dr: float  #: robot radius Dr
    kf: float  #: Eq. 9's feed-forward gain
    gain: float  #: Eq. 9's gain kp·vmax / (km·Dr)
    t0: float  #: the command delay T0
    dt: float  #: the control period
    omega_max: float  #: the largest turning rate
    r_obstacle: float  #: obstacle radius
    r_wall: float  #: wall segments' radius


class Substeps(NamedTuple):
    """The pymunk substeps of a period."""

    phase_steps: np.ndarray  #: substeps in the delay phase, in the new-command phase (2,)
    durations: np.ndarray  #: each substep's length (S,)
    ends: np.ndarray  #: the cumulative substep ends (S + 1,)


class Reports(NamedTuple):
    """What a step reports of each world's new state."""

    obs: np.ndarray  #: observations (B, N, D) float32
    terms: np.ndarray  #: realised cost terms I1..I4 (B, N, 4)
    costs: np.ndarray  #: realised costs I_i (B, N)
    distance: np.ndarray  #: each robot's distance to the target (B, N)


class Outputs(NamedTuple):
    """What `BatchedEnv.step` returns of each world, in arrays new every step (the caller keeps
    them): the parallel step writes them world by world on the thread that stepped the world
    (`publish_worlds`), where copying the reports after it was a serial share of the step."""

    obs: np.ndarray  #: observations (B, N, D) float32
    rewards: np.ndarray  #: −I_i (B, N)
    costs: np.ndarray  #: I_i (B, N)
    terms: np.ndarray  #: I1..I4, one (B, N) plane each (4, B, N)
    contacts: np.ndarray  #: the contacts begun, one (B, N) plane per kind (4, B, N) int64
    distance: np.ndarray  #: each robot's distance to the target (B, N)


class Engine(NamedTuple):
    """Everything a control period reads and writes: the actions `turns` (B, N) int64 and the
    groups above (`BatchedEnv.kernel_arguments`)."""

    turns: np.ndarray
    chipmunk: Chipmunk
    worlds: WorldArrays
    routes: Routes
    scene: Scene
    team: Team
    physics: Physics
    substeps: Substeps
    reports: Reports


class Work(NamedTuple):
    """Scratch arrays of one thread's periods (`work_arrays`): `BatchedEnv` keeps one, each
    parallel range and each rollout call allocates its own."""

    phase_v: np.ndarray  #: each phase's chord velocities (2, N, 2)
    new_head: np.ndarray  #: headings at the period's end (N,)
    omega: np.ndarray  #: the turning rates commanded (N,)
    tv: np.ndarray  #: the target's velocity in each substep (S, 2)
    tx: np.ndarray  #: the target's x at each substep end (S + 1,)
    ty: np.ndarray  #: its y (S + 1,)
    slots: np.ndarray  #: formation slots (N, 2)
    scratch: np.ndarray  #: normalised speeds (3, N)
    taken: np.ndarray  #: the observation's nearest-k picks (max(M, N),) bool


@njit(cache=True)
def work_arrays(n: int, m: int, n_sub: int) -> Work:  # pragma: no cover - compiled
    """`Work` for N robots, M obstacles and S substeps."""
    return Work(np.empty((2, n, 2)), np.empty(n), np.empty(n), np.empty((n_sub, 2)), np.empty(n_sub + 1),
                np.empty(n_sub + 1), np.empty((n, 2)), np.empty((3, n)), np.zeros(max(m, n), dtype=np.bool_))


# --- a control period, stage by stage (`physics.World.step`'s stages) ----------------------


@njit(cache=True)
def no_contact_possible(pos: np.ndarray, tgt: np.ndarray, obstacles: np.ndarray, arena: np.ndarray,
                        c: Physics) -> bool:  # pragma: no cover - compiled
    """Whether no contact can begin in this control period: every gap between two bodies that
    pymunk collides (robot-robot, robot-target, robot-obstacle, robot-wall) exceeds what both
    can travel in one period (a robot at most vmax·dt: its chord is at most its arc; the
    target vg·dt), plus 1 µm."""
    reach = c.vmax * c.dt + 1e-6
    n = pos.shape[0]
    for i in range(n):
        x, y = pos[i, 0], pos[i, 1]
        if min(x - arena[0], arena[2] - x, y - arena[1], arena[3] - y) - c.dr - c.r_wall <= reach:
            return False
        if math.hypot(x - tgt[0], y - tgt[1]) - 2.0 * c.dr <= reach + c.vg * c.dt:
            return False
        for o in range(obstacles.shape[0]):
            if math.hypot(x - obstacles[o, 0], y - obstacles[o, 1]) - c.dr - c.r_obstacle <= reach:
                return False
        for j in range(i + 1, n):
            if math.hypot(x - pos[j, 0], y - pos[j, 1]) - 2.0 * c.dr <= 2.0 * reach:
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


@njit(cache=True, inline="always")  # inlined: no call, no copy of the groups per world
def command_velocities(w: int, turns: np.ndarray, s: WorldArrays, omegas: np.ndarray, c: Physics,
                       work: Work) -> None:  # pragma: no cover - compiled
    """`World.command_velocities`: each robot's chord velocity in the delay phase (the previous
    command) and in the new-command phase into `work.phase_v`, its heading at the period's end
    into `work.new_head`, the turning rate commanded into `work.omega`."""
    tail = c.dt - c.t0
    for i in range(s.pos.shape[1]):
        work.omega[i] = omegas[turns[w, i]]
        h, v0, w0, v1, w1 = s.head[w, i], s.prev_v[w, i], s.prev_w[w, i], s.speed[w, i], work.omega[i]
        h1 = h + w0 * c.t0
        for k in range(2):
            start, spd, turn, duration = (h, v0, w0, c.t0) if k == 0 else (h1, v1, w1, tail)
            half = 0.5 * turn * duration
            chord = spd * math.sin(half) / half if half != 0.0 else spd
            work.phase_v[k, i, 0] = chord * math.cos(start + half)
            work.phase_v[k, i, 1] = chord * math.sin(start + half)
        work.new_head[i] = (h1 + w1 * tail + math.pi) % (2 * math.pi) - math.pi


@njit(cache=True)
def corner_velocities(w: int, s: WorldArrays, r: Routes, c: Physics, sub: Substeps,
                      work: Work) -> tuple[float, float]:  # pragma: no cover - compiled
    """`World.target_velocities` in a period that turns a route corner: the target follows the
    polyline, its velocity in each substep into `work.tv`; its arc length and leg advanced.
    Returns where the period ends on the route."""
    n_sub = sub.durations.shape[0]
    p = r.n_points[w]
    tx, ty = work.tx, work.ty
    for k in range(n_sub + 1):
        arc = min(s.target_s[w] + c.vg * sub.ends[k], r.length[w])
        tx[k] = _interp(arc, r.cumulative[w, :p], r.waypoints[w, :p, 0])
        ty[k] = _interp(arc, r.cumulative[w, :p], r.waypoints[w, :p, 1])
        if k == n_sub:
            s.target_s[w] = arc
    for k in range(n_sub):
        work.tv[k, 0] = (tx[k + 1] - tx[k]) / sub.durations[k]
        work.tv[k, 1] = (ty[k + 1] - ty[k]) / sub.durations[k]
    arc = min(s.target_s[w], r.length[w] - 1e-12)  # Route.segment: the leg holding the arc length
    j = 0
    while j < p - 2 and r.cumulative[w, j + 1] <= arc:
        j += 1
    s.leg[w] = j
    return tx[n_sub], ty[n_sub]


@njit(cache=True)
def pymunk_substeps(w: int, s: WorldArrays, ch: Chipmunk, sub: Substeps, work: Work, end_x: float, end_y: float,
                    was_free: bool) -> None:  # pragma: no cover - compiled
    """`World.integrate` in a period in which a contact is possible: the world's pymunk
    substeps (the bodies first moved to the arrays' positions if the world ran in free space),
    the target pinned at (`end_x`, `end_y`) on its route; the new positions read back."""
    n = s.pos.shape[1]
    robots, target, tv, pos = ch.robot_bodies, ch.target_bodies[w], work.tv, s.pos
    if was_free:  # the bodies have stood still while the world ran in free space
        for i in range(n):
            call_set_vector(ch.set_position, robots[w, i], pos[w, i, 0], pos[w, i, 1])
        call_set_vector(ch.set_position, target, s.tgt[w, 0], s.tgt[w, 1])
    k = 0
    for phase in range(2):
        for i in range(n):
            call_set_vector(ch.set_velocity, robots[w, i], work.phase_v[phase, i, 0], work.phase_v[phase, i, 1])
        for _ in range(sub.phase_steps[phase]):
            if not s.has_last_tv[w] or tv[k, 0] != s.last_tv[w, 0] or tv[k, 1] != s.last_tv[w, 1]:
                s.last_tv[w, 0], s.last_tv[w, 1] = tv[k, 0], tv[k, 1]
                s.has_last_tv[w] = True
                call_set_vector(ch.set_velocity, target, tv[k, 0], tv[k, 1])
            call_space_step(ch.space_step, ch.spaces[w], sub.durations[k])
            k += 1
    call_set_vector(ch.set_position, target, end_x, end_y)  # pin exactly on the route
    for i in range(n):
        pos[w, i, 0] = read_double(robots[w, i] + _POSITION)
        pos[w, i, 1] = read_double(robots[w, i] + _POSITION + 8)
    s.tgt[w, 0] = read_double(target + _POSITION)
    s.tgt[w, 1] = read_double(target + _POSITION + 8)


@njit(cache=True, inline="always")  # inlined: no call, no copy of the groups per world
def record(w: int, s: WorldArrays, r: Routes, work: Work) -> None:  # pragma: no cover - compiled
    """`World.record`: the new headings and the command just applied; whether the target has
    reached its route's end."""
    for i in range(s.pos.shape[1]):
        s.head[w, i] = work.new_head[i]
        s.prev_v[w, i] = s.speed[w, i]
        s.prev_w[w, i] = work.omega[i]
    s.finished[w] = s.target_s[w] >= r.length[w] - 1e-12


@njit(cache=True, nogil=True, _nrt=False)
def step_worlds(lo: int, hi: int, e: Engine, work: Work) -> None:  # pragma: no cover - compiled; tested against the single env
    """One control period of worlds lo..hi−1 (see the module docstring), in place: the stages
    of `physics.World.step`, then the reports of the new state (`observe_worlds`); `work`
    is the calling thread's scratch arrays (`work_arrays`).

    `e.worlds.speed` holds Eq. 9's speeds of the current state and `g_hat` its ĝ, both updated
    for the new state; `clear_before` whether no contact was possible in the world's previous
    period, `free` whether its last period ran in free space (False for a new world: its
    bodies are where the arrays say), both updated.

    A world without a space (`e.chipmunk.spaces[w]` 0) steps while it runs in free space; in a
    period that needs pymunk it is left untouched and flagged in `e.chipmunk.needs_space`, for
    the caller to build its space and step it again (`BatchedEnv._step_kernel`)."""
    # Compiled without numba's reference counts (`_nrt=False`): numba counts a reference to
    # every array taken out of a group, every view and every array argument of a call (an
    # atomic add and subtract each) and prunes those counts only where no call comes between
    # — ~150 atomics a world, a quarter of a period (perf). The arrays belong to the caller for
    # the whole call and nothing here allocates (the scratch arrays come in `work`; a callee
    # that returned a new array would leak it: none does). Every group is taken apart once,
    # here; `World.target_velocities` and `World.integrate` are written out below, their rare
    # paths (corners, contacts) calls.
    s, r, c, sub, ch, scene, team, reports = (e.worlds, e.routes, e.physics, e.substeps, e.chipmunk, e.scene, e.team,
                                              e.reports)
    turns, omegas, spaces, needs_space = e.turns, team.omegas, ch.spaces, ch.needs_space
    obstacles, arena = scene.obstacles, scene.arena
    pos, prev_pos, tgt, prev_tgt, target_s, leg = s.pos, s.prev_pos, s.tgt, s.prev_tgt, s.target_s, s.leg
    free, clear_before, has_last_tv = s.free, s.clear_before, s.has_last_tv
    cumulative, units, waypoints = r.cumulative, r.units, r.waypoints
    vg, dt, phase_steps, durations = c.vg, c.dt, sub.phase_steps, sub.durations
    n = pos.shape[1]
    tv = work.tv
    for w in range(lo, hi):
        # positions and target are the period's start until they are integrated: check first
        clear = no_contact_possible(pos[w], tgt[w], obstacles[w], arena[w], c)
        if spaces[w] == 0 and not (clear and clear_before[w]):
            needs_space[w] = True
            continue
        command_velocities(w, turns, s, omegas, c, work)
        # target velocities: constant along a leg; a corner period follows the polyline
        j = leg[w]
        s1 = target_s[w] + vg * dt
        if s1 < cumulative[w, j + 1]:
            target_s[w] = s1
            t = s1 - cumulative[w, j]
            ux, uy = units[w, j, 0], units[w, j, 1]
            end_x, end_y = waypoints[w, j, 0] + t * ux, waypoints[w, j, 1] + t * uy
            for k in range(tv.shape[0]):
                tv[k, 0], tv[k, 1] = vg * ux, vg * uy
        else:
            end_x, end_y = corner_velocities(w, s, r, c, sub, work)
        # integrate: in free space the bodies' own motion, else the world's pymunk substeps
        was_free = free[w]
        free[w] = clear and clear_before[w]
        clear_before[w] = clear
        for i in range(n):  # t_n becomes t_{n-1}
            prev_pos[w, i, 0], prev_pos[w, i, 1] = pos[w, i, 0], pos[w, i, 1]
        prev_tgt[w, 0], prev_tgt[w, 1] = tgt[w, 0], tgt[w, 1]
        if free[w]:
            free_substeps(w, pos, work.phase_v, phase_steps, durations)
            tgt[w, 0], tgt[w, 1] = end_x, end_y  # pinned on the route, as in pymunk
            has_last_tv[w] = False  # the target body's velocity goes stale
        else:
            pymunk_substeps(w, s, ch, sub, work, end_x, end_y, was_free)
        record(w, s, r, work)
    observe_worlds(lo, hi, needs_space, ALL_REPORTS, s, r, scene, team, c, work, reports)


@njit(cache=True, nogil=True, _nrt=False)
def publish_worlds(lo: int, hi: int, r: Reports, contacts: np.ndarray, out: Outputs) -> None:  # pragma: no cover - compiled
    """Worlds lo..hi−1's reports and contacts begun (B, N, 4) copied into `out`."""
    obs, terms, costs, distance = r.obs, r.terms, r.costs, r.distance
    n, d = obs.shape[1], obs.shape[2]
    for w in range(lo, hi):
        for i in range(n):
            for j in range(d):
                out.obs[w, i, j] = obs[w, i, j]
            out.costs[w, i], out.rewards[w, i], out.distance[w, i] = costs[w, i], -costs[w, i], distance[w, i]
            for k in range(4):
                out.terms[k, w, i] = terms[w, i, k]
                out.contacts[k, w, i] = contacts[w, i, k]


@njit(cache=True, nogil=True, _nrt=False)
def end_step(finished: np.ndarray, steps: np.ndarray, max_cycles: int, costs: np.ndarray, terminated: np.ndarray,
             truncated: np.ndarray, episode_step: np.ndarray) -> tuple[int, int]:  # pragma: no cover - compiled
    """After a step of every world: its step counted (`steps` += 1, copied into `episode_step`),
    whether its episode ended — terminated (the target finished its route) or truncated
    (`max_cycles` steps reached first) — and the check of its realised costs. Returns how many
    episodes ended and the first world whose costs are not finite (−1: none). One loop where
    seven numpy calls cost a small batch's step a tenth of its time."""
    ended, bad = 0, -1
    for w in range(finished.shape[0]):
        steps[w] += 1
        episode_step[w] = steps[w]
        terminated[w] = finished[w]
        truncated[w] = not finished[w] and steps[w] >= max_cycles
        if terminated[w] or truncated[w]:
            ended += 1
        if bad < 0:
            for i in range(costs.shape[1]):
                if not np.isfinite(costs[w, i]):
                    bad = w
    return ended, bad


@njit(cache=True, nogil=True, parallel=True)
def step_worlds_parallel(n_ranges: int, e: Engine, contacts: np.ndarray, out: Outputs) -> None:  # pragma: no cover - compiled
    """`step_worlds` of every world, split into `n_ranges` contiguous ranges run on numba's
    threads (`prange`), each range's outputs then published into `out` on its thread
    (`publish_worlds`; `out` empty: none). The same result for any split: worlds are
    independent, each its own chipmunk space."""
    # numba's parallel loops take arrays and scalars, not tuples of arrays (they fail to compile,
    # or lose writes): the groups go in field by field and each range rebuilds them
    turns, (space_step, set_velocity, set_position, spaces, robot_bodies, target_bodies, needs_space) = e.turns, e.chipmunk
    (pos, prev_pos, head, prev_v, prev_w, speed, tgt, prev_tgt, g_hat, target_s, leg, last_tv, has_last_tv,
     clear_before, free, finished) = e.worlds
    waypoints, cumulative, units, leg_headings, n_points, length = e.routes
    obstacles, arena = e.scene
    omegas, offsets, iref3, weights, gaps, obs_fields = e.team
    vg, vmax, dr, kf, gain, t0, dt, omega_max, r_obstacle, r_wall = e.physics
    phase_steps, durations, ends = e.substeps
    obs, terms, costs, distance = e.reports
    out_obs, out_rewards, out_costs, out_terms, out_contacts, out_distance = out
    n_worlds = turns.shape[0]
    for t in prange(n_ranges):
        work = work_arrays(pos.shape[1], obstacles.shape[1], durations.shape[0])
        lo, hi = t * n_worlds // n_ranges, (t + 1) * n_worlds // n_ranges
        step_worlds(lo, hi, Engine(
            turns, Chipmunk(space_step, set_velocity, set_position, spaces, robot_bodies, target_bodies, needs_space),
            WorldArrays(pos, prev_pos, head, prev_v, prev_w, speed, tgt, prev_tgt, g_hat, target_s, leg, last_tv,
                        has_last_tv, clear_before, free, finished),
            Routes(waypoints, cumulative, units, leg_headings, n_points, length), Scene(obstacles, arena),
            Team(omegas, offsets, iref3, weights, gaps, obs_fields),
            Physics(vg, vmax, dr, kf, gain, t0, dt, omega_max, r_obstacle, r_wall),
            Substeps(phase_steps, durations, ends), Reports(obs, terms, costs, distance)), work)
        if out_obs.shape[0] > 0:
            publish_worlds(lo, hi, Reports(obs, terms, costs, distance), contacts,
                           Outputs(out_obs, out_rewards, out_costs, out_terms, out_contacts, out_distance))


# --- the reports of a world's state ----------------------------------------------------------


#: `observe_worlds`' parts: both. A numpy integer, not a Python one: numba types a literal int
#: argument as its own type (Literal[int](3)) and would compile `observe_worlds` once more for it
ALL_REPORTS = np.int64(3)


@njit(cache=True, nogil=True, _nrt=False)
def observe_worlds(lo: int, hi: int, skip: np.ndarray, parts: int, s: WorldArrays, r: Routes, scene: Scene,
                   team: Team, c: Physics, work: Work, out: Reports) -> None:  # pragma: no cover - compiled; tested bit-identical to the single env
    """The reports of worlds lo..hi−1 at their current state, but those with `skip[w]`: the
    model's realised cost terms and costs (about the real target and its route heading) and
    each robot's distance to the target (`parts` & 1), then Eq. 9's speeds and ĝ for the next
    step and the observations, slots about ĝ (`parts` & 2)."""
    # one loop over the worlds, compiled once for the reset and the step (an inlined stage
    # compiles into each caller), without reference counts as `step_worlds` is
    pos, head, tgt, prev_tgt, leg, g_hat, speed = s.pos, s.head, s.tgt, s.prev_tgt, s.leg, s.g_hat, s.speed
    prev_v, prev_w, leg_headings, obstacles = s.prev_v, s.prev_w, r.leg_headings, scene.obstacles
    offsets, iref3, gaps, weights, obs_fields = team.offsets, team.iref3, team.gaps, team.weights, team.obs_fields
    obs, terms, costs, distance = out.obs, out.terms, out.costs, out.distance
    slots, taken = work.slots, work.taken
    v_norm, w_norm, s_norm = work.scratch[0], work.scratch[1], work.scratch[2]
    n = pos.shape[1]
    for w in range(lo, hi):
        if skip[w]:
            continue
        if parts & 1:  # `model.realised_cost_terms`, Eq. 14
            formation_slots(tgt[w, 0], tgt[w, 1], leg_headings[w, leg[w]], offsets, slots)
            cost_terms(pos[w:w + 1], tgt[w], obstacles[w], slots, iref3, gaps, terms[w:w + 1])
            for i in range(n):
                t = terms[w, i]
                costs[w, i] = weighted_cost(weights, i, t[0], t[1], t[2], t[3])
                distance[w, i] = math.hypot(pos[w, i, 0] - tgt[w, 0], pos[w, i, 1] - tgt[w, 1])
        if parts & 2:  # `model.estimate` (Eqs. 5, 6, 9), then `observations.build_observations`
            commanded_speeds(pos[w], tgt[w], prev_tgt[w], c.dt, c.gain, c.kf, c.dr, c.vmax, g_hat[w], speed[w])
            dx, dy = g_hat[w, 0] - tgt[w, 0], g_hat[w, 1] - tgt[w, 1]
            slot_heading = leg_headings[w, leg[w]] if math.hypot(dx, dy) < 1e-9 else math.atan2(dy, dx)
            formation_slots(g_hat[w, 0], g_hat[w, 1], slot_heading, offsets, slots)
            for i in range(n):
                v_norm[i], w_norm[i], s_norm[i] = prev_v[w, i] / c.vmax, prev_w[w, i] / c.omega_max, speed[w, i] / c.vmax
            obs[w] = 0.0
            taken[:] = False
            fill_observations_using(obs[w], pos[w], head[w], v_norm, w_norm, s_norm, tgt[w], g_hat[w], slots,
                                    obstacles[w], obs_fields, taken)


@njit(cache=True)
def time_reports(part: int, e: Engine) -> None:  # pragma: no cover - compiled; the benchmark's time breakdown
    """The realised costs (part 0) or the observations (part 1) of every world, as a step
    computes them: for the benchmark's split of a step's time."""
    s = e.worlds
    work = work_arrays(s.pos.shape[1], e.scene.obstacles.shape[1], e.substeps.durations.shape[0])
    observe_worlds(0, s.pos.shape[0], e.chipmunk.needs_space, 1 << part, s, e.routes, e.scene, e.team, e.physics,
                   work, e.reports)


# --- snapshots: one world's state packed into one float64 row and back ---------------------
#
# `state` is the tuple of the engine's per-world arrays in `batched._WORLD_STATE` order: the
# dynamic state (positions, previous positions, headings, previous commands v and ω, target,
# previous target, the target's arc length and leg, the episode step, finished, clear_before,
# free), then the reports derived from it (Eq. 9's speeds, ĝ, observations, cost terms, costs,
# distances), copied rather than recomputed: a copy is cheaper than `observe_worlds`. Integers, flags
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
        built = robots[w, i] != 0  # a world without a space has never been stepped by chipmunk: no bias
        out[k] = read_double(robots[w, i] + _BIAS) if built else 0.0
        out[k + 1] = read_double(robots[w, i] + _BIAS + 8) if built else 0.0
        k += 2


@njit(cache=True)
def unpack_worlds(targets: np.ndarray, row: np.ndarray, state: tuple, f_position: int, robots: np.ndarray,
                  target_bodies: np.ndarray) -> None:  # pragma: no cover - compiled
    """`row` (of `pack_world`) into each world of `targets`: its arrays, and its bodies moved to
    it with their bias velocities (the velocities are set by the next step); a world without a
    space takes the arrays only (its bias is zero: `BatchedEnv.restore` builds the space of one
    that must carry chipmunk state)."""
    for j in targets:
        k = 0
        for a in literal_unroll(state):
            flat = a[j:j + 1].reshape(-1)
            for x in range(flat.size):
                flat[x] = row[k]
                k += 1
        if target_bodies[j] == 0:
            continue
        pos, tgt = state[0], state[5]
        for i in range(pos.shape[1]):
            call_set_vector(f_position, robots[j, i], pos[j, i, 0], pos[j, i, 1])
            write_double(robots[j, i] + _BIAS, row[k])
            write_double(robots[j, i] + _BIAS + 8, row[k + 1])
            k += 2
        call_set_vector(f_position, target_bodies[j], tgt[j, 0], tgt[j, 1])


first_use.register(__name__, "gt_tracking_env.env:first_use_workload", _chipmunk.PYTHON_FORMS)  # interpreted until compiled, on a first use
