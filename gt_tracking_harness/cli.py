"""Argument parsing and command behaviour shared by the scripts: one-line errors (exit status
2), checked types, SIGTERM taken as Ctrl-C."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator
from typing import Any


class DefaultOnceFormatter(argparse.HelpFormatter):
    """Each option's help ends with its default, once: added where the help does not state it
    already (flags, options without a default and positionals are left as written)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" in text or not action.option_strings or action.default in (None, argparse.SUPPRESS, [])
                or action.nargs == 0):
            return text
        return text + " (default: %(default)s)"


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr, exit status 2, no usage dump;
    every option's default in its help (`DefaultOnceFormatter`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", DefaultOnceFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")


@contextlib.contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """Inside the block SIGTERM raises KeyboardInterrupt, so a command ends the way Ctrl-C ends
    it (workers stopped, finished work kept, one line); the previous handler is put back after.
    Outside the main thread (where no handler can be set) the block runs as it is."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def positive_int(text: str) -> int:
    """argparse type: an integer > 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def seed_list(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated integers >= 0, e.g. "0,1,2"."""
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"expected comma-separated integers >= 0, got {text!r}")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:  # the same episode twice would count twice in every summary
        raise argparse.ArgumentTypeError(f"expected distinct seeds, got {text!r} (repeated: {repeated})")
    return seeds


def params_overrides(text: str) -> dict[str, float | tuple[float, ...]]:
    """argparse type: Table 1 overrides "Ith=8.4,K4=2" (a per-robot value as "K1=1:2:3")."""
    from gt_tracking_env import Params

    out: dict[str, float | tuple[float, ...]] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, value = item.partition("=")
        if not sep or name not in Params.__dataclass_fields__:
            raise argparse.ArgumentTypeError(
                f"expected NAME=VALUE pairs with NAME one of {list(Params.__dataclass_fields__)}, got {item!r}"
            )
        try:
            numbers = tuple(float(v) for v in value.split(":"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number (or numbers joined by ':') in {item!r}") from None
        out[name] = numbers[0] if len(numbers) == 1 and name != "Iref3" else numbers
    return out


#: Env keys the scripts expose, with their flags' help; `add_env_arguments` adds them.
ENV_FLAGS = {
    "scenario": "scenario family",
    "n_robots": "robots N",
    "n_obstacles": "obstacles per scenario (random scenario only)",
    "max_cycles": "steps before truncation",
    "init_noise": "start jitter [m]",
    "params": "Table 1 overrides, e.g. Ith=8.4,K4=2 (per robot: K1=1:2:3)",
    "formation": "formation radius [m]",
    "substeps": "physics substeps per control period",
    "obs_obstacles": "obstacles in each observation (K)",
    "observe_robots": "the k nearest other robots in each observation, with a mask",
    "observation": "local: the other robots' positions; team: also their headings and previous commands",
    "task": "paper: Table 1 for every N; large_team: from N = 6 weights, kp, Ith, rings and vg follow N",
}


def add_env_arguments(ap: argparse.ArgumentParser, defaults, skip: tuple[str, ...] = ()) -> None:
    """Flags for the keys of `gt_tracking_env.EnvConfig` (`--n-robots`, `--params`, ...), with
    `defaults` (an EnvConfig) shown in the help; parsed values stay absent unless given, so
    `env_config` can apply them to any base config."""
    from gt_tracking_env.config import OBSERVATIONS
    from gt_tracking_env.scenarios import SCENARIOS
    from gt_tracking_env.tasks import TASKS

    kinds = {"scenario": str, "n_robots": positive_int, "n_obstacles": int, "max_cycles": positive_int,
             "init_noise": float, "params": params_overrides, "formation": float, "substeps": positive_int,
             "obs_obstacles": int, "observe_robots": int, "observation": str, "task": str}
    for key, help_ in ENV_FLAGS.items():
        if key in skip:
            continue
        default = getattr(defaults, key)
        shown = {"params": "Table 1", "formation": "the N-gon of radius 0.78 m; rings above 27 robots",
                 "n_obstacles": "the scenario family's" if default is None else default,
                 "observe_robots": "every other robot" if default is None else default}.get(key, default)
        ap.add_argument("--" + key.replace("_", "-"), dest=f"env_{key}", type=kinds[key], default=argparse.SUPPRESS,
                        choices={"scenario": list(SCENARIOS), "observation": list(OBSERVATIONS), "task": list(TASKS)}.get(key), help=f"{help_} (default: {shown})")


def env_overrides(namespace: dict) -> dict:
    """The env keys given on the command line (from `add_env_arguments`' flags)."""
    return {k[4:]: v for k, v in namespace.items() if k.startswith("env_")}


def env_config(base, overrides: dict):
    """`base` (an EnvConfig) with the command line's env keys applied; `--params` updates
    the base's parameters field by field. Raises ValueError naming a bad value."""
    import dataclasses

    changes = dict(overrides)
    if "scenario" in changes and "n_obstacles" not in changes and changes["scenario"] != base.scenario:
        changes["n_obstacles"] = None  # the new family's default
    try:
        if "params" in changes:
            changes["params"] = dataclasses.replace(base.given_params, **changes["params"])
        return base.replace(**changes)
    except ValueError as err:  # name the flag, not the config key
        message = str(err)
        for key in ENV_FLAGS:
            if message.startswith(key + " ") and key in changes:
                message = "--" + key.replace("_", "-") + message[len(key):]
        raise ValueError(message) from None


def add_runner_arguments(ap: argparse.ArgumentParser, study: bool = False) -> None:
    """Where the episodes run (`--workers`, `--ray-address`, `--ray-ship-code`); with `study`,
    also `--resume`, `--overwrite` and `--quiet` for a study's kept episodes (`runner_from`)."""
    import os

    ap.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1),
                    help="local worker processes running the episodes")
    ap.add_argument("--ray-address", metavar="ADDRESS",
                    help="run each episode (with --batched, each batch) as a task on this Ray cluster instead: "
                         "'auto' (the head started on this machine by 'ray start --head'), HOST:PORT or "
                         "ray://HOST:10001 (needs the ray extra; --workers then unused)")
    ap.add_argument("--ray-ship-code", action="store_true",
                    help="with --ray-address: send this project's packages to the cluster's workers (runtime_env "
                         "py_modules), for nodes that have its dependencies but not the project installed")
    if study:
        ap.add_argument("--resume", action="store_true",
                        help="reuse the episodes an earlier run of this study in --out finished (kept in "
                             "--out/episodes/STUDY; any other arguments' episodes run)")
        ap.add_argument("--overwrite", action="store_true", help="replace this study's files and kept episodes in --out")
        ap.add_argument("--quiet", action="store_true", help="no progress bar")


def runner_from(args: argparse.Namespace, log: Any = None, progress: bool = True) -> Any:
    """The `execution.Runner` the flags of `add_runner_arguments` ask for, with `log` (a folder
    keeping finished episodes) and a progress bar unless --quiet; joins the Ray cluster first,
    so a wrong address fails before anything runs (ValueError, one line)."""
    from .execution import Runner, connect_ray

    if args.ray_ship_code and args.ray_address is None:
        raise ValueError("--ray-ship-code goes with --ray-address")
    if args.ray_address is not None:
        if not args.ray_address.strip():
            raise ValueError("--ray-address is empty: give 'auto', HOST:PORT or ray://HOST:10001")
        connect_ray(args.ray_address, ship_code=args.ray_ship_code)
    return Runner(workers=args.workers, ray_address=args.ray_address, log=log,
                  progress=progress and not getattr(args, "quiet", False))


@contextlib.contextmanager
def interruptions_reported(prog: str, kept: Callable[[], str]) -> Iterator[None]:
    """Inside the block SIGTERM is Ctrl-C (the workers stopped, finished work kept); an
    interruption ends the command with status 130 and a failed episode with 1, each in one line
    saying what is kept (`kept()`, e.g. "12 finished rows kept in out/metrics.csv") and how to
    go on (--resume)."""
    import sys

    from .execution import EpisodesFailed

    try:
        with sigterm_as_ctrl_c():
            yield
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; {kept()}; rerun with --resume to finish", file=sys.stderr)
        raise SystemExit(130) from None
    except EpisodesFailed as err:
        print(f"{prog}: error: {err}; rerun with --resume once mended", file=sys.stderr)
        raise SystemExit(1) from None


def study_interruptions(prog: str, log: Any) -> contextlib.AbstractContextManager[None]:
    """`interruptions_reported` for a study, whose finished episodes are kept in `log` (a folder)."""
    from pathlib import Path

    return interruptions_reported(prog, lambda: f"{len(list(Path(log).glob('*.npz')))} finished episodes kept in {log}")
