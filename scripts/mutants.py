"""Mutation testing of listed mutants: each plausible one-line bug is applied alone to a copy
of the source, the tests that protect that code run, and the mutant is killed when they fail.

    python scripts/mutants.py                     # every mutant of MUTANTS
    python scripts/mutants.py --module baselines/_batch_kernels.py --report docs/mutants.md

Why listed mutants and not a generator (mutmut, cosmic-ray): most of the code that matters
is numba-compiled, where a generated mutant costs a recompilation each (seconds) and most
generated mutants of a numeric kernel are equivalent or crash at compile time; a list of
plausible bugs, each with the tests meant to catch it, is what a reviewer reads. Every mutant
runs in a scratch copy of the repository (the work tree is never touched), with its own
numba cache. A mutant is *equivalent* when no input can tell it apart; those are listed with
the reason instead of being counted.
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    module: str  #: the file, relative to the repository
    original: str  #: text that occurs exactly once in it
    mutant: str  #: what replaces it
    tests: str  #: pytest arguments (shell-quoted) selecting the tests meant to kill it
    why: str  #: the bug it stands for
    equivalent: str = ""  #: when no test can kill it: why


BATCH_TESTS = "tests/test_batch_decisions.py"
ENGINE_TESTS = "tests/test_batched.py"
ACTOR_TESTS = "tests/test_actor_training.py -m 'not slow'"
SNAPSHOT_TESTS = "tests/test_snapshots.py"
ROLLOUT_TESTS = "tests/test_rollout.py"
OBSERVATION_TESTS = "tests/test_observations.py"
DAMAGED_FILE_TESTS = "tests/test_damaged_files.py -m 'not slow'"
DOCS_TESTS = "tests/test_docs.py -m 'not slow'"
SCORING_TESTS = "tests/test_scoring.py"
CONTRACT_TESTS = "tests/test_contract.py"
TASK_TESTS = "tests/test_tasks.py"
GAME_VIEW_TESTS = "tests/test_game_view.py"
HEADROOM_TESTS = "tests/test_headroom.py -k 'spike or step_context'"
MUTANTS = [
    Mutant("baselines/_batch_kernels.py", "if best_flat < 0 or min_cost < best_cost - tol:",
           "if best_flat < 0 or min_cost < best_cost + tol:", BATCH_TESTS,
           "Stackelberg: a later leader action wins a tie"),
    Mutant("baselines/_batch_kernels.py", "if k == 1 or players.shape[0] == 0:\n        return 0",
           "if k == 1 or players.shape[0] == 0:\n        return k - 1", BATCH_TESTS,
           "Eq. 23 with nobody to score picks the last candidate",
           equivalent="nobody to score means N = 1, where each leader action leaves one profile: k is always 1"),
    Mutant("baselines/_batch_kernels.py", "while totals[flat] > low + tol * n:", "while totals[flat] > low + tol:",
           BATCH_TESTS, "team optimum: ties within tol, not N·tol"),
    Mutant("baselines/_batch_kernels.py", "        if c[i, flat] > c[lead, flat]:\n            lead = i",
           "        if c[i, flat] >= c[lead, flat]:\n            lead = i", BATCH_TESTS,
           "the switching leader's ties go to the highest index"),
    Mutant("baselines/_batch_kernels.py", "if rule == 0 or (rule == 2 and top < threshold):",
           "if rule == 0 or (rule == 2 and top <= threshold):", BATCH_TESTS,
           "switching at I_MAX = Ith stays Nash"),
    Mutant("baselines/_batch_kernels.py", "        if realised[w, i] > realised[w, leader]:",
           "        if realised[w, i] < realised[w, leader]:", BATCH_TESTS,
           "the realised leader is the robot with the smallest cost"),
    Mutant("baselines/_batch_kernels.py", "heading = route_heading if math.hypot(ax, ay) < MIN_DISPLACEMENT",
           "heading = route_heading if math.hypot(ax, ay) < 1.0", BATCH_TESTS,
           "slots always face the route leg"),
    Mutant("baselines/_batch_kernels.py", "direction[i] = math.atan2(dy, dx) if", "direction[i] = math.atan2(dx, dy) if",
           BATCH_TESTS, "Eq. 7 with the arguments swapped"),
    Mutant("baselines/_batch_kernels.py", "            for t in range(sub):\n                if mask[t]:\n"
           "                    min_cost = min(min_cost, c[leader, members[t]])",
           "            for t in range(sub):\n                if True:\n"
           "                    min_cost = min(min_cost, c[leader, members[t]])", BATCH_TESTS,
           "the leader's best response looked up over all followers' profiles"),
    Mutant("baselines/_batch_kernels.py", "previous[w], has_previous[w] = d, True",
           "previous[w], has_previous[w] = d, False", BATCH_TESTS, "a world's search never starts from its last decision"),
    Mutant("baselines/_batch_kernels.py", "            if dev[i, b] < dev[i, best]:", "            if dev[i, b] <= dev[i, best]:",
           BATCH_TESTS, "the individually best start's ties go to the highest action"),
    Mutant("baselines/_batch_kernels.py", "        if not found or costs[leader, k] < best_cost - tol:",
           "        if not found or costs[leader, k] <= best_cost:", BATCH_TESTS,
           "searched Stackelberg: a later leader action wins a tie"),
    Mutant("baselines/_batch_kernels.py", "            return a[j] < b[j]", "            return a[j] > b[j]", BATCH_TESTS,
           "searched candidates in descending order (Eq. 23's ties go elsewhere)"),
    Mutant("baselines/_batch_kernels.py", "                used += nash_sweeps", "                used += 0", BATCH_TESTS,
           "switching's sweeps leave out the Nash search's"),
    Mutant("gt_tracking_env/_kernels.py", "abs(distance(cx, cy, g_hat[0], g_hat[1]) - iref3[i]), slot_distance[i, b])",
           "abs(distance(cx, cy, g_hat[0], g_hat[1]) - iref3[i]), slot_distance[i, 0])",
           "tests/test_model.py tests/test_large_teams.py " + BATCH_TESTS,
           "the cached single cost reads the slot distance of action 0"),
    Mutant("gt_tracking_env/_kernels.py", "            static[i, b] = nearest_static(x, y, g_hat, obstacles, gaps)",
           "            static[i, b] = nearest_static(x, y, g_hat, obstacles[:1], gaps)",
           "tests/test_model.py tests/test_large_teams.py " + BATCH_TESTS,
           "the cached nearest static distance sees one obstacle only"),
    Mutant("baselines/batch.py", "                self._has_previous[chosen] = False",
           "                self._has_previous[chosen] = self._has_previous[chosen]", BATCH_TESTS,
           "a reset world's search keeps its old start"),
    Mutant("baselines/batch.py", "self.stackelberg_steps[rows] += stackelberg",
           "self.stackelberg_steps[rows] += 1", BATCH_TESTS, "every compiled step counted as Stackelberg"),
    Mutant("baselines/batch.py", "            return np.flatnonzero(w)", "            return w.astype(np.int64)",
           BATCH_TESTS, "a boolean mask taken as indices 0/1"),
    Mutant("baselines/batch.py", "            flat = np.asarray(observations)[chosen].reshape(-1, observations.shape[-1])",
           "            flat = np.asarray(observations)[:len(chosen)].reshape(-1, observations.shape[-1])",
           ACTOR_TESTS, "a learned policy acts on the first worlds' observations, not the chosen ones'"),
    # the best-response search (shared by the per-world and the batched controllers)
    Mutant("baselines/_kernels.py", "            b = 0\n            while costs[b] > best:\n                b += 1",
           "            b = a - 1\n            while costs[b] > best:\n                b -= 1", BATCH_TESTS,
           "best responses' ties go to the highest action"),
    Mutant("baselines/_kernels.py", "if _row_in(d, path[:sweep]):", "if _row_in(d, path[sweep - 1:sweep]):", BATCH_TESTS,
           "a cycle is seen only when it returns to the previous sweep's profile"),
    Mutant("baselines/_batch_kernels.py", "    k = _eq23_columns(costs, np.arange(rows.shape[0]), np.arange(n))\n",
           "    k = int(np.argmin(costs.sum(axis=0)))\n", BATCH_TESTS,
           "the searched Nash decision by least summed cost instead of Eq. 23"),
    Mutant("baselines/equilibria.py", "    k = _eq23(costs, None)\n", "    k = int(np.argmin(costs.sum(axis=0)))\n",
           BATCH_TESTS, "the per-world searched Nash decision by least summed cost instead of Eq. 23"),
    Mutant("baselines/equilibria.py", "        if best is None or costs[leader, k] < best[0] - tol:",
           "        if best is None or costs[leader, k] <= best[0]:", BATCH_TESTS,
           "the per-world searched Stackelberg: a later leader action wins a tie"),
    Mutant("baselines/equilibria.py", "    chosen = pure if pure.any() else rho <= rho.min() + tol.max()",
           "    chosen = pure if pure.any() else rho <= rho.max()", BATCH_TESTS,
           "the search's fallback keeps every kept profile, not the least-regret ones"),
    # the engine
    Mutant("gt_tracking_env/_batch_kernels.py",
           "            if math.hypot(x - pos[j, 0], y - pos[j, 1]) - 2.0 * c.dr <= 2.0 * reach:",
           "            if math.hypot(x - pos[j, 0], y - pos[j, 1]) - 2.0 * c.dr <= reach:", ENGINE_TESTS,
           "free-space check: two robots' margin counts one robot's travel"),
    Mutant("gt_tracking_env/_batch_kernels.py", "        if math.hypot(x - tgt[0], y - tgt[1]) - 2.0 * c.dr <= reach + c.vg * c.dt:",
           "        if math.hypot(x - tgt[0], y - tgt[1]) - 2.0 * c.dr <= reach:", ENGINE_TESTS,
           "free-space check: the target's own travel left out"),
    Mutant("gt_tracking_env/_batch_kernels.py",
           "            if math.hypot(x - obstacles[o, 0], y - obstacles[o, 1]) - c.dr - c.r_obstacle <= reach:",
           "            if math.hypot(x - obstacles[o, 0], y - obstacles[o, 1]) - c.dr <= reach:", ENGINE_TESTS,
           "free-space check: the obstacle's radius left out"),
    Mutant("gt_tracking_env/_batch_kernels.py",
           "step_worlds(t * n_worlds // n_ranges, (t + 1) * n_worlds // n_ranges, Engine(",
           "step_worlds(t * n_worlds // n_ranges, (t + 1) * n_worlds // n_ranges - 1, Engine(", ENGINE_TESTS,
           "threads: the last world of each range is not stepped"),
    Mutant("gt_tracking_env/_batch_kernels.py", "        if k == n_sub:", "        if k == n_sub - 1:",
           ENGINE_TESTS, "a corner period's progress stops one substep short"),
    Mutant("gt_tracking_env/batched.py", "        self._closed = True\n", "        self._closed = False\n", ENGINE_TESTS,
           "a closed engine keeps stepping freed spaces"),
    # the actor file and the trainers
    Mutant("baselines/actor.py", 'torch.load(path, map_location="cpu", weights_only=True)',
           'torch.load(path, map_location="cpu", weights_only=False)', ACTOR_TESTS,
           "an actor file's pickle may run code"),
    Mutant("baselines/actor.py", "    except (ValueError, KeyError, TypeError, RuntimeError, EOFError, OSError) as err:",
           "    except (ValueError, TypeError, RuntimeError, EOFError, OSError) as err:", ACTOR_TESTS,
           "a missing key escapes as a raw KeyError"),
    Mutant("baselines/actor.py", "        if k < len(sizes) - 2:", "        if k < len(sizes) - 1:", ACTOR_TESTS,
           "a tanh after the actor's output layer"),
    Mutant("gt_tracking_harness/commands/train_imitation.py", "            action = label.copy()", "            action = label", ACTOR_TESTS,
           "the perturbation overwrites the teacher's labels"),
    Mutant("gt_tracking_harness/learning.py", "    return TRAIN_SEED_BASE + run_seed * TRAIN_SEED_STRIDE + round_ * n_worlds",
           "    return TRAIN_SEED_BASE + run_seed * TRAIN_SEED_STRIDE + round_", ACTOR_TESTS,
           "DAgger rounds reuse each other's worlds"),
    Mutant("gt_tracking_harness/learning.py", '    return range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + n_episodes)',
           '    return range(n_episodes)', ACTOR_TESTS,
           "validation on the evaluation seeds"),
    Mutant("gt_tracking_harness/metrics.py", "(own > costs.min(axis=2)).any(axis=1)", "(own > costs.min(axis=2)).all(axis=1)",
           "tests/test_evaluation.py", "reversed order: the assignment solved only where no robot has its own slot nearest"),
    # spaces built when first needed: a skipped world must be stepped once its space exists
    Mutant("gt_tracking_env/batched.py", "            for w in waiting.tolist():\n                step(w, w + 1, engine)\n",
           "", ENGINE_TESTS + " -k readable_physics",
           "a world that left free space without a space loses that period"),
    Mutant("gt_tracking_env/batched.py", "        if snap.contacts or np.any(snap.row[-2 * n:]):",
           "        if False:", SNAPSHOT_TESTS, "a snapshot with contacts restored into a world without a space drops them"),
    # world snapshots: what chipmunk carries from one step to the next must travel with them
    Mutant("gt_tracking_env/_batch_kernels.py", "            write_double(robots[j, i] + _BIAS, row[k])\n",
           "", SNAPSHOT_TESTS, "a restored robot keeps its own bias velocity (x)"),
    Mutant("gt_tracking_env/batched.py", "                _chipmunk.add_contact_cache(space, self._worlds[j].shapes, snap.contacts)",
           "                pass", SNAPSHOT_TESTS, "the contact cache is not carried"),
    Mutant("gt_tracking_env/batched.py", "            _chipmunk.set_time_step(space, snap.time_step)",
           "            pass", SNAPSHOT_TESTS, "the space's last step length is not carried (no warm start)"),  # killed white-box
    Mutant("gt_tracking_env/batched.py", "if self._scenarios[j] is not snap.scenario or self._holds_contacts(j):",
           "if self._scenarios[j] is not snap.scenario:", SNAPSHOT_TESTS,
           "a target keeps a contact of its own in its cache",
           equivalent="chipmunk marks a stale contact cached after one step and meets it again as a first collision "
                      "(counted); its impulses only warm-start a solver that, in every contact we produced, converges "
                      "to the same bits without them"),
    Mutant("gt_tracking_env/batched.py", "                self._rngs[j].bit_generator.state = snap.rng",
           "                pass", SNAPSHOT_TESTS, "a restored world keeps its own random generator"),
    Mutant("gt_tracking_env/_batch_kernels.py", "        call_set_vector(f_position, target_bodies[j], tgt[j, 0], tgt[j, 1])\n",
           "", SNAPSHOT_TESTS, "the target body is left where the target world had it"),
    Mutant("gt_tracking_env/batched.py", "        if self._clear_before[w] and self.config.substeps >= 3:",
           "        if not self._free[w]:", SNAPSHOT_TESTS, "a world in contact range is taken as holding no contact"),
    # the rollout planner
    Mutant("baselines/rollout.py", "if totals[0] - totals[best] <= self.min_gain:",
           "if totals[0] - totals[best] <= 0.0:", ROLLOUT_TESTS, "min_gain is ignored"),
    Mutant("baselines/rollout.py", "best = int(np.argmin(totals))", "best = len(totals) - 1 - int(np.argmin(totals[::-1]))",
           ROLLOUT_TESTS, "a tie goes to the candidate listed last, not the base's action",
           equivalent="a tie with the base's action is sent back to it by the min_gain rule (a gain of 0 is not "
                      "more than min_gain >= 0); ties among other candidates need two copies of the world to cost "
                      "the same bits over H periods"),
    Mutant("baselines/rollout.py", "            if t > 0:\n                turns = batch.act", "            if t >= 0:\n                turns = batch.act",
           ROLLOUT_TESTS, "the candidate is never played: the base acts from the first period"),
    Mutant("baselines/rollout.py", "            totals += engine.costs.max(axis=1)", "            totals += engine.costs.max(axis=1) * (t > 0)",
           ROLLOUT_TESTS, "J leaves out the first period's cost"),
    # the observation options
    Mutant("gt_tracking_env/_kernels.py", "                    if not taken[j] and d < best_d:",
           "                    if not taken[j] and d <= best_d:", OBSERVATION_TESTS,
           "the k nearest robots: a tie goes to the higher index"),
    Mutant("gt_tracking_env/_kernels.py", "row[at + 2 * t], row[at + 2 * t + 1] = c * cj + s * sj, c * sj - s * cj",
           "row[at + 2 * t], row[at + 2 * t + 1] = c * cj + s * sj, c * sj + s * cj", OBSERVATION_TESTS,
           "a robot's heading seen in the world frame's sense of rotation"),
    Mutant("gt_tracking_env/_kernels.py", "                best = t if t < i else t + 1", "                best = t + 1 if t < i else t",
           OBSERVATION_TESTS, "the other robots in index order skip the wrong one"),
    Mutant("gt_tracking_env/env.py", "            self.np_random.bit_generator.state = snapshot.episode[\"rng_after_start\"]",
           "            pass", SNAPSHOT_TESTS, "an env restored from another episode keeps its own generator"),
    # reliability round 2: damaged files, interruptions, exact resume
    Mutant("baselines/actor.py", "            damaged = archive.testzip()", "            damaged = None",
           DAMAGED_FILE_TESTS, "a torch file's CRC is not checked (torch's reader checks none)"),
    Mutant("baselines/actor.py", '        check_finite(state, "weight")', "        pass", DAMAGED_FILE_TESTS,
           "an actor's weights are not checked finite"),
    Mutant("baselines/learned.py", "        if size > cls.budget:", "        if False:", DAMAGED_FILE_TESTS,
           "an RLlib file's arrays may take more bytes than the file holds"),
    Mutant("baselines/learned.py", "        if size != len(data):", "        if size < len(data):", DAMAGED_FILE_TESTS,
           "an RLlib array may claim more data than it carries"),
    Mutant("baselines/learned.py", 'dtype.kind not in "biuf"', 'dtype.kind not in "biufc"', DAMAGED_FILE_TESTS,
           "complex arrays are read as weights"),
    Mutant("gt_tracking_harness/evaluation.py",
           '    return [r for r in rows if r["episode"] != CANONICAL or _traces_intact(out, r["policy"])]',
           "    return rows", DAMAGED_FILE_TESTS, "a damaged trace is kept, its canonical episode not run again"),
    Mutant("gt_tracking_harness/metrics.py", "    if not isinstance(text, str):", "    if False:", DAMAGED_FILE_TESTS,
           "a truncated row's missing cell is read"),
    Mutant("gt_tracking_harness/commands/train_imitation.py",
           '            state = read_checkpoint(checkpoint, ("actor", "optimizer", "round", "wall_time_s"))',
           "            state = torch.load(checkpoint, weights_only=True)", "tests/test_damaged_files.py -k imitation_run",
           "an imitation checkpoint is resumed from unchecked"),
    Mutant("gt_tracking_harness/commands/train_imitation.py", "        with interrupts_deferred():  # the round's records",
           '        with __import__("contextlib").nullcontext():  # the round\'s records',
           "tests/test_actor_training.py -k ctrl_c_while", "Ctrl-C is left to matplotlib mid-drawing"),
    Mutant("gt_tracking_harness/commands/train_mappo.py", '        if "worlds" in saved:', "        if False:",
           "tests/test_actor_training.py -k 'interrupted_mappo and local'", "a resumed MAPPO run restarts its worlds"),
    Mutant("gt_tracking_harness/commands/train_mappo.py", '                torch.set_rng_state(saved["torch_rng"])', "                pass",
           "tests/test_actor_training.py -k 'interrupted_mappo and local'", "a resumed MAPPO run samples afresh"),
    Mutant("gt_tracking_harness/execution.py", "        writer.close()", "        pass", "tests/test_evaluation.py -k mid_result",
           "Ctrl-C while a worker sends a result: the exit waits for ever"),
    Mutant("gt_tracking_env/env.py", "            self._seed_spaces(seed)\n", "", DOCS_TESTS + " -k 'seeds_the_agents or same_total'",
           "reset(seed) leaves the action spaces unseeded: the README example is not reproducible"),
    Mutant("baselines/policies.py", "        sys.path.insert(0, os.getcwd())", "        pass", SCORING_TESTS + " -k script_gives",
           "--policy my_module:act does not find a module in the working folder"),
    Mutant("gt_tracking_harness/scoring.py", "for spec in episode_specs((policy.name,), seeds, init_noise, canonical, env)]",
           "for spec in episode_specs((policy.name,), seeds, 0.0, canonical, env)]", SCORING_TESTS,
           "the user's policy runs unjittered episodes, the baselines jittered ones"),
    Mutant("baselines/policies.py", '        policy.name = name  # rows name the model as the user did ("actor:shipped-n3")',
           "        pass", SCORING_TESTS + " -k shipped_model_loads", "rows name a shipped model by its installed path"),
    Mutant("gt_tracking_harness/cli.py", '        if ("default" in text or', "        if (False or",
           DOCS_TESTS + " -k every_argument", "a help line that states its default gets a second one"),
    Mutant("mkdocs.yml", "    anchors: warn", "    anchors: info", DOCS_TESTS + " -k broken",
           "the site builds with a link to a missing section"),
    Mutant("baselines/batch.py", "        self.shared = first if isinstance(first, Policy) and first.stateless else None",
           "        self.shared = None", CONTRACT_TESTS + " -k learned", "a learned policy's worlds are decided one by one"),
    Mutant("baselines/policies.py", "    if base not in POLICIES:\n        _load_entry_points()\n", "",
           CONTRACT_TESTS + " -k entry_point", "an installed package's entry-point policy is not found"),
    Mutant("baselines/contract.py", "    if isinstance(policy, Policy):\n        policy.check_env(env)",
           "    if False:\n        policy.check_env(env)", CONTRACT_TESTS + " -k refuses",
           "a policy's check_env is never called: it acts in an env it was not made for"),
    Mutant("baselines/contract.py", '    _check(env.unwrapped.game_state() is state_before, "env not stepped"',
           '    _check(True, "env not stepped"', CONTRACT_TESTS + " -k each_check", "policy_api_test misses a policy that steps the env"),
    Mutant("baselines/policies.py", "        self.method_for(len(env.unwrapped.possible_agents))", "        pass",
           "tests/test_large_teams.py -k evaluation_script_at_16", "method=exhaustive accepted for a team it cannot decide"),
    Mutant("gt_tracking_harness/commands/reproduction.py", "    window = max(1, min(50, len(time)))", "    window = 50",
           "tests/test_scripts.py -k separability", "the separability figure fails for an episode shorter than its window"),
    Mutant("gt_tracking_harness/commands/ablation.py", '(", learning_curves.png" if curves else',
           '(", learning_curves.png" if True else', "tests/test_scripts.py -k ablation",
           "the ablation claims a learning-curve figure it did not write"),
    Mutant("gt_tracking_env/batched.py", "            single, shape = self.single_observation_space, (self.n_worlds, self.n_robots)",
           "            single, shape = self.single_observation_space, (self.n_robots, self.n_worlds)", ENGINE_TESTS + " -k gymnasium",
           "the batch's observation space has B and N swapped"),
    Mutant("gt_tracking_env/torchrl_env.py", "            self._pending |= ended", "            pass",
           "tests/test_libraries.py -k through_resets", "TorchRL's partial reset restarts a world the engine already restarted"),
    Mutant("gt_tracking_env/torchrl_env.py",
           '            obs = np.where(ended[:, None, None], infos["final_obs"], obs)  # the episode\'s last observation',
           "            pass", "tests/test_libraries.py -k through_resets",
           "the step that ends an episode returns the next episode's first observation"),
    Mutant("gt_tracking_env/batched.py", "                 g.prev_v / vmax, g.prev_omega / OMEGA_MAX, g.target, g.prev_target,",
           "                 g.prev_v, g.prev_omega / OMEGA_MAX, g.target, g.prev_target,", ENGINE_TESTS + " -k state_from",
           "the vectorised state leaves the previous speeds unnormalised"),
    Mutant("gt_tracking_env/batched.py", '"contacts": snap.contacts, "time_step": snap.time_step})',
           '"contacts": (), "time_step": snap.time_step})', "tests/test_snapshots.py -k lose_nothing",
           "snapshots written to bytes lose their cached contacts"),
    Mutant("gt_tracking_harness/learning.py", 'stored = {**getattr(cls, "ADDED_FIELDS", {}), **{',
           "stored = {**{", "tests/test_actor_training.py -k older_than",
           "a run folder older than a new field no longer resumes"),
    Mutant("gt_tracking_harness/learning.py", "**{renamed.get(k, k): v for k, v in stored.items()}}", "**stored}",
           "tests/test_actor_training.py -k old_names", "a run folder with the trainers' old hyperparameter names no longer resumes"),
    Mutant("gt_tracking_harness/learning.py", "        self.scalars.add(row)\n", "", ACTOR_TESTS.replace("'not slow'", "slow")
           + " -k reproducible_and_resumes", "the custom trainers' validations never reach TensorBoard"),
    Mutant("gt_tracking_harness/rllib.py", "    return int(np.random.SeedSequence([seed, worker_index]).generate_state(1)[0])",
           "    return seed", "tests/test_rllib.py -k neighbouring",
           "neighbouring RLlib env runners' copies draw the same worlds"),
    Mutant("gt_tracking_harness/commands/train_rllib.py", 'ray.init(address="local", num_cpus=args.num_cpus',
           "ray.init(num_cpus=args.num_cpus", "tests/test_rllib.py -k checkpoint_joins",
           "train_rllib.py without --address joins (and fails on) a cluster an earlier `ray start` left behind"),
    Mutant("gt_tracking_env/config.py", '{f.name: self.given_params if f.name == "params" else getattr(self, f.name)',
           "{f.name: getattr(self, f.name)", TASK_TESTS, "a copied or stored large-team config applies the rules twice"),
    Mutant("gt_tracking_env/tasks.py", '"K3": _times(params.K3, n / PAPER_TEAM),', '"K3": _times(params.K3, (n - 1) / PAPER_TEAM),',
           TASK_TESTS, "the large-team task's K3 off the stated rule (N - 1 for N)"),
    Mutant("gt_tracking_env/tasks.py", '"K4": _weight(K4_FACTOR * np.asarray(params.K4, dtype=float) + k1 / radius**2),',
           '"K4": _weight(np.asarray(params.K4, dtype=float) + k1 / radius**2),', TASK_TESTS,
           "the large-team K4 rule without its doubling (the hold that lost steps at N = 32 and 64)"),
    Mutant("gt_tracking_env/tasks.py", "return task == \"large_team\" and n_robots >= SCALED_FROM",
           "return task == \"large_team\" and n_robots > SCALED_FROM", TASK_TESTS,
           "the large-team rules start one robot late, at N = 7"),
    Mutant("gt_tracking_env/tasks.py", "    margin = params.Ith - undisturbed_i_max(at_three, model.polygon_formation(PAPER_TEAM))\n",
           "    margin = 0.0\n", TASK_TESTS, "the large-team Ith drops the margin Table 1's Ith keeps at N = 3"),
    Mutant("gt_tracking_env/tasks.py", '"vg": params.vmax - (params.vmax - params.vg) * outer / radius',
           '"vg": params.vmax - (params.vmax - params.vg) * radius / outer', TASK_TESTS,
           "the large-team target speed rule inverted (the outer ring's margin shrinks)"),
    Mutant("gt_tracking_harness/episodes.py", '            fields["task_params"] = dataclasses.asdict(spec.env.params)\n',
           "            pass\n", TASK_TESTS, "a kept large-team episode is read back after the task's rules changed"),
    Mutant("gt_tracking_harness/cli.py", '''    "task": "paper: Table 1 for every N; large_team: from N = 6 weights, kp, Ith, rings and vg follow N",\n''',
           "", TASK_TESTS + " -k evaluation", "the scripts lose their --task flag"),
    Mutant("baselines/_batch_kernels.py", "    movers = np.ones(profile.shape[0], dtype=np.bool_)\n",
           "    movers = np.arange(profile.shape[0]) > 0\n", GAME_VIEW_TESTS,
           "the played joint action's regret (both kernels) leaves robot 0's deviations out"),
    Mutant("baselines/_batch_kernels.py", "same_nash[w] = decide_flat(c, 0, -np.inf, -1, switching.leader_ties)[0] == flat",
           "same_nash[w] = decide_flat(c, 2, switching.threshold, -1, switching.leader_ties)[0] == flat",
           GAME_VIEW_TESTS, "the game view's Nash reference is the switching decision"),
    Mutant("gt_tracking_harness/game_view.py", "== actions).all(axis=1)", "== actions).any(axis=1)", GAME_VIEW_TESTS,
           "a joint action counts as the Nash decision when one robot's action matches"),
    Mutant("gt_tracking_harness/episodes.py",
           'recorders[k].view(seen["regret"][k], seen["same_nash"][k], seen["same_switching"][k])',
           'recorders[k].view(seen["regret"][k], seen["same_switching"][k], seen["same_nash"][k])', GAME_VIEW_TESTS,
           "the batched episodes swap the Nash and switching agreements"),
    Mutant("gt_tracking_harness/cli.py", 'changes["params"] = dataclasses.replace(base.given_params, **changes["params"])',
           'changes["params"] = dataclasses.replace(base.params, **changes["params"])', TASK_TESTS,
           "--params on a large-team config starts from the scaled parameters (the rules applied twice)"),
    Mutant("gt_tracking_env/_batch_kernels.py", "                        has_last_tv, clear_before, free, finished),",
           "                        has_last_tv, free, clear_before, finished),", ENGINE_TESTS + " -k threads",
           "the threaded step rebuilds the world arrays with two fields swapped"),
    Mutant("baselines/_batch_kernels.py", "        _unravel(flat, n, m.omegas.shape[0], profiles[w])\n        for i in range(n):\n"
           "            costs[w, i] = c[i, flat]",
           "        _unravel(flat, n, m.omegas.shape[0], profiles[w])\n        for i in range(n):\n"
           "            out.costs[w, i] = c[i, flat]", BATCH_TESTS,
           "a compiled decision writes its costs through the outputs' tuple, which numba's parallel loop drops"),
    Mutant("gt_tracking_harness/commands/train_ppo.py", "    if tensorboard_log is None:\n        training.without_log_folder(model)\n",
           "", "tests/test_training.py -k temp_folder", "every SB3 run without TensorBoard leaves an SB3-<date> folder in /tmp"),
    Mutant("gt_tracking_env/config.py", '        out["observation"] = "team" if state else "local"',
           '        out["observation"] = "local"', OBSERVATION_TESTS + " -k old_observation_keys",
           "a stored config of before the rename loses its team observation"),
    Mutant("gt_tracking_env/batched.py", "        self.restore(self.snapshot(source), targets)",
           "        self.restore(self.snapshot(0), targets)", SNAPSHOT_TESTS + " -k copy_worlds",
           "copy_worlds copies the first world, not the one named"),
    Mutant("gt_tracking_harness/episodes.py", '"record": spec.record, "env": spec.env.to_dict()}',
           '"record": spec.record}', "tests/test_execution.py -k differ_only",
           "a study's kept episodes are keyed without their env: another config reads back a wrong row"),
    Mutant("gt_tracking_harness/episodes.py", "            if not isinstance(row, dict) or (row.get(\"policy\"), row.get(\"episode\"), row.get(\"seed\")) != (\n"
           "                    spec.policy, spec.episode, spec.seed):",
           "            if not isinstance(row, dict):", "tests/test_execution.py -k foreign",
           "a kept episode's file is trusted without checking it holds that episode's row"),
    Mutant("gt_tracking_harness/episodes.py", "    for k, result in kept.items():\n        if result is not None:",
           "    for k, result in kept.items():\n        if False:", "tests/test_execution.py -k instead_of_running",
           "a resumed study runs its finished episodes again"),
    Mutant("gt_tracking_harness/execution.py", "        err = getattr(err, \"cause\", None) or err",
           "", "tests/test_ray_backend.py -k failing_task",
           "a failed Ray task is reported as Ray's wrapper, not the task's own error"),
    Mutant("gt_tracking_harness/execution.py", "        for ref in pending:\n            ray.cancel(ref)\n",
           "", "tests/test_ray_backend.py -k driver_lives_on",
           "an interrupted Ray run leaves its outstanding tasks running on the cluster"),
    Mutant("gt_tracking_harness/headroom.py", "return np.asarray(i_max[:n]) > (1.0 + excess) * np.asarray(reference[:n])",
           "return np.asarray(i_max[:n]) >= (1.0 + excess) * np.asarray(reference[:n])", HEADROOM_TESTS,
           "a step exactly 20 % above the reference counted as a spike"),
    Mutant("gt_tracking_harness/headroom.py", "    mine, theirs = results[:len(episodes)], results[len(episodes):]",
           "    theirs, mine = results[:len(episodes)], results[len(episodes):]", HEADROOM_TESTS + " -m slow",
           "the spike study compares the reference with the policy (the two runs swapped)"),
    Mutant("gt_tracking_harness/headroom.py", "near = gap.min(axis=(1, 2)) < NEAR_OBSTACLE_GAP",
           "near = gap.max(axis=(1, 2)) < NEAR_OBSTACLE_GAP", HEADROOM_TESTS,
           "a step is at an obstacle only when every robot is near every obstacle"),
    Mutant("gt_tracking_harness/commands/train_imitation.py",
           "    seed = train_seed(args.seed, round_ * max(1, len(args.team_sizes)) + part, args.n_envs)",
           "    seed = train_seed(args.seed, round_ * max(1, len(args.team_sizes)), args.n_envs)",
           "tests/test_actor_training.py -k several_team_sizes", "every team size of a round draws the same seeds"),
    Mutant("gt_tracking_harness/commands/train_imitation.py",
           "        out = {k: float(np.mean([m[k] for m in per_size])) for k in per_size[0]}",
           "        out = dict(per_size[0])", "tests/test_actor_training.py -k several_team_sizes",
           "a several-size run validates (and selects its actor) on its first size only"),
]


def run(mutant: Mutant, python: str) -> tuple[str, float]:
    """'killed', 'survived' or 'invalid' (the original text is not found once), and seconds."""
    source = (ROOT / mutant.module).read_text()
    if source.count(mutant.original) != 1:
        return "invalid", 0.0
    with tempfile.TemporaryDirectory(prefix="mutant-") as scratch:
        copy = Path(scratch) / "repo"
        shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".git", ".venv*", "results", "runs", "__pycache__",
                                                                  ".pytest_cache"))
        (copy / mutant.module).write_text(source.replace(mutant.original, mutant.mutant))
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(scratch) / "numba"), PYTHONPATH=str(copy))
        start = time.perf_counter()
        result = subprocess.run([python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *shlex.split(mutant.tests)],
                                cwd=copy, env=env, capture_output=True, text=True)
        return ("survived" if result.returncode == 0 else "killed"), time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--module", default=None, help="only the mutants of this file (default: all)")
    parser.add_argument("--report", default=None, help="write the table as Markdown here (default: print only)")
    parser.add_argument("--tests", default=None, help="only the mutants whose tests include this text (default: all)")
    args = parser.parse_args(argv)
    chosen = [m for m in MUTANTS if args.module in (None, m.module) and (args.tests or "") in m.tests]
    if not chosen:
        raise SystemExit(f"--module {args.module!r} has no listed mutants; modules: "
                         f"{sorted({m.module for m in MUTANTS})}")
    rows, tally = [], {}
    for m in chosen:
        if m.equivalent:
            verdict, seconds = "equivalent", 0.0
        else:
            verdict, seconds = run(m, sys.executable)
        tally.setdefault(m.module, []).append(verdict)
        rows.append(f"| `{m.module}` | {m.why} | {verdict} | {seconds:.0f} s |")
        print(rows[-1], flush=True)
    lines = ["| module | mutant | verdict | time |", "|---|---|---|---|", *rows, "",
             "| module | killed | non-equivalent | kill rate |", "|---|---|---|---|"]
    for module, verdicts in tally.items():
        counted = [v for v in verdicts if v in ("killed", "survived")]
        killed = counted.count("killed")
        lines.append(f"| `{module}` | {killed} | {len(counted)} | {100 * killed / max(1, len(counted)):.0f} % |")
    print("\n".join(lines[-len(tally) - 2:]))
    if args.report:
        Path(args.report).write_text("\n".join(lines) + "\n")
    return 1 if any(v in ("survived", "invalid") for vs in tally.values() for v in vs) else 0


if __name__ == "__main__":
    sys.exit(main())
