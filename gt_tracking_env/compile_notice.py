"""A one-line notice on stderr when the compiled kernels are about to be compiled (first use on
a machine, or after an upgrade), so that a first run that takes seconds says why.

numba compiles each kernel on its first call and keeps the machine code in its cache
(`__pycache__` beside the sources, or NUMBA_CACHE_DIR); later processes load it in
milliseconds. Whether a kernel is cached is read from its cache index: present and written by
this numba for this source file."""

from __future__ import annotations

import os
import sys
from typing import Any

_CHECKED: set[str] = set()  # checked once per process: the check reads files, `act` runs every step


def is_cached(kernel: Any) -> bool:
    """Whether numba's cache holds an index for `kernel` (a `cache=True` dispatcher) that is
    at least as new as its source file; True when that cannot be told."""
    try:
        cache_file = kernel._cache._cache_file
        index = cache_file._index_path
        source = kernel.py_func.__code__.co_filename
        return os.path.exists(index) and os.path.getmtime(index) >= os.path.getmtime(source)
    except (AttributeError, OSError):  # another numba layout, or no cache: say nothing
        return True


def notice_compiling(what: str, *kernels: Any, seconds: str) -> None:
    """Print once per process, to stderr, that `what` is being compiled (about `seconds`) when
    any of `kernels` is not cached yet."""
    if what in _CHECKED:
        return
    _CHECKED.add(what)
    if all(is_cached(k) for k in kernels):
        return
    print(f"gt_tracking_env: compiling {what} for this machine (first use, about {seconds}; cached afterwards)",
          file=sys.stderr, flush=True)
