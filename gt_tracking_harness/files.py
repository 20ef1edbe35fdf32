"""The files of a result set: atomic writes, metrics.csv, per-policy traces (.npz)."""

from __future__ import annotations

import csv
import hashlib
import io
import os
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from baselines.files import atomic_write  # noqa: F401 - the result set's writes, re-exported
from gt_tracking_env.validation import first_line

from .metrics import CSV_COLUMNS, parse_row


def check_writable_folder(folder: Path) -> None:
    """Create `folder` if needed and prove it writable with an exclusively created probe
    (never through a link); OSError (or ValueError for a file in the way) otherwise."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--out {str(folder)!r} is a file, not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-test.")
    os.close(fd)
    os.unlink(probe)


def write_metrics_csv(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: r[k] for k in CSV_COLUMNS})
    atomic_write(path, buf.getvalue())


def read_metrics_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of an existing metrics.csv, typed as `run_episode` makes them (for `--resume`)."""
    rows = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = set(CSV_COLUMNS) - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path} lacks columns {sorted(missing)}; not a metrics.csv of this version")
        for r in reader:
            try:
                if None in r:  # DictReader keeps the cells beyond the header under None
                    raise ValueError(f"it has {len(r) - 1 + len(r[None])} cells for {len(reader.fieldnames)} columns")
                rows.append(parse_row(r))
            except ValueError as err:
                raise ValueError(f"{path}, line {reader.line_num}: {err}") from None
    return rows


def save_traces(path: Path, traces: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **traces)
    atomic_write(path, buf.getvalue())


def load_traces(path: Path) -> dict[str, np.ndarray]:
    """A trace file's arrays; ValueError (one line, naming the file) for one that is damaged
    or holds pickles."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as err:
        message = first_line(err)
        raise ValueError(f"{str(path)!r} is not a readable trace file: {message}") from None


def trace_file(out: Path, policy: str) -> Path:
    """The trace file of a policy: its name where that is a safe file name, else the name made
    safe plus a digest of it, so two policies never share a file."""
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in policy)
    if safe != policy:
        safe += "-" + hashlib.sha1(policy.encode()).hexdigest()[:8]
    return out / "traces" / f"{safe}.npz"
