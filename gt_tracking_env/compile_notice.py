"""A one-line notice on stderr when the compiled kernels are about to be compiled (first use on
a machine, or after an upgrade), so that a first run that takes seconds says why.

numba compiles each kernel on its first call and keeps the machine code in its cache
(`__pycache__` beside the sources, or NUMBA_CACHE_DIR); later processes load it in
milliseconds. Whether a kernel is cached is read from its cache index: present and written by
this numba for this source file."""

from __future__ import annotations

import sys
from typing import Any

from .first_use import interpreted

_CHECKED: set[str] = set()  # checked once per process: the check reads files, `act` runs every step


def is_cached(kernel: Any) -> bool:
    """Whether numba's cache holds compiled code for `kernel` (a `cache=True` dispatcher) that
    numba would load: its index, read by numba's own check (written by this numba for this
    source — numba stamps it with the source's contents, so a checkout that only renewed the
    file's time keeps it). True when that cannot be told."""
    try:
        return bool(kernel._cache._cache_file._load_index())
    except (AttributeError, OSError, EOFError, ValueError):  # another numba layout, an unreadable index: say nothing
        return True


def notice_compiling(what: str, *kernels: Any, seconds: str) -> None:
    """Print once per process, to stderr, that `what` is being compiled (about `seconds`) when
    any of `kernels` is not cached yet; nothing while the kernels run as Python (`first_use`:
    a helper compiles them, which it said)."""
    if what in _CHECKED or interpreted():
        return
    _CHECKED.add(what)
    if all(is_cached(k) for k in kernels):
        return
    print(f"gt_tracking_env: compiling {what} for this machine (first use, about {seconds}; cached afterwards)",
          file=sys.stderr, flush=True)
