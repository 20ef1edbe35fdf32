"""Rigid-body physics of the robots, the target and the obstacles (pymunk 7).

Robots are dynamic discs driven as unicycles: within each substep the body's velocity is set
to the chord of the exact unicycle arc, so that in free space the trajectory matches the
closed form, while pymunk resolves contacts. The command delay T0 of the paper is applied
here: the previous command acts for T0, the new one for dt − T0. The target is a kinematic
disc moving at `vg` along its polyline; obstacles and arena walls are static.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
from pymunk._chipmunk import lib as _chipmunk

# Body.velocity's setter costs ~1.5 µs through pymunk's typing mixin; this is the same C call.
_set_velocity = _chipmunk.cpBodySetVelocity

from .params import Params
from .scenarios import Scenario

#: Contact kinds counted per robot, in column order.
CONTACT_KINDS = ("robot", "target", "obstacle", "wall")
_ROBOT, _TARGET, _OBSTACLE, _WALL = 1, 2, 3, 4
#: Robot mass [kg]; any positive value works, pushes between robots depend on the ratio only.
ROBOT_MASS = 1.0
WALL_RADIUS = 0.01


class Route:
    """Arc-length parametrisation of the target's polyline route."""

    def __init__(self, waypoints: np.ndarray) -> None:
        self.waypoints = np.asarray(waypoints, dtype=float)
        self.segment_lengths = np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)
        if np.any(self.segment_lengths <= 0):
            raise ValueError("route waypoints must be distinct consecutive points")
        self.cumulative = np.concatenate([[0.0], np.cumsum(self.segment_lengths)])
        self.length = float(self.cumulative[-1])
        d = np.diff(self.waypoints, axis=0)
        self.headings = np.arctan2(d[:, 1], d[:, 0])

    def _segment(self, s: float) -> int:
        j = int(np.searchsorted(self.cumulative, s, side="right")) - 1
        return min(max(j, 0), len(self.segment_lengths) - 1)

    def point(self, s: float) -> np.ndarray:
        """Position at arc length s (clamped to the route), shape (2,) [m]."""
        s = min(max(s, 0.0), self.length)
        j = self._segment(s)
        t = (s - self.cumulative[j]) / self.segment_lengths[j]
        return self.waypoints[j] + t * (self.waypoints[j + 1] - self.waypoints[j])

    def heading(self, s: float) -> float:
        """Direction of the leg the target is on at arc length s [rad]."""
        return float(self.headings[self._segment(min(s, self.length - 1e-12))])


class World:
    """The physical world of one episode: pymunk space plus the robots' unicycle state.

    Args:
        scenario: route, obstacles and arena.
        params: Table 1 parameters (Dr, vg, dt, T0, obstacle radius).
        positions: initial robot positions, shape (N, 2) [m].
        headings: initial robot headings, shape (N,) [rad].
        substeps: physics substeps per control period (>= 2 when T0 > 0).
    """

    def __init__(
        self,
        scenario: Scenario,
        params: Params,
        positions: np.ndarray,
        headings: np.ndarray,
        substeps: int = 10,
    ) -> None:
        self.params = params
        self.route = Route(scenario.route)
        self.obstacles = np.array(scenario.obstacles, dtype=float).reshape(-1, 2)
        self.obstacles.flags.writeable = False
        self.n_robots = len(positions)
        self.substeps = substeps
        k1 = round(substeps * params.T0 / params.dt) if params.T0 > 0 else 0
        if params.T0 > 0:
            k1 = min(max(k1, 1), substeps - 1)
        #: (duration, count) of the substeps in the delay phase and the new-command phase.
        self.phases = (
            (params.T0 / k1 if k1 else 0.0, k1),
            ((params.dt - params.T0) / (substeps - k1), substeps - k1),
        )

        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.collision_slop = 1e-4  # metres: pymunk's default (0.1) is meant for pixels
        space.iterations = 20
        # Overlap left after 1 s (default 0.0018): stronger, so that the v·h a pushing robot
        # gains at each phase start is worked off within the phase (penetration << 1 mm).
        space.collision_bias = 1e-12
        self.space = space

        self.bodies: list[pymunk.Body] = []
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
            shape_robot[shape] = i
        self.target_body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.target_body.position = tuple(self.route.point(0.0))
        target_shape = pymunk.Circle(self.target_body, params.Dr)
        target_shape.collision_type = _TARGET
        space.add(self.target_body, target_shape)
        for o in self.obstacles:
            shape = pymunk.Circle(space.static_body, params.obstacle_radius, offset=tuple(o))
            shape.collision_type = _OBSTACLE
            shape.friction = 0.0
            space.add(shape)
        x0, y0, x1, y1 = scenario.arena
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        for a, b in zip(corners, corners[1:] + corners[:1]):
            wall = pymunk.Segment(space.static_body, a, b, WALL_RADIUS)
            wall.collision_type = _WALL
            wall.friction = 0.0
            space.add(wall)

        self.contacts = np.zeros((self.n_robots, len(CONTACT_KINDS)), dtype=np.int64)

        def count(column: int):
            def begin(arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: object) -> None:
                for shape in arbiter.shapes:
                    robot = shape_robot.get(shape)
                    if robot is not None:
                        self.contacts[robot, column] += 1

            return begin

        for column, other in enumerate((_ROBOT, _TARGET, _OBSTACLE, _WALL)):
            space.on_collision(_ROBOT, other, begin=count(column))

        durations = [self.phases[0][0]] * self.phases[0][1] + [self.phases[1][0]] * self.phases[1][1]
        self._substep_durations = np.array(durations)
        self._substep_ends = np.concatenate([[0.0], np.cumsum(durations)])
        self._body_handles = [b._body for b in self.bodies]
        self._half_phase = np.array([[0.5 * params.T0], [0.5 * (params.dt - params.T0)]])

        self.headings = np.array(headings, dtype=float)
        self.prev_v = np.zeros(self.n_robots)
        self.prev_omega = np.zeros(self.n_robots)
        self.target_s = 0.0

    # --- reading ------------------------------------------------------------------------

    def positions(self) -> np.ndarray:
        """Robot positions, shape (N, 2) [m]."""
        return np.array([tuple(b.position) for b in self.bodies])

    def target(self) -> np.ndarray:
        """Target position, shape (2,) [m]."""
        return np.array(self.target_body.position)

    def target_heading(self) -> float:
        return self.route.heading(self.target_s)

    @property
    def target_finished(self) -> bool:
        return self.target_s >= self.route.length - 1e-12

    # --- stepping -----------------------------------------------------------------------

    def step(self, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Advance one control period with the new command (v, ω) per robot.

        The previous command acts for T0, then (v, ω) for dt − T0.

        Returns:
            Contacts that began during the period, shape (N, 4) per robot and kind
            (columns as `CONTACT_KINDS`).
        """
        self.contacts[:] = 0
        v = np.asarray(v, dtype=float)
        omega = np.asarray(omega, dtype=float)
        p = self.params
        # Within each phase the command is constant, so the robot follows one arc; its body is
        # given the arc's chord velocity (length v·T·sinc(ωT/2), along the mid-phase heading),
        # which lands exactly on the closed-form arc at the phase's end. Pymunk resolves the
        # contacts substep by substep. The velocity is set once per phase, not per substep:
        # chipmunk integrates positions before solving contacts, so a velocity re-imposed every
        # substep would drive a robot into an obstacle by v·h each substep.
        theta1 = self.headings + self.prev_omega * p.T0
        speed = np.stack([self.prev_v, v])  # (2, N): delay phase, new-command phase
        turn = np.stack([self.prev_omega, omega])
        half = turn * self._half_phase  # ω·T/2 per phase
        chord = speed * np.sinc(half / np.pi)
        mid = np.stack([self.headings, theta1]) + half
        phase_v = [list(zip(a, b)) for a, b in zip((chord * np.cos(mid)).tolist(), (chord * np.sin(mid)).tolist())]

        s = np.minimum(self.target_s + p.vg * self._substep_ends, self.route.length)
        tx = np.interp(s, self.route.cumulative, self.route.waypoints[:, 0])
        ty = np.interp(s, self.route.cumulative, self.route.waypoints[:, 1])
        target_v = list(zip(
            ((tx[1:] - tx[:-1]) / self._substep_durations).tolist(),
            ((ty[1:] - ty[:-1]) / self._substep_durations).tolist(),
        ))

        handles = self._body_handles
        target = self.target_body._body
        step = self.space.step
        k = 0
        last_target_v = None
        for velocities, (h, count) in zip(phase_v, self.phases):
            for handle, vel in zip(handles, velocities):
                _set_velocity(handle, vel)
            for _ in range(count):
                if target_v[k] != last_target_v:
                    last_target_v = target_v[k]
                    _set_velocity(target, last_target_v)
                step(h)
                k += 1
        self.target_s = float(s[-1])
        self.target_body.position = (float(tx[-1]), float(ty[-1]))  # pin exactly on the route
        self.headings = np.mod(theta1 + omega * (p.dt - p.T0) + np.pi, 2 * np.pi) - np.pi
        self.prev_v = v.copy()
        self.prev_omega = omega.copy()
        return self.contacts.copy()
