"""What the trainers share and is not their algorithm: the arguments every trainer (`RunArgs`),
the PPO trainers (`PPOArgs`) and the actor trainers (`ActorArgs`: `scripts/train_imitation.py`,
`scripts/train_mappo.py`) have, parsed from a dataclass (with `--resume` rules), the
validation episodes, the run records (evaluations.csv, learning curve), and the seeds that keep
training and evaluation apart.

Seeds: the evaluation script uses seeds 0..9 (and the canonical episode) on the paper or the
random scenario. Training worlds draw from `TRAIN_SEED_BASE` upward and validation episodes
(random scenario, used to pick checkpoints) from `VALIDATION_SEED_BASE`, so no evaluation episode
is ever trained on or selected on.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from gt_tracking_env import EnvConfig
from gt_tracking_env.validation import first_line

from . import figures
from .cli import OneLineParser, add_env_arguments, env_config, env_overrides, sigterm_as_ctrl_c
from .files import atomic_write
from .run_records import CURVE, EVALUATIONS, TensorBoardScalars, read_evaluations, write_evaluations

#: Training worlds are seeded from here up (seed s of a run: TRAIN_SEED_BASE + s * TRAIN_SEED_STRIDE).
TRAIN_SEED_BASE = 1_000_000
TRAIN_SEED_STRIDE = 10_000_000
#: Validation episodes (random scenario) are seeded from here up.
VALIDATION_SEED_BASE = 500_000


def train_seed(run_seed: int, round_: int, n_worlds: int) -> int:
    """The batched env's seed for a run's `round_`-th batch of worlds (never an evaluation seed)."""
    return TRAIN_SEED_BASE + run_seed * TRAIN_SEED_STRIDE + round_ * n_worlds


# --- arguments ---------------------------------------------------------------------------------


def arg(default: Any, help: str, **kw: Any) -> Any:
    return dataclasses.field(default=default, metadata={"help": help, **kw})


def redeclare(base: type, name: str, default: Any, help: str | None = None) -> Any:
    """`base`'s field `name` with this trainer's default (and help, if given), for a subclass's
    `Args`; the field keeps its place among `base`'s fields."""
    field = {f.name: f for f in dataclasses.fields(base)}[name]
    return arg(default, field.metadata["help"] if help is None else help,
               **{k: v for k, v in field.metadata.items() if k != "help"})


@dataclasses.dataclass
class RunArgs:
    """The fields every trainer's `Args` has: one name for one thing across the trainers (SB3's
    and CleanRL's names). A trainer's `Args` subclasses this, `PPOArgs` and/or `ActorArgs`, adds
    its own fields and redeclares a shared one only for its own default (`redeclare`)."""

    out: str = arg("runs/run", "run folder")
    seed: int = arg(0, "seeds the training worlds and torch (networks, sampling)")
    resume: bool = arg(False, "continue the run in --out (its args.json, updated by the flags given now)")
    env: EnvConfig = arg(EnvConfig(), "the training env (flags --scenario, --n-robots, --params, ...)")
    learning_rate: float = arg(3e-4, "Adam step size")
    n_epochs: int = arg(5, "passes over each rollout")
    batch_size: int = arg(1024, "minibatch size (agent-steps)")
    net_arch: str = arg("64,64", "hidden layer sizes of the policy and value networks")
    eval_max_cycles: int = arg(6000, "step limit of evaluation episodes (the paper route takes 5,502)")
    tensorboard: bool = arg(True, "log the evaluations to --out/tensorboard when tensorboard is installed")
    progress: bool = arg(True, "show a progress bar")

    def check(self) -> None:
        """The shared fields' ranges (ValueError naming the flag); a trainer's `check` calls this
        and then checks its own fields."""
        from baselines.actor import parse_hidden

        require(self, ("seed",), lambda v: v >= 0, ">= 0")
        require(self, ("n_epochs", "batch_size", "eval_max_cycles"), lambda v: v >= 1, ">= 1")
        require(self, ("learning_rate",), lambda v: v > 0, "> 0")
        try:
            parse_hidden(self.net_arch)
        except ValueError as err:
            raise ValueError(f"--net-arch: {err}") from None


@dataclasses.dataclass
class PPOArgs(RunArgs):
    """PPO's hyperparameters beside the shared ones, as SB3 names them (CleanRL's `clip_coef`)."""

    gamma: float = arg(0.98, "discount (horizon about 5 s)")
    gae_lambda: float = arg(0.95, "GAE lambda")
    clip_range: float = arg(0.2, "PPO clip range")
    ent_coef: float = arg(0.0, "entropy bonus")

    def check(self) -> None:
        super().check()
        require(self, ("clip_range",), lambda v: v > 0, "> 0")
        require(self, ("ent_coef",), lambda v: v >= 0, ">= 0")
        require(self, ("gamma", "gae_lambda"), lambda v: 0 < v <= 1, "in (0, 1]")


@dataclasses.dataclass
class ActorArgs(RunArgs):
    """The actor trainers' (`train_imitation`, `train_mappo`: the batched engine, `baselines.actor`
    networks) validation on random-scenario episodes, picking checkpoints, and torch threads."""

    net_arch: str = redeclare(RunArgs, "net_arch", "256,256", "hidden layer sizes of the actor")
    eval_max_cycles: int = redeclare(RunArgs, "eval_max_cycles", 3000, "step limit of a validation episode")
    tensorboard: bool = redeclare(RunArgs, "tensorboard", True,
                                  "log the validations to --out/tensorboard when tensorboard is installed")
    eval_episodes: int = arg(8, "validation episodes (random scenario)")
    torch_threads: int = arg(1, "torch CPU threads (1 keeps runs bit-identical)")

    def check(self) -> None:
        super().check()
        require(self, ("eval_episodes", "torch_threads"), lambda v: v >= 1, ">= 1")


def require(args: Any, names: Sequence[str], test: Callable[[Any], bool], expected: str) -> None:
    """ValueError "--<name> must be <expected>, got <value>" for the first of `names` failing `test`."""
    for name in names:
        value = getattr(args, name)
        if not test(value):
            raise ValueError(f"--{name.replace('_', '-')} must be {expected}, got {value}")


def dataclass_parser(cls: type, description: str, env_defaults: EnvConfig,
                     types: dict[str, Callable[[str], Any]] | None = None) -> OneLineParser:
    """Flags for every field of the dataclass `cls` (bool as --x/--no-x; `types` overrides a
    field's argparse type) and the env's keys; absent flags stay absent (so a resumed run keeps
    its stored values).

    Not tyro (CleanRL's): on --resume the defaults are the run's args.json, known only once
    --out is parsed, and the env's keys are the flat flags the evaluation script shares
    (`cli.add_env_arguments`: --scenario, --params K1=2) where tyro nests them (--env.scenario);
    tyro would need a second parse and per-field settings for the same flags and messages."""
    ap = OneLineParser(description=description, argument_default=argparse.SUPPRESS)
    add_env_arguments(ap, env_defaults)
    kinds = {"int": int, "float": float, "str": str}
    for f in dataclasses.fields(cls):
        if f.name == "env":
            continue
        flag = "--" + f.name.replace("_", "-")
        help_ = f"{f.metadata['help']} (default: {f.default})"
        if f.type == "bool":
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, help=help_)
        else:
            kind = (types or {}).get(f.name) or kinds[f.type]
            ap.add_argument(flag, type=kind, choices=f.metadata.get("choices"), help=help_)
    return ap


def parse_run_args(cls: type, ap: OneLineParser, argv: Sequence[str] | None, fixed_on_resume: Sequence[str],
                   fixed_env: Sequence[str] | None = None) -> tuple[Any, dict[str, tuple]]:
    """Every trainer's arguments: the defaults of `cls`, or with --resume the run's args.json,
    updated by the flags given. Returns them and, on resume, what the flags change ({name: (old,
    new)}, env keys as "env.<key>"); a change to `fixed_on_resume` (and `RESUME_FIXED_EVERYWHERE`)
    or to the env keys `fixed_env` (None: the whole env) is refused in one line naming it."""
    given = vars(ap.parse_args(argv))
    env_given = env_overrides(given)
    given = {k: v for k, v in given.items() if not k.startswith("env_")}
    base, changes = cls(), {}
    try:
        if given.get("resume"):
            base = read_run_args(cls, Path(given.get("out", base.out)) / "args.json")
        args = dataclasses.replace(base, **given, env=env_config(base.env, env_given))
        if given.get("resume"):
            changes = changed_arguments(base, args)
            fixed = (*fixed_on_resume, *RESUME_FIXED_EVERYWHERE)
            refused = [k for k in changes if k in fixed or k.startswith("env.") and (
                fixed_env is None or k.removeprefix("env.") in fixed_env)]
            if refused:
                detail = ", ".join(f"{k} {changes[k][1]!r} (the run's: {changes[k][0]!r})" for k in refused)
                raise ValueError(f"cannot resume with another {detail}: it fixes the run's network, data, spaces "
                                 f"or the scale its evaluations compare on; start a new run in another --out")
        args.check()
    except ValueError as err:
        ap.error(str(err))
    return args, changes


def changed_arguments(old: Any, new: Any) -> dict[str, tuple]:
    """{name: (old, new)} for every argument (env keys as "env.<key>") that differs, --resume aside."""
    out = {}
    for f in dataclasses.fields(old):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if f.name == "env":
            a_env, b_env = a.to_dict(), b.to_dict()
            out.update({f"env.{k}": (a_env.get(k), b_env.get(k)) for k in sorted(a_env.keys() | b_env.keys())
                        if a_env.get(k) != b_env.get(k)})
        elif a != b and f.name != "resume":
            out[f.name] = (a, b)
    return out


#: What no resume may change, in every actor trainer: what validations are measured on (so the
#: best-actor choice compares like with like). The env is fixed whole, too (`parse_run_args`).
RESUME_FIXED_EVERYWHERE = ("eval_episodes", "eval_max_cycles", "reward")
#: A run folder's lock file: held (flock) by the process writing the folder.
LOCK = ".lock"
_HELD_LOCKS: list[Any] = []


def lock_run_folder(out: Path) -> str | None:
    """Take `out`'s lock until `release_run_folders` or this process ends (however it ends);
    returns None, or who holds it when another writer does."""
    import fcntl
    import os

    out.mkdir(parents=True, exist_ok=True)
    handle = open(out / LOCK, "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        return holder
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()}\n")
    handle.flush()
    _HELD_LOCKS.append(handle)
    return None


def release_run_folders() -> None:
    """Release every run-folder lock this process holds (a trainer's main returns)."""
    while _HELD_LOCKS:
        _HELD_LOCKS.pop().close()


def run_trainer(main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None, prog: str) -> int:
    """`main(argv)` of an actor trainer, as a command: Ctrl-C and SIGTERM end it with one line
    (exit 130) saying how to go on from what it kept — its last checkpoint, if it wrote one —
    and the run folder's lock is released however it ends (also when called from a program)."""
    import sys

    try:
        with sigterm_as_ctrl_c():
            return main(argv)
    except KeyboardInterrupt:
        folders = [Path(handle.name).parent for handle in _HELD_LOCKS]
        if folders and (folders[-1] / "checkpoint.pt").is_file():
            hint = f"rerun with --resume to continue {str(folders[-1])!r} from its last checkpoint"
        elif folders:
            hint = f"{str(folders[-1])!r} has no checkpoint yet: start the run again (without --resume)"
        else:
            hint = "nothing was written"
        print(f"{prog}: interrupted; {hint}", file=sys.stderr)
        return 130
    finally:
        release_run_folders()


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Ctrl-C (or SIGTERM) inside the block takes effect at its end: the records of a step of
    training (actor files, evaluations.csv, the learning curve, checkpoint.pt) are written
    together, and an interrupt is never left to a library mid-drawing, which may turn it into
    an error of its own. Outside the main thread, the block runs as it is."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    handlers = {sig: signal.signal(sig, lambda signum, frame: pending.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    if pending:
        raise KeyboardInterrupt


def start_run_folder(ap: OneLineParser, args: Any, checkpoints: Sequence[str] = ("checkpoint.pt",)) -> Path:
    """The run folder `args.out` of every trainer, locked against a second writer: a new run is
    refused where a file of `checkpoints` (glob patterns: the trainer's checkpoints) exists, a
    resumed one needs one (one-line errors). A folder whose run was killed before its first
    checkpoint (records but no checkpoint) can start afresh: those records move to
    `killed-before-checkpoint-<n>/`, nothing is deleted. Returns the folder; args.json is
    written by `accept_run_args` once the script's own checks pass."""
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        ap.error(f"--out {str(out)!r} is a file, not a folder")
    try:
        holder = lock_run_folder(out)
    except OSError as err:
        ap.error(f"--out {str(out)!r} cannot be written: {err.strerror or err}")
    if holder is not None:
        ap.error(f"{str(out)!r} is being written by another run ({holder}); wait for it or choose another --out")
    found = any(any(out.glob(pattern)) for pattern in checkpoints)
    if not args.resume and found:
        ap.error(f"{str(out)!r} already holds a run: pass --resume to continue it or choose another --out")
    if args.resume and not found:
        hint = " (its run was killed before its first checkpoint: start it again without --resume)" \
            if (out / "args.json").exists() else ""
        ap.error(f"--resume: no {' or '.join(checkpoints)} in {str(out)!r}{hint}")
    if not args.resume:
        stale = [p for p in out.iterdir() if p.name != LOCK and not p.name.startswith("killed-before-checkpoint-")]
        if stale:
            k = 0
            while (out / f"killed-before-checkpoint-{k}").exists():
                k += 1
            keep = out / f"killed-before-checkpoint-{k}"
            keep.mkdir()
            for p in stale:
                p.rename(keep / p.name)
    return out


def read_checkpoint(path: Path, keys: Sequence[str]) -> dict[str, Any]:
    """A trainer's checkpoint.pt, checked whole before anything is restored from it: an
    intact torch file (`baselines.actor.read_torch_file`: CRC, size) holding a dict with
    `keys` whose tensors and numbers are all finite. ValueError (one line, naming the file)
    otherwise: a damaged checkpoint is refused, never resumed into NaN weights."""
    from baselines.actor import check_finite, read_torch_file

    try:
        state = read_torch_file(path)
        if not isinstance(state, dict) or set(keys) - set(state):
            found = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"it holds {found}, not the {sorted(keys)} of this script's checkpoints")
        check_finite(state)
    except (ValueError, KeyError, TypeError, RuntimeError, EOFError, OSError) as err:
        message = first_line(err)
        raise ValueError(f"--resume: {str(path)!r} cannot be resumed from: {message}; start the run again "
                         f"in another --out") from None
    return state


def restore_state(module: Any, state: Any, path: Path, name: str) -> None:
    """`module.load_state_dict(state)` (a network or an optimizer), its mismatch one line."""
    try:
        module.load_state_dict(state)
    except (RuntimeError, ValueError, KeyError, TypeError) as err:
        message = first_line(err)
        raise ValueError(f"--resume: the {name} in {str(path)!r} does not fit this run: {message}") from None


def accept_run_args(out: Path, args: Any) -> None:
    """Write the run's args.json: after every check of a new or resumed run has passed, so a
    refused resume leaves the record as it was."""
    atomic_write(Path(out) / "args.json", args_json(args))


def read_run_args(cls: type, path: Path) -> Any:
    if not path.is_file():
        raise ValueError(f"--resume: {str(path)!r} does not exist (no run to resume in --out)")
    try:
        stored = json.loads(path.read_text())
        if isinstance(stored, dict):  # an older run's names, and the values it had of newer fields
            renamed = getattr(cls, "RENAMED_FIELDS", {})
            stored = {**getattr(cls, "ADDED_FIELDS", {}), **{renamed.get(k, k): v for k, v in stored.items()}}
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown, missing = sorted(set(stored) - set(fields)), sorted(set(fields) - set(stored))
        if unknown or missing:
            raise ValueError(f"unknown keys {unknown}" if unknown else f"missing keys {missing}")
        tuples = {k: tuple(v) for k, v in stored.items() if isinstance(fields[k].default, tuple)}  # JSON has lists
        return cls(**{**stored, **tuples, "env": EnvConfig.from_dict(stored["env"])})
    except (ValueError, TypeError, AttributeError) as err:
        raise ValueError(f"--resume: {str(path)!r} is not a readable args.json of this script: {err}") from None


def args_json(args: Any) -> str:
    data = {f.name: getattr(args, f.name) for f in dataclasses.fields(args)}
    return json.dumps({**data, "env": args.env.to_dict()}, indent=2) + "\n"


# --- validation --------------------------------------------------------------------------------


def validation_env(train_env: EnvConfig, max_cycles: int) -> EnvConfig:
    """The validation episodes' env: the training env's N, parameters and formation on the random
    scenario, with `max_cycles` steps at most."""
    return train_env.replace(scenario="random", max_cycles=max_cycles)


def validation_seeds(n_episodes: int) -> range:
    """The seeds of `n_episodes` validation episodes (from `VALIDATION_SEED_BASE`)."""
    return range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + n_episodes)


class RunRecords:
    """evaluations.csv and learning_curve.png of a run folder: one row per validation."""

    def __init__(self, out: Path, title: str, references: dict[str, dict[str, float]], resume: bool, upto: float,
                 tensorboard: bool = False) -> None:
        self.out, self.title, self.references = Path(out), title, references
        rows = read_evaluations(self.out / EVALUATIONS) if resume else []
        self.rows = [r for r in rows if r["timesteps"] <= upto]
        self.scalars = TensorBoardScalars(self.out, tensorboard)

    def add(self, row: dict[str, float]) -> None:
        self.rows.append(row)
        write_evaluations(self.out / EVALUATIONS, self.rows)
        figures.learning_curve(self.rows, self.out / CURVE, self.references, title=self.title, label="actor")
        self.scalars.add(row)

    def best(self, key: str = "i_max_mean") -> dict[str, float] | None:
        """The row with the smallest `key` among those with no contact and no lost step (any
        row if none is clean)."""
        clean = [r for r in self.rows if r["collisions_total"] == 0 and r["lost_steps"] == 0]
        pool = clean or self.rows
        return min(pool, key=lambda r: r[key]) if pool else None


def write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write(Path(path), json.dumps(data, indent=2) + "\n")
