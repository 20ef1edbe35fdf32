"""The fast path into chipmunk, pymunk's C library: the only module that touches it.

`Body.velocity`'s setter costs ~1.5 µs through pymunk's typing mixin, and `Space.step` adds
~0.8 µs of bookkeeping for objects added or removed inside callbacks; the world never does
that, so after one checked `space.step(0)` it steps chipmunk directly with the same C calls.
This is what keeps an env step near 75 µs at N = 3 (see docs/performance.md).
"""

from __future__ import annotations

import pymunk
from pymunk._chipmunk import lib as _lib

set_velocity = _lib.cpBodySetVelocity
set_position = _lib.cpBodySetPosition
get_position = _lib.cpBodyGetPosition
space_step = _lib.cpSpaceStep


def body_handle(body: pymunk.Body):
    """The chipmunk pointer of a pymunk body."""
    return body._body


def space_handle(space: pymunk.Space):
    """The chipmunk pointer of a pymunk space; step it with `space_step` only after the space
    has been stepped once through pymunk (`space.step(0.0)`), which runs pymunk's checks."""
    return space._space


def positions(handles: list) -> list[tuple[float, float]]:
    """(x, y) of each body [m]."""
    return [(q.x, q.y) for q in map(get_position, handles)]
