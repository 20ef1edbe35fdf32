"""The fast path into chipmunk, pymunk's C library: the only module that touches it.

`Body.velocity`'s setter costs ~1.5 µs through pymunk's typing mixin, and `Space.step` adds
~0.8 µs of bookkeeping for objects added or removed inside callbacks; the world never does
that, so after one checked `space.step(0)` it steps chipmunk directly with the same C calls.
`World` (the readable physics) steps through these; the engine calls the same functions
from compiled code (below).
"""

from __future__ import annotations

import pymunk
from pymunk._chipmunk import ffi as _ffi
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


def _cached_arbiters(space: pymunk.Space) -> list:
    found: list = []
    _lib.cpSpaceEachCachedArbiter(space._space, _lib.ext_cpArbiterIteratorFunc, _ffi.new_handle(found))
    return found


def cached_contacts(space: pymunk.Space) -> int:
    """How many contacts chipmunk caches in `space` (touching now, or within its collision
    persistence, three steps, of parting)."""
    return len(_cached_arbiters(space))


CONTACT_FIELDS = ("nMass", "tMass", "bounce", "jnAcc", "jtAcc", "jBias", "bias", "hash")


def timestamp(space: pymunk.Space) -> int:
    """The space's clock: substeps taken (chipmunk's unsigned `cpTimestamp`)."""
    return _lib.cpSpaceGetTimestamp(space._space)


#: cpTimestamp is unsigned: chipmunk reads a contact's age as `space->stamp - arb->stamp`, modulo this.
TIMESTAMP_MODULUS = 1 << (8 * _ffi.sizeof("cpTimestamp"))


def time_step(space: pymunk.Space) -> float:
    """The space's last step length: chipmunk scales the cached impulses it warm-starts with by
    the ratio of the next step's to it."""
    return _lib.cpSpaceGetCurrentTimeStep(space._space)


def set_time_step(space: pymunk.Space, dt: float) -> None:
    _lib.cpSpaceSetCurrentTimeStep(space._space, dt)


def contact_cache(space: pymunk.Space, shapes: list[pymunk.Shape]) -> tuple:
    """Chipmunk's cached contacts (arbiters) of `space` as plain values, the shapes named by
    their place in `shapes`: what warm-starts its solver and decides whether a touch is a new
    contact, for `add_contact_cache` into another space holding the same shapes in the same
    order (pymunk's own pickling of a space carries the same fields)."""
    place = {address(shape._shape): k for k, shape in enumerate(shapes)}
    now = _lib.cpSpaceGetTimestamp(space._space)
    records = []
    for arb in _cached_arbiters(space):
        contacts = tuple(
            ((c.r1.x, c.r1.y), (c.r2.x, c.r2.y), *(getattr(c, f) for f in CONTACT_FIELDS))
            for c in (arb.contacts[i] for i in range(arb.count)))
        records.append((place[address(arb.a)], place[address(arb.b)], arb.e, arb.u,
                        (arb.surface_vr.x, arb.surface_vr.y), (arb.n.x, arb.n.y), contacts, arb.swapped,
                        (now - arb.stamp) % TIMESTAMP_MODULUS, arb.state, arb.processCollision))
    return tuple(records)


def add_contact_cache(space: pymunk.Space, shapes: list[pymunk.Shape], records: tuple) -> None:
    """Put `contact_cache`'s records into `space`, whose cache must be empty, its shapes
    `shapes` in the same order as the space the records came from."""
    now = _lib.cpSpaceGetTimestamp(space._space)
    for a, b, e, u, surface_vr, normal, contacts, swapped, ticks, state, process in records:
        arb = _lib.cpArbiterNew(shapes[a]._shape, shapes[b]._shape)
        arb.e, arb.u, arb.surface_vr, arb.n = e, u, surface_vr, normal
        arb.count = len(contacts)
        arb.contacts = _lib.cpContactArrAlloc(len(contacts))  # chipmunk's memory, as pymunk's unpickling does
        for i, (r1, r2, *values) in enumerate(contacts):
            c = arb.contacts[i]
            c.r1, c.r2 = r1, r2
            for f, value in zip(CONTACT_FIELDS, values):
                setattr(c, f, value)
        # a contact older than this space's clock (a fresh space) wraps, as chipmunk's own clock would
        stamp = (now - ticks) % TIMESTAMP_MODULUS
        arb.swapped, arb.stamp, arb.state, arb.processCollision = swapped, stamp, state, process
        _lib.cpSpaceAddCachedArbiter(space._space, arb)


def positions(handles: list) -> list[tuple[float, float]]:
    """(x, y) of each body [m]."""
    return [(q.x, q.y) for q in map(get_position, handles)]


# --- calls from compiled code (the batched engine) -----------------------------------------
#
# The batched engine steps thousands of spaces per call; through Python every call would cost
# about a microsecond of overhead. Numba calls chipmunk's functions by address instead (the
# intrinsics below emit a plain C call), and reads a body's position straight from its
# struct. cpVect {double x, y} passed by value travels in two SSE registers on x86-64 and
# AArch64, exactly as two doubles do, so `cpBodySetVelocity(body, v)` is called as
# f(body, x, y). `BODY_POSITION_OFFSET` is found and checked against chipmunk's own getter at
# import, so a pymunk with another struct layout fails loudly here, not silently later.

import ctypes  # noqa: E402

import numpy as np  # noqa: E402
from llvmlite import ir  # noqa: E402
from numba import types  # noqa: E402
from numba.extending import intrinsic  # noqa: E402


def address(cdata) -> int:
    """The address of a chipmunk object (a body's or space's handle) or function, as an int."""
    return int(_ffi.cast("uintptr_t", cdata))


def function_address(name: str) -> int:
    """The address of one of chipmunk's C functions, e.g. "cpSpaceStep"."""
    return address(_ffi.addressof(_lib, name))


_VOID_PTR = ir.IntType(8).as_pointer()


@intrinsic
def call_space_step(typingctx, function, space, dt):  # pragma: no cover - compiled
    """cpSpaceStep(space, dt), `function` being its address."""
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.VoidType(), [_VOID_PTR, ir.DoubleType()])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [builder.inttoptr(args[1], _VOID_PTR), args[2]])
        return context.get_dummy_value()
    return types.void(types.uintp, types.uintp, types.float64), codegen


@intrinsic
def call_set_vector(typingctx, function, body, x, y):  # pragma: no cover - compiled
    """cpBodySetVelocity / cpBodySetPosition(body, (x, y)), `function` being its address."""
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.VoidType(), [_VOID_PTR, ir.DoubleType(), ir.DoubleType()])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()),
                     [builder.inttoptr(args[1], _VOID_PTR), args[2], args[3]])
        return context.get_dummy_value()
    return types.void(types.uintp, types.uintp, types.float64, types.float64), codegen


@intrinsic
def write_double(typingctx, at, value):  # pragma: no cover - compiled
    """Store the double `value` at address `at`."""
    def codegen(context, builder, signature, args):
        builder.store(args[1], builder.inttoptr(args[0], ir.DoubleType().as_pointer()))
        return context.get_dummy_value()
    return types.void(types.uintp, types.float64), codegen


@intrinsic
def read_double(typingctx, at):  # pragma: no cover - compiled
    """The double stored at address `at`."""
    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.DoubleType().as_pointer()))
    return types.float64(types.uintp), codegen


# The same four operations from Python, for the kernels run interpreted (`first_use`).

_SPACE_STEP = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_double)
_SET_VECTOR = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_double, ctypes.c_double)


def _python_space_step(function: int, space: int, dt: float) -> None:
    _SPACE_STEP(int(function))(int(space), float(dt))


def _python_set_vector(function: int, body: int, x: float, y: float) -> None:
    _SET_VECTOR(int(function))(int(body), float(x), float(y))


def _python_write_double(at: int, value: float) -> None:
    ctypes.c_double.from_address(int(at)).value = float(value)


def _python_read_double(at: int) -> float:
    return ctypes.c_double.from_address(int(at)).value


#: Each intrinsic's Python form.
PYTHON_FORMS = {call_space_step: _python_space_step, call_set_vector: _python_set_vector,
                write_double: _python_write_double, read_double: _python_read_double}


def _position_offset() -> int:
    """Byte offset of cpBody.p, found by writing a position through chipmunk and finding it."""
    body = pymunk.Body(1.0, 1.0)
    probe = (1.2345678901234567, -7.654321098765432)
    set_position(body._body, probe)
    raw = np.frombuffer(ctypes.string_at(address(body._body), 256), dtype=np.float64)
    # p comes first; the body's transform (further on) holds the position too
    hits = [8 * k for k in range(len(raw) - 1) if raw[k] == probe[0] and raw[k + 1] == probe[1]]
    if not hits:  # pragma: no cover - another chipmunk layout
        raise RuntimeError(f"pymunk {pymunk.version}: cpBody's position not found in its struct; the batched "
                           f"engine reads it directly and needs the layout of pymunk 7")
    return hits[0]


#: Byte offset of the position (x, y) in chipmunk's cpBody struct.
BODY_POSITION_OFFSET = _position_offset()


def _bias_offset() -> int:
    """Byte offset of cpBody.v_bias, the velocity the solver's position correction leaves for
    the next step (a state pymunk does not expose): chipmunk 7's layout has, after p, the
    velocity, force, angle, angular velocity, torque, the transform (whose translation repeats
    p) and the user data; each is checked here, so another layout fails loudly."""
    body = pymunk.Body(1.0, 1.0)
    set_position(body._body, (1.5, -2.5))
    set_velocity(body._body, (0.25, 0.75))
    raw = ctypes.string_at(address(body._body) + BODY_POSITION_OFFSET, 128)
    doubles = np.frombuffer(raw, dtype=np.float64)
    user = np.frombuffer(raw[120:128], dtype=np.uint64)[0]
    if (tuple(doubles[2:4]) != (0.25, 0.75) or tuple(doubles[13:15]) != (1.5, -2.5)
            or user != address(_ffi.cast("uintptr_t", _lib.cpBodyGetUserData(body._body)))):  # pragma: no cover
        raise RuntimeError(f"pymunk {pymunk.version}: cpBody's layout is not chipmunk 7's; world snapshots read "
                           f"the bodies' bias velocities directly and need it")
    return BODY_POSITION_OFFSET + 128


#: Byte offset of the bias velocity (x, y) in chipmunk's cpBody struct.
BODY_BIAS_OFFSET = _bias_offset()
