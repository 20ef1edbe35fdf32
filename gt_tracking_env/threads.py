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
    """`n_threads` as an int in 1..`MAX_THREADS`; None → numba's count for this process (every
    core, unless the process set fewer with `numba.set_num_threads`, as the evaluation's
    worker processes do: they share the cores)."""
    if n_threads is None:
        return numba.get_num_threads()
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


def set_torch_threads(n_threads: int) -> None:
    """torch's threads for this process (needs torch), set once numba's thread pool has
    started: the pool's start sets OpenMP's thread count (torch and numba share one libgomp),
    which undid a count set before it — torch set to 1 thread then ran on every core, its idle
    OpenMP threads spinning after each op (an actor's demo batch took 1.6 cores, 2026-12-22)."""
    import torch

    numba.get_num_threads()  # starts numba's pool now if it has not started
    torch.set_num_threads(check_int("n_threads", n_threads, 1))
