"""Mutation testing of listed mutants: each plausible one-line bug is applied alone to a copy
of the source, the tests that protect that code run, and the mutant is killed when they fail.

    python scripts/mutants.py                     # every mutant listed in scripts/mutants.toml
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
import tomllib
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


#: The listed mutants, data beside this script: one table each, in the order they run.
MUTANT_LIST = ROOT / "scripts" / "mutants.toml"


def load_mutants(path: Path = MUTANT_LIST) -> list[Mutant]:
    """The mutants of `path`; a mutant's `tests` may name one of its `[selections]`."""
    data = tomllib.loads(path.read_text())
    selections = data.get("selections", {})
    mutants = []
    for k, entry in enumerate(data.get("mutant", [])):
        try:
            mutants.append(Mutant(**{**entry, "tests": selections.get(entry["tests"], entry["tests"])}))
        except (KeyError, TypeError) as err:
            raise SystemExit(f"{path}: mutant {k + 1} needs module, original, mutant, tests and why "
                             f"(and may have equivalent): {err}") from None
    return mutants


MUTANTS = load_mutants()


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
