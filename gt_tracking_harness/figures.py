"""Matplotlib figures of an evaluation: the paper's Figs. 3-6 and a communication chart."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gt_tracking_env.palette import PALETTE_HEX  # noqa: E402

from .files import atomic_write  # noqa: E402
from .summaries import PAPER_COMM_SHARE  # noqa: E402

COLOURS = PALETTE_HEX  # the rendered frames' robot colours
SNAPSHOTS = 6  # formation snapshots per trajectory plot


def save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as PNG (atomically, its folder made if needed) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write(path, buf.getvalue())
    return path


def trajectories(traces: dict[str, dict[str, np.ndarray]], path: Path, obstacle_radius: float = 0.1) -> Path:
    """Robot and target paths per policy with obstacles, route and formation snapshots
    (the paper's Figs. 3-4)."""
    names = list(traces)
    cols = min(3, len(names))
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.4 * rows), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        t = traces[name]
        pos, target = t["positions"], t["target"]
        ax.plot(*t["route"].T, color="0.8", lw=4, zorder=0, label="route")
        ax.plot(*target.T, color="tab:red", lw=1, label="target")
        for o in t["obstacles"]:
            ax.add_patch(plt.Circle(o, obstacle_radius, color="0.3"))
        for i in range(pos.shape[1]):
            ax.plot(pos[:, i, 0], pos[:, i, 1], color=COLOURS[i % len(COLOURS)], lw=0.8, label=f"robot_{i}")
        for k in np.linspace(0, len(pos) - 1, SNAPSHOTS).astype(int):
            ring = np.vstack([pos[k], pos[k][:1]])
            ax.plot(*ring.T, color="k", lw=0.5, alpha=0.6)
            ax.scatter(*t["slots"][k].T, s=12, facecolors="none", edgecolors="k", lw=0.5)
            ax.scatter(*target[k], s=18, color="tab:red", zorder=3)
        ax.set_title(name)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("Trajectories, canonical episode (black: formation snapshots, circles: slots)")
    return save_figure(fig, path)


#: Policies drawn in the game-theoretic panel of `max_cost` (the paper's Fig. 5 compares them).
GAME_POLICIES = ("nash", "stackelberg", "switching", "team_optimum")


def max_cost(traces: dict[str, dict[str, np.ndarray]], threshold: float, dt: float, path: Path) -> Path:
    """The team's maximum realised cost I_MAX over time, Ith drawn (Fig. 5): the game-theoretic
    policies in their own panel on their own scale (random and straight driving would squash
    them to a flat line), every other policy in a second panel."""
    groups = [("game-theoretic controllers (the paper's Fig. 5)", [n for n in traces if n in GAME_POLICIES]),
              ("other policies", [n for n in traces if n not in GAME_POLICIES])]
    groups = [g for g in groups if g[1]]
    fig, axes = plt.subplots(len(groups), 1, figsize=(9, 3.6 * len(groups)), squeeze=False)
    for ax, (title, names) in zip(axes[:, 0], groups):
        for name in names:
            t = traces[name]
            ax.plot(np.arange(1, len(t["i_max"]) + 1) * dt, t["i_max"], lw=0.8, label=name)
        ax.axhline(threshold, color="k", ls="--", lw=1, label=f"Ith = {threshold}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("I_MAX (realised)")
        ax.set_title(f"Maximum cost in the team, canonical episode: {title}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def switching_mode(trace: dict[str, np.ndarray], dt: float, path: Path) -> Path:
    """The switching policy's mode over time (Fig. 6)."""
    fig, ax = plt.subplots(figsize=(9, 2.6))
    mode = trace["stackelberg"].astype(int)
    ax.step(np.arange(1, len(mode) + 1) * dt, mode, where="post", lw=0.8)
    ax.set_yticks([0, 1], ["Nash", "Stackelberg"])
    ax.set_xlabel("time [s]")
    ax.set_title(f"Switching policy's mode (Stackelberg {mode.mean():.1%} of steps)")
    return save_figure(fig, path)


def communication(summary: dict, path: Path) -> Path:
    """Messages per episode per policy (mean ± std over episodes)."""
    names = list(summary)
    means = [summary[n]["comm_ratio"]["mean"] for n in names]
    stds = [summary[n]["comm_ratio"]["std"] for n in names]
    fig, ax = plt.subplots(figsize=(1.3 * len(names) + 2, 3.5))
    ax.bar(names, means, yerr=stds, color="tab:blue", capsize=3)
    ax.axhline(PAPER_COMM_SHARE, color="tab:red", ls="--", lw=1, label=f"paper: switching {PAPER_COMM_SHARE:.1%}")
    ax.set_ylabel("messages / always-Stackelberg's")
    ax.set_title("Communication")
    ax.legend(fontsize=8)
    plt.setp(ax.get_xticklabels(), rotation=20)
    return save_figure(fig, path)


def write_gif(frames: np.ndarray, path: Path, fps: int = 20) -> Path:
    """An animated GIF from (F, H, W, 3) uint8 frames."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    atomic_write(path, buf.getvalue())
    return path


def write_mp4(frames: np.ndarray, path: Path, fps: int = 20) -> Path:
    """An H.264 video from (F, H, W, 3) uint8 frames; needs the `video` extra (imageio with
    imageio-ffmpeg, which brings its own ffmpeg)."""
    try:
        import imageio.v2 as imageio
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ValueError("--mp4 needs the video extra: pip install -e '.[video]'") from err
    buf = io.BytesIO()
    imageio.mimwrite(buf, list(frames), format="mp4", fps=fps, codec="libx264", macro_block_size=8)
    atomic_write(path, buf.getvalue())
    return path


#: Learning-curve panels: (column of evaluations.csv, axis label).
CURVE_METRICS = [
    ("i_max_mean", "I_MAX mean (lower is better)"),
    ("formation_error_mean", "formation error [m]"),
    ("collisions_total", "collisions per episode"),
    ("lost_steps", "target-lost steps per episode"),
]


def learning_curve(
    rows: list[dict[str, float]],
    path: Path,
    references: dict[str, dict[str, float]] | None = None,
    title: str = "PPO on the paper scenario",
    label: str = "PPO",
) -> Path:
    """One run's evaluation metrics against training timesteps (`learning_curves` with one
    series of one run).

    Args:
        rows: one dict per evaluation with "timesteps" and the `CURVE_METRICS` columns.
    """
    return learning_curves([(label, [rows])], path, references, title)


def learning_curves(
    series: Sequence[tuple[str, Sequence[Sequence[dict[str, float]]]]],
    path: Path,
    references: dict[str, dict[str, float]] | None = None,
    title: str = "",
    xlabel: str = "training timesteps (agent-steps)",
) -> Path:
    """Evaluation metrics (`CURVE_METRICS`) against training timesteps: one colour per series
    (label, runs), one line per run, and reference policies as horizontal dashed lines
    (`references`: policy → metric → value)."""
    fig, axes = plt.subplots(1, len(CURVE_METRICS), figsize=(5 * len(CURVE_METRICS), 3.6))
    for ax, (key, axis_label) in zip(axes, CURVE_METRICS):
        for k, (label, runs) in enumerate(series):
            for j, rows in enumerate(runs):
                steps = [float(r["timesteps"]) for r in rows]
                ax.plot(steps, [float(r[key]) for r in rows], "o-", color=COLOURS[k % len(COLOURS)], ms=3, lw=1,
                        label=label if j == 0 else None)
        for k, (name, values) in enumerate((references or {}).items()):
            if key in values:
                ax.axhline(values[key], color=COLOURS[(len(series) + k) % len(COLOURS)], ls="--", lw=1, label=name)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(axis_label)
        if key == "i_max_mean":
            ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)
