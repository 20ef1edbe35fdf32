"""Rigid-body physics of the robots, the target and the obstacles (pymunk 7).

Robots are dynamic discs driven as unicycles: within each phase of a control period the
body's velocity is the chord of the exact unicycle arc, so that in free space the trajectory
matches the closed form, while pymunk resolves contacts. The command delay T0 of the paper
is applied here: the previous command acts for T0, the new one for dt − T0. The target is a
kinematic disc moving at `vg` along its route; obstacles and arena walls are static.

`World` owns the robots' whole kinematic state (current and previous positions, headings,
previous commands, target and previous target) and hands it out as one `Kinematics`
snapshot. Its `step` reads as named stages, as mpe2's `World.step` does:
`command_velocities` → `target_velocities` → `integrate` → `record`. It is the readable
definition of the physics: the env steps the compiled form (`_batch_kernels.step_worlds`,
which builds each world's space with `World` and is tested equal to its `step`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pymunk

from . import _chipmunk
from .params import Params
from .scenarios import Route, Scenario


def _frozen(values) -> np.ndarray:
    """A read-only float array: `GameState` shares such arrays instead of copying them."""
    out = np.array(values, dtype=float)
    out.flags.writeable = False
    return out


#: Contact kinds counted per robot, in column order.
CONTACT_KINDS = ("robot", "target", "obstacle", "wall")
_ROBOT, _TARGET, _OBSTACLE, _WALL = 1, 2, 3, 4
#: Robot mass [kg]; any positive value works, pushes between robots depend on the ratio only.
ROBOT_MASS = 1.0
WALL_RADIUS = 0.01


def substep_phases(params: Params, substeps: int) -> tuple[tuple[float, int], tuple[float, int]]:
    """(duration, count) of the substeps in the delay phase (the previous command, T0) and
    in the new-command phase (dt − T0); the delay phase gets at least one substep when T0 > 0."""
    k1 = round(substeps * params.T0 / params.dt) if params.T0 > 0 else 0
    if params.T0 > 0:
        k1 = min(max(k1, 1), substeps - 1)
    return (params.T0 / k1 if k1 else 0.0, k1), ((params.dt - params.T0) / (substeps - k1), substeps - k1)


def substep_schedule(params: Params, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Each substep's duration (S,) and the cumulative ends (S + 1,) from 0 to dt [s], in the
    order of `substep_phases` (the target's route is sampled at these ends)."""
    (h0, k0), (h1, k1) = substep_phases(params, substeps)
    durations = np.array([h0] * k0 + [h1] * k1)
    return durations, np.concatenate([[0.0], np.cumsum(durations)])


#: Largest distance a body may travel in one substep, as a share of Dr: beyond it, contacts
#: are found too late (deep penetration) or not at all (tunnelling through walls and discs).
MAX_SUBSTEP_TRAVEL = 0.05


def check_substep_travel(params: Params, substeps: int) -> None:
    """Refuse a configuration in which the fastest body (a robot at vmax or the target at vg)
    moves more than `MAX_SUBSTEP_TRAVEL`·Dr in one substep, naming the limit and a fix."""
    longest = max(h for h, count in substep_phases(params, substeps) if count)
    speed = max(params.vmax, params.vg)
    limit = MAX_SUBSTEP_TRAVEL * params.Dr
    if speed * longest > limit:
        needed = substeps
        while speed * max(h for h, c in substep_phases(params, needed) if c) > limit:
            needed += 1
        raise ValueError(
            f"substeps={substeps} with max(vmax, vg)={speed} m/s and dt={params.dt} s lets a body move "
            f"{speed * longest:.4g} m in one substep; at most {MAX_SUBSTEP_TRAVEL}*Dr = {limit:.4g} m keeps "
            f"contacts from tunnelling: use substeps >= {needed}, or a smaller vmax, vg or dt"
        )


class Kinematics(NamedTuple):
    """The world's kinematic state at t_n, as read-only arrays (the camera model of docs/model.md)."""

    positions: np.ndarray  #: p_i(t_n), (N, 2) [m]
    prev_positions: np.ndarray  #: p_i(t_{n−1}), (N, 2) [m]
    headings: np.ndarray  #: θ_i(t_n), (N,) [rad]
    prev_v: np.ndarray  #: v_i(t_{n−1}), (N,) [m/s]
    prev_omega: np.ndarray  #: ω_i(t_{n−1}), (N,) [rad/s]
    target: np.ndarray  #: g(t_n), (2,) [m]
    prev_target: np.ndarray  #: g(t_{n−1}), (2,) [m]
    target_heading: float  #: direction of the target's current leg [rad]


def _count_contact(arbiter: pymunk.Arbiter, _space: pymunk.Space, data: tuple) -> None:
    """Collision `begin` handler: one contact more for each robot in the pair."""
    contacts, shape_robot, column = data
    for shape in arbiter.shapes:
        robot = shape_robot.get(shape)
        if robot is not None:
            contacts[robot, column] += 1


class World:
    """The physical world of one episode: a pymunk space plus the robots' unicycle state.

    Args:
        scenario: route, obstacles and arena.
        params: Table 1 parameters (Dr, vg, dt, T0, obstacle radius).
        positions: initial robot positions, shape (N, 2) [m].
        headings: initial robot headings, shape (N,) [rad].
        substeps: physics substeps per control period (>= 2 when T0 > 0).
        contacts: where pymunk counts the contacts, an int64 array (N, 4) (default: a new
            one); the batched engine passes views into one array for all its worlds.
        target: the target's position (2,) [m] (default: its route's start); the batched
            engine builds a world's space when it first needs pymunk, mid-episode.
    """

    def __init__(
        self,
        scenario: Scenario,
        params: Params,
        positions: np.ndarray,
        headings: np.ndarray,
        substeps: int = 10,
        contacts: np.ndarray | None = None,
        target: np.ndarray | None = None,
    ) -> None:
        self.params = params
        self.route: Route = scenario.route
        self.obstacles = scenario.obstacles
        self.n_robots = len(positions)
        self.substeps = substeps
        #: (duration, count) of the substeps in the delay phase and the new-command phase.
        self.phases = substep_phases(params, substeps)
        self.contacts = np.zeros((self.n_robots, len(CONTACT_KINDS)), dtype=np.int64) if contacts is None else contacts
        self.space = self._build_space(scenario, positions, self.route.point(0.0) if target is None else target)
        self._substep_durations, self._substep_ends = substep_schedule(params, substeps)
        self.space.step(0.0)  # pymunk's checks of the bodies (a zero step moves nothing)
        self._bind_handles()

        # the target: arc length travelled, current leg, and where this period ends
        self.target_s = 0.0
        self._leg = 0
        self._leg_unit = [tuple(u) for u in self.route.units.tolist()]
        self._last_target_v: tuple[float, float] | None = None
        self._target_end = tuple(self.route.point(0.0).tolist())
        # the robots' state at t_n; at the start previous = current, previous command (0, 0)
        self.positions = self._read_positions()
        self.prev_positions = self.positions
        self.target = self._read_target()
        self.prev_target = self.target
        self.headings = _frozen(headings)
        self.prev_v = _frozen(np.zeros(self.n_robots))
        self.prev_omega = _frozen(np.zeros(self.n_robots))

    def _build_space(self, scenario: Scenario, positions: np.ndarray, target: np.ndarray) -> pymunk.Space:
        """Robots (dynamic discs), target (kinematic disc), obstacles and walls (static), and
        the contact counters."""
        params = self.params
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.collision_slop = 1e-4  # metres: pymunk's default (0.1) is meant for pixels
        space.iterations = 20
        # Overlap left after 1 s (default 0.0018): stronger, so that the v·h a pushing robot
        # gains at each phase start is worked off within the phase (penetration << 1 mm).
        space.collision_bias = 1e-12

        self.bodies: list[pymunk.Body] = []
        #: every shape in the order added: robots, target, obstacles, walls (snapshots name them so)
        self.shapes: list[pymunk.Shape] = []
        shape_robot: dict[pymunk.Shape, int] = {}
        for i in range(self.n_robots):
            body = pymunk.Body(ROBOT_MASS, math.inf)
            body.position = tuple(positions[i])
            shape = pymunk.Circle(body, params.Dr)
            shape.friction = 0.0
            shape.elasticity = 0.0
            shape.collision_type = _ROBOT
            space.add(body, shape)
            self.bodies.append(body)
            self.shapes.append(shape)
            shape_robot[shape] = i
        self.target_body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.target_body.position = tuple(target)
        target_shape = pymunk.Circle(self.target_body, params.Dr)
        target_shape.collision_type = _TARGET
        space.add(self.target_body, target_shape)
        self.shapes.append(target_shape)
        for o in self.obstacles:
            shape = pymunk.Circle(space.static_body, params.obstacle_radius, offset=tuple(o))
            shape.collision_type = _OBSTACLE
            shape.friction = 0.0
            space.add(shape)
            self.shapes.append(shape)
        x0, y0, x1, y1 = scenario.arena
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        for a, b in zip(corners, corners[1:] + corners[:1]):
            wall = pymunk.Segment(space.static_body, a, b, WALL_RADIUS)
            wall.collision_type = _WALL
            wall.friction = 0.0
            space.add(wall)
            self.shapes.append(wall)

        for column, other in enumerate((_ROBOT, _TARGET, _OBSTACLE, _WALL)):
            # the counter's state travels as the handler's data, so a copy of the space counts
            # into the copy's array
            space.on_collision(_ROBOT, other, begin=_count_contact, data=(self.contacts, shape_robot, column))
        return space

    def _bind_handles(self) -> None:
        """chipmunk's handles of the robots' bodies, the target's and the space (cffi): what
        the engine's kernels step by address (`_chipmunk.address`)."""
        self.robot_handles = [_chipmunk.body_handle(b) for b in self.bodies]
        self.target_handle = _chipmunk.body_handle(self.target_body)
        self.space_handle = _chipmunk.space_handle(self.space)

    # --- reading ------------------------------------------------------------------------

    def kinematics(self) -> Kinematics:
        """The whole kinematic state at t_n (read-only arrays, shared, not copied)."""
        return Kinematics(
            self.positions, self.prev_positions, self.headings, self.prev_v, self.prev_omega,
            self.target, self.prev_target, self.target_heading(),
        )

    def target_heading(self) -> float:
        """Direction of the target's current leg (the last leg once it has arrived) [rad]."""
        return float(self.route.leg_headings[self._leg])

    @property
    def target_finished(self) -> bool:
        return self.target_s >= self.route.length - 1e-12

    def _read_positions(self) -> np.ndarray:
        return _frozen(_chipmunk.positions(self.robot_handles))

    def _read_target(self) -> np.ndarray:
        q = _chipmunk.get_position(self.target_handle)
        return _frozen((q.x, q.y))

    # --- stepping -----------------------------------------------------------------------

    def step(self, v: np.ndarray, omega: np.ndarray | list[float]) -> np.ndarray:
        """Advance one control period with the new command (v, ω) per robot, shapes (N,).

        The previous command acts for T0, then (v, ω) for dt − T0.

        Returns:
            Contacts that began during the period, shape (N, 4) per robot and kind
            (columns as `CONTACT_KINDS`).
        """
        self.contacts[:] = 0
        v = np.asarray(v, dtype=float)
        omega = np.asarray(omega, dtype=float)
        robot_velocities, headings = self.command_velocities(v, omega)
        target_velocities = self.target_velocities()
        self.integrate(robot_velocities, target_velocities)
        self.record(headings, v, omega)
        return self.contacts.copy()

    def command_velocities(self, v: np.ndarray, omega: np.ndarray) -> tuple[tuple[list, list], list[float]]:
        """Each robot's body velocity in the delay phase and in the new-command phase, and
        its heading at the period's end.

        Within each phase the command is constant, so the robot follows one arc; its body is
        given the arc's chord velocity (length v·T·sinc(ωT/2), along the mid-phase heading),
        which lands exactly on the closed-form arc at the phase's end. The velocity is set once
        per phase, not per substep: chipmunk integrates positions before solving contacts, so a
        velocity re-imposed every substep would drive a robot into an obstacle by v·h each
        substep. (Scalar maths: with a handful of robots it beats numpy's per-call cost.)
        """
        p = self.params
        t0, tail = p.T0, p.dt - p.T0
        phase_v: tuple[list, list] = ([], [])
        headings = []
        for h, v0, w0, v1, w1 in zip(
            self.headings.tolist(), self.prev_v.tolist(), self.prev_omega.tolist(), v.tolist(), omega.tolist()
        ):
            h1 = h + w0 * t0
            for out, start, speed, turn, duration in ((phase_v[0], h, v0, w0, t0), (phase_v[1], h1, v1, w1, tail)):
                half = 0.5 * turn * duration
                chord = speed * math.sin(half) / half if half else speed  # v·sinc(ωT/2)
                out.append((chord * math.cos(start + half), chord * math.sin(start + half)))
            headings.append((h1 + w1 * tail + math.pi) % (2 * math.pi) - math.pi)
        return phase_v, headings

    def target_velocities(self) -> list[tuple[float, float]]:
        """The target's velocity in each substep of this period; advances `target_s`.

        On a leg the velocity is constant (vg along the leg); a period that reaches a corner
        or the route's end gets the chord velocity of each substep from the interpolated path.
        """
        p, route = self.params, self.route
        j = self._leg
        s1 = self.target_s + p.vg * p.dt
        if s1 < route.cumulative[j + 1]:
            self.target_s = s1
            t = s1 - route.cumulative[j]
            x, y = route.waypoints[j].tolist()
            ux, uy = self._leg_unit[j]
            self._target_end = (x + t * ux, y + t * uy)
            return [(p.vg * ux, p.vg * uy)] * self.substeps
        s = np.minimum(self.target_s + p.vg * self._substep_ends, route.length)
        tx = np.interp(s, route.cumulative, route.waypoints[:, 0])
        ty = np.interp(s, route.cumulative, route.waypoints[:, 1])
        self.target_s = float(s[-1])
        self._leg = route.segment(min(self.target_s, route.length - 1e-12))
        self._target_end = (float(tx[-1]), float(ty[-1]))
        return list(zip(
            ((tx[1:] - tx[:-1]) / self._substep_durations).tolist(),
            ((ty[1:] - ty[:-1]) / self._substep_durations).tolist(),
        ))

    def integrate(self, robot_velocities: tuple[list, list], target_velocities: list[tuple[float, float]]) -> None:
        """Step the space through both phases' substeps; pymunk resolves and counts contacts."""
        space, target = self.space_handle, self.target_handle
        k = 0
        for velocities, (h, count) in zip(robot_velocities, self.phases):
            for handle, vel in zip(self.robot_handles, velocities):
                _chipmunk.set_velocity(handle, vel)
            for _ in range(count):
                if target_velocities[k] != self._last_target_v:
                    self._last_target_v = target_velocities[k]
                    _chipmunk.set_velocity(target, target_velocities[k])
                _chipmunk.space_step(space, h)
                k += 1
        _chipmunk.set_position(target, self._target_end)  # pin exactly on the route

    def record(self, headings: list[float], v: np.ndarray, omega: np.ndarray) -> None:
        """t_n becomes t_{n−1}; read the new positions and keep the command just applied."""
        self.prev_positions, self.prev_target = self.positions, self.target
        self.positions = self._read_positions()
        self.target = self._read_target()
        self.headings = _frozen(headings)
        self.prev_v = _frozen(v)
        self.prev_omega = _frozen(omega)
