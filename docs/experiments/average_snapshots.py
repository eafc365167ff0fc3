"""Average the actor weights of several actor snapshots (post-hoc SWA) into one actor file.

    python docs/experiments/average_snapshots.py OUT.pt RUN/checkpoints/validation/*_online.pt

The inputs are the actor-only files that ``train.validation_snapshots=true`` writes; the output
has the same format (the first file's actor spec and config, the last file's frame count, no
validation record) and loads in ``evaluate.py checkpoint=OUT.pt``. Every input must hold an actor
of the same shape; a mismatch is refused by name.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


def average(files: list[Path]) -> dict:
    """The first snapshot with its actor replaced by the element-wise mean over ``files``."""
    if len(files) < 2:
        raise SystemExit("average_snapshots: give at least two snapshot files")
    snaps = [torch.load(f, weights_only=True, map_location="cpu") for f in files]
    for f, s in zip(files, snaps, strict=True):
        if not isinstance(s, dict) or "actor" not in s:
            raise SystemExit(f"average_snapshots: {f} is not an actor snapshot (no 'actor' entry)")
        if s["actor"].keys() != snaps[0]["actor"].keys() or any(
            s["actor"][k].shape != v.shape for k, v in snaps[0]["actor"].items()
        ):
            raise SystemExit(f"average_snapshots: {f} holds an actor of another shape")
    out = dict(snaps[0])
    keys = snaps[0]["actor"]
    out["actor"] = {k: torch.stack([s["actor"][k] for s in snaps]).mean(0) for k in keys}
    out["frames"] = snaps[-1].get("frames")
    out.pop("validation", None)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("snapshots", type=Path, nargs="+")
    args = p.parse_args()
    torch.save(average(args.snapshots), args.out)
    print(f"{args.out}: mean of {len(args.snapshots)} actors")


if __name__ == "__main__":
    main()
