"""Where numba keeps the compiled kernels: beside the sources (`__pycache__`) or in the user's
cache folder, as numba chooses — unless neither can be written (a read-only install and an
unwritable HOME), where numba would refuse to import the kernels ("cannot cache function ...:
no locator available"). Then a folder in the system's temporary directory is used instead."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

#: The packages whose kernels are cached (`cache=True`).
PACKAGES = (Path(__file__).resolve().parent, Path(__file__).resolve().parent.parent / "baselines")


def _writable(folder: Path) -> bool:
    target = folder / "__pycache__"
    return os.access(target if target.exists() else folder, os.W_OK)


def _user_cache_writable() -> bool:
    from numba.misc.appdirs import AppDirs

    folder = Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return os.access(folder, os.W_OK)


def ensure_cache_dir() -> str | None:
    """Point numba at a writable cache folder when the default ones are not; returns the folder
    chosen, or None when numba's own choice stands (NUMBA_CACHE_DIR set, or writable)."""
    from numba.core import config

    if config.CACHE_DIR or all(_writable(p) for p in PACKAGES if p.exists()) or _user_cache_writable():
        return None
    folder = Path(tempfile.gettempdir()) / f"gt_tracking_env-numba-{os.getuid() if hasattr(os, 'getuid') else 0}"
    folder.mkdir(parents=True, exist_ok=True)
    config.CACHE_DIR = str(folder)
    return config.CACHE_DIR
