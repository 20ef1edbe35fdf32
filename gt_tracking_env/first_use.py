"""The first use on a machine, before numba's cache holds the kernels: they run as Python
(their own source, interpreted) while a helper process compiles them into the cache; when it
is done the process goes on with the compiled kernels, which it then loads in about a second.

numba compiles the engine's and the controllers' kernels on their first call: 14-23 s on this
project's 2-core test machine with an empty cache, type inference most of it. Interpreted, the
same kernels are 5-10x slower than compiled on a single env (0.5 → 2-3 ms a step with a
switching decision at N = 3) but start at once, so a first reset, step and decision take well
under a second. The interpreted kernels give the compiled ones' bits (tested over whole
episodes of every controller, in free space and in contact): their Python differs from
numba's only where this module swaps it — chipmunk's calls by address go through ctypes, and
`math.hypot` is the C library's `hypot`, which numba calls (CPython's own differs in the last
bit). So an episode begun interpreted and finished compiled is the same episode.

Kernel modules register here (`register`, at their import): in interpreted mode each of their
numba dispatchers is replaced, in the module, by its Python function, and put back at the
switch. Python code calls kernels as `module.kernel(...)`, never by a name imported into
another module, so the swap reaches every call (a test checks this). Nothing is compiled in
this process while interpreted; a batch larger than `MAX_INTERPRETED_WORLDS` waits for the
helper instead (interpreted, a large batch would step slower than compiling it).

`GT_TRACKING_ENV_FIRST_USE=compile` turns this off (the process compiles on first use, as numba
does); the helper is started with it.
"""

from __future__ import annotations

import importlib
import math
import os
import subprocess
import sys
import tempfile
import types
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

#: The environment variable that chooses what a first use does: "interpret" (the default) or "compile".
MODE_VARIABLE = "GT_TRACKING_ENV_FIRST_USE"
MODES = ("interpret", "compile")
#: The largest batch stepped interpreted while the helper compiles; a larger one waits for it.
MAX_INTERPRETED_WORLDS = 16

#: The folder holding this package (and `baselines`): on the helper's path; one lock per cache.
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: Registered kernel modules and the workloads the helper runs to compile them ("module:function").
_MODULES: list[str] = []
_WORKLOADS: list[str] = []
#: The Python forms of numba objects that have no Python behaviour (chipmunk's intrinsics), by id.
_PYTHON_FORMS: dict[int, Any] = {}


class _State:
    interpreted = False
    helper: subprocess.Popen | None = None
    log: Any = None
    swapped: dict[str, dict[str, Any]] = {}  # module → name → the compiled object put back at the switch


_state = _State()

#: `math` as the kernels see it interpreted: numba's `math.hypot` is the C library's.
_MATH = types.SimpleNamespace(**{k: getattr(math, k) for k in dir(math) if not k.startswith("_")})
_MATH.hypot = np.hypot


def mode() -> str:
    """What a first use does here: MODE_VARIABLE's value, checked."""
    value = os.environ.get(MODE_VARIABLE, "interpret")
    if value not in MODES:
        raise ValueError(f"{MODE_VARIABLE}={value!r}; expected one of {MODES}")
    return value


def register(module: str, workload: str, python_forms: dict[Any, Any] | None = None) -> None:
    """`module` (a kernel module's name) takes part: interpreted when the process is, and
    `workload` ("module:function", run by the helper) compiles its kernels. `python_forms` maps
    objects that cannot run as Python (intrinsics) to functions that do the same."""
    for obj, form in (python_forms or {}).items():
        _PYTHON_FORMS[id(obj)] = form
    if workload not in _WORKLOADS:
        _WORKLOADS.append(workload)
    if module not in _MODULES:
        _MODULES.append(module)
        if _state.interpreted:  # registered after the helper started: compiled in this process later
            _swap_in(module)


def interpreted() -> bool:
    """Whether the kernels run as Python now (a helper is compiling them)."""
    return _state.interpreted


def _dispatcher(value: Any) -> bool:
    return hasattr(value, "py_func") and hasattr(value, "compile")


def _swap_in(name: str) -> None:
    module = sys.modules[name]
    kept = _state.swapped.setdefault(name, {})
    for key, value in list(vars(module).items()):
        if _dispatcher(value):
            kept[key], module.__dict__[key] = value, value.py_func
        elif id(value) in _PYTHON_FORMS:
            kept[key], module.__dict__[key] = value, _PYTHON_FORMS[id(value)]
        elif value is math:
            kept[key], module.__dict__[key] = value, _MATH


def _swap_out() -> None:
    for name, kept in _state.swapped.items():
        vars(sys.modules[name]).update(kept)
    _state.swapped = {}
    _state.interpreted = False


def start(n_worlds: int) -> bool:
    """Called when an engine of `n_worlds` worlds is built and its kernels are not cached:
    starts the helper and runs the kernels as Python until it is done (True), unless the mode is
    "compile", the batch is larger than MAX_INTERPRETED_WORLDS or the helper cannot start — then
    the process compiles them itself, after waiting for a helper already running (False)."""
    if _state.interpreted:
        if n_worlds <= MAX_INTERPRETED_WORLDS or _state.helper is None:  # or inside `interpreting()`
            return True
        wait()
        return False
    if mode() == "compile" or n_worlds > MAX_INTERPRETED_WORLDS or _state.helper is not None:
        return False
    from numba.core import config

    # the helper imports this very package and fills the cache this process reads
    env = dict(os.environ, **{MODE_VARIABLE: "compile"},
               PYTHONPATH=os.pathsep.join(p for p in (_ROOT, os.environ.get("PYTHONPATH")) if p))
    if config.CACHE_DIR:
        env["NUMBA_CACHE_DIR"] = config.CACHE_DIR
    _state.log = tempfile.TemporaryFile()
    try:
        _state.helper = subprocess.Popen([sys.executable, "-c", _HELPER, *_WORKLOADS], env=env,
                                         stdout=_state.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    except OSError as exc:  # no interpreter to start: compile here
        print(f"gt_tracking_env: could not start the compiling helper ({exc}); compiling here", file=sys.stderr)
        return False
    for name in _MODULES:
        _swap_in(name)
    _state.interpreted = True
    print("gt_tracking_env: compiling the kernels for this machine in a helper process (first use, about 20-40 s; "
          "cached afterwards), running them as Python meanwhile", file=sys.stderr, flush=True)
    return True


@contextmanager
def interpreting() -> Iterator[None]:
    """The kernels run as Python inside the block, as they do on a first use while the helper
    compiles (without a helper: for tests and debugging, the swap and nothing else)."""
    if _state.interpreted:
        raise RuntimeError("the kernels already run as Python (a first use's helper is compiling them)")
    for name in _MODULES:
        _swap_in(name)
    _state.interpreted = True
    try:
        yield
    finally:
        _swap_out()


def refresh() -> None:
    """Switch to the compiled kernels if the helper is done (a no-op otherwise): called at each
    engine step and reset, between calls into the kernels."""
    if _state.interpreted and _state.helper is not None and _state.helper.poll() is not None:
        _finish()


def wait() -> None:
    """Wait for the helper, then switch to the compiled kernels."""
    if _state.interpreted and _state.helper is not None:
        print("gt_tracking_env: waiting for the kernels being compiled (a large batch runs them compiled)",
              file=sys.stderr, flush=True)
        _state.helper.wait()
        _finish()


def _finish() -> None:
    code = _state.helper.returncode
    _swap_out()
    if code != 0:  # the process compiles what it needs itself, as it would have
        _state.log.seek(0)
        lines = _state.log.read().decode(errors="replace").strip().splitlines() or [""]
        print(f"gt_tracking_env: the compiling helper failed (exit {code}: {lines[-1]}); compiling here",
              file=sys.stderr, flush=True)
    _state.log.close()


def _lock_path() -> str:
    """One lock per cache: the helpers of processes started together (a vector env's workers)
    compile one after another, the later ones then loading what the first compiled."""
    import hashlib

    from numba.core import config

    where = config.CACHE_DIR or _ROOT
    return os.path.join(tempfile.gettempdir(), f"gt_tracking_env-first-use-{hashlib.sha1(where.encode()).hexdigest()[:12]}.lock")


def run_workloads(workloads: list[str]) -> None:
    """Run each "module:function" of `workloads` (what the helper does), one helper at a time."""
    try:
        import fcntl
    except ImportError:  # not POSIX: helpers may compile side by side
        fcntl = None
    with open(_lock_path(), "a") as lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)
        for workload in workloads:
            module, _, function = workload.partition(":")
            getattr(importlib.import_module(module), function)()


_HELPER = f"import sys; from {__name__} import run_workloads; run_workloads(sys.argv[1:])"
