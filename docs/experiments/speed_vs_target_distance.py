"""Forward speed of a policy against its distance to the target, on obstacle-free layouts.

    python docs/experiments/speed_vs_target_distance.py CHECKPOINT [CHECKPOINT ...] [--csv OUT]

Plays 128 layouts of the ``free`` scenario (SPEC §4 geometry, no obstacles; generator seed 0,
env seed 0) with each checkpoint's deployed actor and prints the mean forward speed (m/s) per
band of the (true) robot-target distance ``D_RT`` (m), leaving out the first 30 control steps
(the start transient). The path tests steer toward a waypoint 3-13 m ahead (SPEC §6), so their
speed is the actor's speed at small ``D_RT``: near the goal, in training terms.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from rows_io import print_and_save

from deepsea_rl.evaluation import rollout
from deepsea_rl.policies import load_policy
from deepsea_rl.scenarios import sample_layouts

BANDS = (0, 5, 10, 15, 20, 30, 50, 80, 110)


def speeds(path: str, n: int = 128) -> dict[str, float]:
    """Mean speed per ``D_RT`` band (``"lo-hi"`` in m) for the policy in ``path``."""
    policy = load_policy({"name": "checkpoint", "path": path})
    layout = sample_layouts("free", n, torch.Generator().manual_seed(0))
    with torch.no_grad():
        steps = rollout(policy, layout, seed=0)
    mask = steps["valid"].clone()
    mask[:, :30] = False
    dist, speed = steps["target_distance"][mask], steps["speed"][mask]
    out = {}
    for lo, hi in zip(BANDS[:-1], BANDS[1:], strict=True):
        band = (dist >= lo) & (dist < hi)
        out[f"{lo}-{hi}"] = round(float(speed[band].mean()), 3) if band.any() else float("nan")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--csv", type=Path, default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = [{"checkpoint": c, **speeds(c)} for c in args.checkpoints]
    print_and_save(rows, args.csv)


if __name__ == "__main__":
    main()
