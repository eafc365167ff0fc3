"""Mean track commands of a policy on the straight path: is it driving all four tracks?

    python docs/experiments/actions.py <checkpoint or run dir> [...]

Runs 20 straight-path trials (``deepsea_rl.evaluation.run_protocol``, seed 0) and prints the
mean action (L1, L2, R1, R2) and forward speed (m/s) over control steps 40-200 (after the start
transient), and the completion rate.
"""

from __future__ import annotations

import sys

import torch

from deepsea_rl.evaluation import EvalSettings, run_protocol
from deepsea_rl.policies import load_policy


def main(paths: list[str]) -> None:
    torch.set_num_threads(1)
    for path in paths:
        res = run_protocol("straight", load_policy(path), EvalSettings(trials=20))
        steps = res.steps
        valid = steps["valid"][:, 40:200]
        action = steps["action"][:, 40:200][valid].mean(0)
        speed = steps["speed"][:, 40:200][valid].mean()
        print(
            f"{path}: mean action (L1, L2, R1, R2) = {[round(x, 2) for x in action.tolist()]}, "
            f"speed {float(speed):.3f} m/s, completion {res.summary.get('completion_rate')}"
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
