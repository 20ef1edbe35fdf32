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
    seeded = subprocess.run([*run, "evaluate", "--out", str(out), "--seeds", "0,1", "--no-canonical", "--max-cycles",
                             "30", "--workers", "1", "--policies", "switching"], check=True, cwd=ROOT,
                            capture_output=True, text=True)
    assert "1 policies x 2 episodes" in seeded.stdout  # seeds 0 and 1 only: no canonical episode
    assert [r["episodes"] for r in json.loads((out / "evaluate-seeded.json").read_text())["rows"]] == [2]
    both = subprocess.run([*run, "evaluate", "--out", str(out), "--no-canonical", "--canonical-only"], cwd=ROOT,
                          capture_output=True, text=True)
    assert both.returncode == 2 and "--no-canonical is for evaluate" in both.stderr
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


def test_span_terms_pool_the_episodes_steps_of_each_span():
    """Two episodes of different lengths: each span's terms are the step-weighted mean over the
    episodes' steps in it (their sum the pooled I_MAX there), and spans no episode reaches are left out."""
    import numpy as np

    from gt_tracking_harness.episodes import CANONICAL, EpisodeSpec, run_episode
    from gt_tracking_env import EnvConfig

    traces = [run_episode(EpisodeSpec("switching", ep, seed, noise, EnvConfig(max_cycles=steps), record=True)).traces
              for ep, seed, noise, steps in ((CANONICAL, 0, 0.0, 1150), ("seed-1", 1, 0.05, 60))]
    spans = headroom.span_terms(traces, Params())
    assert set(spans) == {"whole", "0-110 s", "110-380 s"}
    for span, window in (("whole", slice(None)), ("0-110 s", slice(0, 1100)), ("110-380 s", slice(1100, 3800))):
        pooled = np.concatenate([t["i_max"][window] for t in traces])
        assert spans[span]["i_max_mean"] == pytest.approx(float(pooled.mean()), rel=1e-12)
        assert sum(spans[span][f"K{k}I{k}"] for k in range(1, 5)) == pytest.approx(float(pooled.mean()), rel=1e-5)
    only = headroom.max_robot_terms(traces[0], Params(), slice(1100, 3800))  # the short episode never gets there
    assert spans["110-380 s"]["K3I3"] == pytest.approx(only["K3I3"], rel=1e-12)


def test_spike_mask_and_runs_on_crafted_series():
    import numpy as np

    # 2.4 is exactly 1.2 x 2.0: a tie is not a spike; the longer series is cut to the shorter
    mask = headroom.spike_mask(np.array([2.5, 2.4, 2.0, 3.0, 2.41, 9.0]), np.array([2.0, 2.0, 2.0, 2.0, 2.0]))
    assert mask.tolist() == [True, False, False, True, True]
    assert headroom.runs_of(mask) == [(0, 1), (3, 5)]
    assert headroom.runs_of(np.ones(4, bool)) == [(0, 4)] and headroom.runs_of(np.zeros(3, bool)) == []


def test_step_context_marks_obstacles_and_the_time_since_each_corner():
    import numpy as np

    p = Params()
    steps = 500
    # the target runs along x through the corner (2, 0) at step 200 and turns up at (4, 0) at step 400
    tgt = np.zeros((steps, 2))
    tgt[:, 0] = np.arange(steps) * 0.01
    robot = tgt[:, None, :] + np.array([0.0, 1.0])
    gap = 0.5  # NEAR_OBSTACLE_GAP: the robot passes an obstacle at gaps just below and just above it
    obstacles = np.array([[1.0, 1.0 + p.Dr + p.obstacle_radius + gap - 1e-3], [3.0, 1.0 - p.Dr - p.obstacle_radius - gap - 1e-3]])
    trace = {"positions": robot, "target": tgt, "obstacles": obstacles, "route": np.array([[0, 0], [2, 0], [4, 0], [4, 5]])}
    ctx = headroom.step_context(trace, p)
    assert ctx["at_obstacle"][100] and not ctx["at_obstacle"][300] and not ctx["at_obstacle"][0]
    since = ctx["steps_since_turn"]
    assert np.isinf(since[199]) and since[200] == 0 and since[399] == 199 and since[400] == 0 and since[499] == 99
    assert ctx["after_turn"][200] and ctx["after_turn"][499] and not ctx["after_turn"][199]


def test_max_robot_terms_take_step_indices_and_refuse_an_empty_window():
    import numpy as np

    from gt_tracking_harness.episodes import CANONICAL, EpisodeSpec, run_episode
    from gt_tracking_env import EnvConfig

    trace = run_episode(EpisodeSpec("switching", CANONICAL, 0, 0.0, EnvConfig(max_cycles=30), record=True)).traces
    assert headroom.max_robot_terms(trace, Params(), np.arange(5, 20)) == headroom.max_robot_terms(trace, Params(), slice(5, 20))
    with pytest.raises(ValueError, match="holds none"):
        headroom.max_robot_terms(trace, Params(), np.array([], dtype=int))


@pytest.mark.slow
def test_spikes_against_the_definition_and_the_script(tmp_path):
    """The study's shares are the spike steps of all episodes over all their steps, from the
    same traces as the policies' own recorded episodes; a policy against itself has none."""
    import numpy as np

    from gt_tracking_harness.episodes import CANONICAL, EpisodeSpec, run_episode
    from gt_tracking_harness.execution import Runner
    from gt_tracking_env import EnvConfig

    env = EnvConfig(max_cycles=400)
    summary, figure = headroom.spikes("random(seed=1)", "switching", Runner(progress=False), seeds=(3,), env=env)
    masks = []
    for ep, seed, noise in ((CANONICAL, 0, 0.0), ("seed-3", 3, 0.05)):
        a, b = (run_episode(EpisodeSpec(n, ep, seed, noise, env, record=True)).traces["i_max"] for n in ("random(seed=1)", "switching"))
        masks.append(a > 1.2 * b)
    assert summary["spike_share"] == pytest.approx(np.concatenate(masks).mean())
    assert [r["spike_share"] for r in summary["episodes"]] == pytest.approx([m.mean() for m in masks])
    assert summary["spike_share"] > 0 and figure and figure["stop"] > figure["start"]
    assert sum(r["spike_runs"] for r in summary["episodes"]) == len(summary["runs"])
    same, none = headroom.spikes("switching", "switching", Runner(progress=False), seeds=(), env=env)
    assert same["spike_share"] == same["reverse_share"] == 0 and none == {} and "terms_at_spikes" not in same
    run = [sys.executable, str(ROOT / "scripts" / "headroom.py"), "spikes", "--out", str(tmp_path), "--max-cycles", "300",
           "--workers", "1", "--canonical-only"]
    res = subprocess.run([*run, "--policies", "random(seed=1),switching", "--figure", str(tmp_path / "s.png")], cwd=ROOT,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "spike steps" in res.stdout and (tmp_path / "s.png").stat().st_size > 0
    assert json.loads((tmp_path / "spikes-canonical.json").read_text())["episodes"][0]["steps"] == 300
    bad = subprocess.run([*run, "--policies", "switching", "--overwrite"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "two policies" in bad.stderr
