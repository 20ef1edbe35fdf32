"""Atomic file writes, for the files a policy or a run leaves (actor files here; the harness's
result sets and run folders use the same)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write to a new temporary file in the same folder, then rename it over `path`.

    Nothing is written through a link: the temporary file is created exclusively, and the
    rename replaces a symlink at `path` rather than its target. The file gets the mode a
    plain `open` would (0666 less the umask), not mkstemp's 0600."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
