"""The records of a training run folder that every training script shares (SB3's and RLlib's):
evaluations during training on the paper scenario, `evaluations.csv`, the learning curve's
references. No dependency on a training library."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gt_tracking_env import EnvConfig

from .episodes import CANONICAL, EpisodeSpec, run_batched, run_episode
from .files import atomic_write
from .metrics import TRAINING_METRICS, value

EVALUATIONS = "evaluations.csv"
CURVE = "learning_curve.png"
#: Files of a run that describe its training so far (kept on resume, cleared for a new run).
RUN_RECORDS = (EVALUATIONS, CURVE, "run.json")


def cpu_name() -> str:
    """The processor's model name (Linux's /proc/cpuinfo, else `platform.processor()`), which a
    run's records keep: a rerun gives the same weights bit for bit on the same kind of CPU only
    (the compiled engine and torch's kernels differ by processor)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def evaluate_policy(policy: Any, env: EnvConfig, seeds: Sequence[int] = (), init_noise: float = 0.05,
                    canonical: bool = True) -> dict[str, float]:
    """The evaluation script's training metrics of `policy` on `env`, averaged over the canonical
    (noise-free) episode if `canonical` and one jittered episode per seed: every trainer's
    evaluation during training. `policy` is a policy object (its episodes run one by one in
    single envs) or a name for `make_policy` (they run as the worlds of one batched env)."""
    name = policy if isinstance(policy, str) else policy.name
    specs = [EpisodeSpec(name, CANONICAL, 0, 0.0, env)] if canonical else []
    specs += [EpisodeSpec(name, f"seed-{k}", int(k), init_noise, env) for k in seeds]
    if isinstance(policy, str):
        return mean_metrics([r.metrics for r in run_batched(specs)])
    return mean_metrics([run_episode(spec, policy=policy).metrics for spec in specs])


def mean_metrics(rows: Sequence[dict[str, Any]], keys: Sequence[str] = TRAINING_METRICS) -> dict[str, float]:
    """Each metric of `keys` (derived ones included) averaged over episode rows."""
    return {key: float(np.mean([float(value(r, key)) for r in rows])) for key in keys}


def read_evaluations(path: Path) -> list[dict[str, float]]:
    if not Path(path).is_file():
        return []
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def write_evaluations(path: Path, rows: Sequence[dict[str, float]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, buf.getvalue())


def references_from_summary(path: Path, policies: Sequence[str] = ("nash", "switching", "straight")) -> dict[str, dict[str, float]]:
    """Baseline means from an evaluation's summary.json, for the learning curve's reference
    lines; empty if the file does not exist."""
    path = Path(path)
    if not path.is_file():
        return {}
    summary = json.loads(path.read_text())["policies"]
    return {name: {k: v["mean"] for k, v in summary[name].items()} for name in policies if name in summary}


def tensorboard_available() -> bool:
    """Whether tensorboard is installed; if not, says once on stderr that no TensorBoard logs
    are written (every trainer's `--tensorboard` falls back to this)."""
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        import sys

        print("tensorboard is not installed: no TensorBoard logs", file=sys.stderr)
        return False
    return True


class TensorBoardScalars:
    """A run's evaluation rows as TensorBoard scalars under `out/tensorboard` (tag `eval/<key>`,
    step = the row's timesteps), beside evaluations.csv; does nothing when not `enabled` or
    when tensorboard is not installed (said once on stderr), as `train_ppo.py`'s SB3 logs."""

    def __init__(self, out: Path, enabled: bool) -> None:
        self.writer = None
        if enabled and tensorboard_available():
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(Path(out) / "tensorboard"))

    def add(self, row: dict[str, float]) -> None:
        if self.writer is None:
            return
        step = int(row["timesteps"])
        for key, v in row.items():
            if key != "timesteps" and isinstance(v, (int, float)) and np.isfinite(v):
                self.writer.add_scalar(f"eval/{key}", float(v), step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
