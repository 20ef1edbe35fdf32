"""Summaries of an evaluation: mean ± std per policy and metric, the paper's claims beside
ours, and their Markdown, JSON and terminal forms."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from .metrics import SUMMARY_METRICS, value

#: The paper's figure for switching's communication relative to always-Stackelberg.
PAPER_COMM_SHARE = 0.771


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Mean and standard deviation over episodes, per policy and summary metric."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in dict.fromkeys(r["policy"] for r in rows):
        sub = [r for r in rows if r["policy"] == name]
        stats: dict[str, dict[str, float]] = {"episodes": {"mean": float(len(sub)), "std": 0.0}}
        for metric in SUMMARY_METRICS:
            values = [float(value(r, metric.name)) for r in sub]
            stats[metric.name] = {"mean": float(np.mean(values)), "std": float(np.std(values))}
        out[name] = stats
    return out


def paper_claims(summary: dict[str, dict[str, dict[str, float]]]) -> list[tuple[str, str, str, str]]:
    """The paper's claims beside what we measured: (claim, paper, ours, verdict) rows."""
    rows = []
    if "switching" in summary:
        share = summary["switching"]["comm_ratio"]["mean"]
        rows.append((
            "switching's communication as a share of always-Stackelberg's", f"{PAPER_COMM_SHARE:.1%}",
            f"{share:.1%}", "lower than always-Stackelberg" if share < 1 else "not lower",
        ))
    if "switching" in summary and "nash" in summary:
        for key, label in (
            ("i_max_mean", "mean team maximum cost I_MAX"),
            ("formation_error_mean", "mean formation error [m]"),
            ("reversal_steps", "steps with reversed order (slot assignment)"),
            ("angular_reversal_steps", "steps with reversed order (angular, >= 1 s)"),
        ):
            sw, na = summary["switching"][key]["mean"], summary["nash"][key]["mean"]
            verdict = _compare(sw, na)
            rows.append((f"switching vs Nash: {label}", "switching better", f"{sw:.3f} vs {na:.3f}", verdict))
        sw, na = summary["switching"]["final_order_ok"]["mean"], summary["nash"]["final_order_ok"]["mean"]
        rows.append((
            "final formation order kept (share of episodes)", "switching yes, Nash no",
            f"switching {sw:.2f}, Nash {na:.2f}", "agrees" if sw == 1 and na < 1 else "differs",
        ))
    return rows


def _compare(switching: float, nash: float, rel: float = 0.005) -> str:
    """Lower is better; within `rel` (0.5 %) of each other counts as about equal."""
    if abs(switching - nash) <= rel * max(abs(nash), abs(switching), 1e-12):
        return "about equal (within 0.5 %)"
    return "switching better" if switching < nash else "Nash better"


def summary_markdown(summary: dict, claims: list[tuple[str, str, str, str]], header: str) -> str:
    cols = ["policy", "episodes"] + [m.label for m in SUMMARY_METRICS]
    lines = [header, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, stats in summary.items():
        cells = [name, f"{stats['episodes']['mean']:.0f}"]
        for metric in SUMMARY_METRICS:
            m, s = stats[metric.name]["mean"], stats[metric.name]["std"]
            cells.append(f"{metric.fmt.format(m)} ± {metric.fmt.format(s)}")
        lines.append("| " + " | ".join(cells) + " |")
    if claims:
        lines += ["", "## The paper's claims beside ours", "", "| claim | paper | ours | verdict |", "|---|---|---|---|"]
        lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in claims]
    return "\n".join(lines) + "\n"


def summary_json(summary: dict, claims: list, config: dict) -> str:
    return json.dumps(
        {"config": config, "policies": summary,
         "paper_claims": [dict(zip(("claim", "paper", "ours", "verdict"), c)) for c in claims]},
        indent=2,
    )


def console_summary(result: dict[str, Any]) -> str:
    """A one-screen summary for the terminal."""
    keys = [("i_max_mean", "I_MAX"), ("formation_error_mean", "form.err"), ("reversal_steps", "revers."),
            ("collisions_total", "collis."), ("comm_ratio", "comm"), ("decision_time_ms", "ms/step")]
    lines = [f"{'policy':<16}" + "".join(f"{label:>11}" for _, label in keys)]
    for name, stats in result["summary"].items():
        lines.append(f"{name:<16}" + "".join(f"{stats[k]['mean']:>11.3f}" for k, _ in keys))
    for claim, paper, ours, verdict in result["claims"]:
        lines.append(f"- {claim}: paper {paper}; ours {ours} ({verdict})")
    return "\n".join(lines)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    """Rows as a Markdown table of `columns` (floats to 4 significant digits)."""
    def fmt(v: object) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(fmt(r.get(c)) for c in columns) + " |" for r in rows]) + "\n"
