"""The headroom study's script end to end at a tiny budget (a renamed helper cannot break it
silently), and its building blocks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gt_tracking_harness import headroom
from gt_tracking_env import Params

ROOT = Path(__file__).resolve().parent.parent


def test_planner_names_and_the_best_radius():
    assert headroom.planner(0) == "switching"
    assert headroom.planner(20, 50) == "rollout(horizon=20,candidates=deviations,formation_weight=50)"
    assert headroom.best_radius(Params()) == pytest.approx((1.8 / 7.0) ** 0.5)


@pytest.mark.slow
def test_script_sweep_and_evaluate(tmp_path):
    run = [sys.executable, str(ROOT / "scripts" / "headroom.py")]
    out = tmp_path / "hr"
    subprocess.run([*run, "sweep", "--out", str(out), "--horizons", "1,3", "--weights", "0,20", "--max-cycles", "40",
                    "--workers", "1", "--figure", str(tmp_path / "c.png"), "--mechanism-figure", str(tmp_path / "m.png")],
                   check=True, cwd=ROOT, capture_output=True, text=True)
    data = json.loads((out / "sweep.json").read_text())
    rows = data["sweep"]
    assert {r["span"] for r in data["max_robot_terms"]} == {"whole", "0-110 s"}  # 40 steps: the others are empty
    assert [r["horizon"] for r in rows] == [0, 1, 3, 1, 3] and rows[0]["policy"] == "switching"
    assert (tmp_path / "c.png").stat().st_size > 0 and (tmp_path / "m.png").stat().st_size > 0
    res = subprocess.run([*run, "evaluate", "--out", str(out), "--seeds", "0", "--max-cycles", "30", "--workers", "1",
                          "--policies", "switching,rollout(horizon=2)"], check=True, cwd=ROOT, capture_output=True,
                         text=True)
    rows = json.loads((out / "evaluate.json").read_text())["rows"]
    assert [r["episodes"] for r in rows] == [2, 2] and "2 policies x 2 episodes" in res.stdout
    again = subprocess.run([*run, "evaluate", "--out", str(out)], cwd=ROOT, capture_output=True, text=True)
    assert again.returncode == 2 and "--overwrite" in again.stderr  # a finished study is not replaced silently
    bad = subprocess.run([*run, "evaluate", "--out", str(out), "--policies", "rollout(horizon=-1)", "--overwrite"],
                         cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "horizon" in bad.stderr


def test_max_robot_terms_add_up_to_the_recorded_i_max():
    """The analysis recomputes the realised cost terms from a trace; their sum for the robot of
    largest cost must be the I_MAX the episode recorded, step by step (here on average)."""
    import numpy as np

    from gt_tracking_harness.episodes import CANONICAL, EpisodeSpec, run_episode
    from gt_tracking_env import EnvConfig

    result = run_episode(EpisodeSpec("switching", CANONICAL, 0, 0.0, EnvConfig(max_cycles=60), record=True))
    terms = headroom.max_robot_terms(result.traces, Params())
    total = sum(terms[f"K{k}I{k}"] for k in range(1, 5))
    assert total == pytest.approx(float(np.mean(result.traces["i_max"])), rel=1e-5)
    d = headroom.distances_to_target(result.traces)
    assert d.shape == (60, 3) and 0.5 < terms["max_robot_distance"] < 1.0
