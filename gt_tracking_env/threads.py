"""How many threads the compiled loops over worlds use (the batched engine's step and the
batched controllers' decisions): numba's, set per call, all cores by default. Worlds are
independent, so results do not depend on the count (tested)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numba

from .validation import check_int

#: Threads available to numba (NUMBA_NUM_THREADS; by default the machine's cores).
MAX_THREADS = numba.config.NUMBA_NUM_THREADS


def check_threads(n_threads: int | None) -> int:
    """`n_threads` as an int in 1..`MAX_THREADS`; None → `MAX_THREADS`."""
    if n_threads is None:
        return MAX_THREADS
    return check_int("n_threads", n_threads, 1, MAX_THREADS)


@contextmanager
def using_threads(n_threads: int) -> Iterator[None]:
    """numba's thread count set to `n_threads` inside the block (restored after)."""
    before = numba.get_num_threads()
    if before != n_threads:
        numba.set_num_threads(n_threads)
    try:
        yield
    finally:
        if before != n_threads:
            numba.set_num_threads(before)
