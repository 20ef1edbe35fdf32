#!/usr/bin/env python
"""Join two or more actor files (seeds of one recipe) into one actor that acts by the mean of
their logits: still one decentralised network reading one robot's own observation, saved in the
actor file format, so every command and `make_policy("actor:PATH")` takes it.

    python scripts/ensemble_actors.py --out runs/ensemble/actor.pt runs/s0/actor.pt runs/s1/actor.pt runs/s2/actor.pt
    python scripts/evaluate_baselines.py --actor runs/ensemble/actor.pt

The members must have the same observation size and layer sizes and be trained for the same
team (`n_robots`, or the same team sizes); the file's meta names them, and its timesteps and
wall time are their sums (what the ensemble cost to train).
"""

from __future__ import annotations

import sys
from pathlib import Path

#: What the members' files must agree on (their meta), to act in the same envs.
SHARED_META = ("n_robots", "team_sizes")


def ensemble_meta(paths: list[str], metas: list[dict]) -> dict:
    """The ensemble file's meta, or ValueError naming the first member that differs."""
    for key in SHARED_META:
        for path, meta in zip(paths[1:], metas[1:]):
            if meta.get(key) != metas[0].get(key):
                raise ValueError(f"{path!r} has {key} {meta.get(key)!r}, {paths[0]!r} has {metas[0].get(key)!r}: "
                                 f"the members must be trained for the same team")
    teachers = sorted({str(m.get("teacher")) for m in metas if m.get("teacher") is not None})
    return {"script": "ensemble_actors.py", "members": paths,
            **{key: metas[0][key] for key in SHARED_META if key in metas[0]},
            **({"teacher": teachers[0]} if len(teachers) == 1 else {"teachers": teachers}),
            "timesteps": sum(float(m.get("timesteps", 0)) for m in metas),
            "wall_time_s": sum(float(m.get("wall_time_s", 0)) for m in metas)}


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.cli import OneLineParser

    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("members", nargs="+", help="two or more actor files (.pt)")
    ap.add_argument("--out", type=Path, required=True, help="the ensemble's actor file (.pt)")
    ap.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    args = ap.parse_args(argv)
    from baselines.actor import ensemble_actor, load_actor, save_actor

    try:
        if len(args.members) < 2:
            raise ValueError(f"an ensemble needs two or more actor files, got {len(args.members)}")
        if len(set(map(str, map(Path, args.members)))) != len(args.members):
            raise ValueError(f"an actor file is named twice in {args.members}")
        if any(Path(m).resolve() == args.out.resolve() for m in args.members):
            raise ValueError(f"--out {str(args.out)!r} is one of the members")
        if args.out.exists() and not args.overwrite:
            raise ValueError(f"--out {str(args.out)!r} exists; pass --overwrite to replace it")
        loaded = [load_actor(m) for m in args.members]
        meta = ensemble_meta(list(args.members), [data.get("meta", {}) for _, data in loaded])
        network, hidden = ensemble_actor([actor for actor, _ in loaded])
    except ValueError as err:
        ap.error(str(err))
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        save_actor(args.out, network, hidden, meta)
    except OSError as err:  # a folder that cannot be made or written: one line, as the trainers say it
        ap.error(f"--out {str(args.out)!r} cannot be written: {err.strerror or err}")
    print(f"wrote {args.out}: the mean of {len(args.members)} actors' logits (hidden {','.join(map(str, hidden))})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
