"""Share of DTE training steps on which the observation detects an obstacle.

    python docs/experiments/detected_share.py CHECKPOINT [CHECKPOINT ...] [--steps 3000]

Plays the checkpoint's deterministic actor (as deployed) in 64 batched DTE training envs
(env seed 123, no test set) for ``--steps`` control steps and counts the rows whose
observation has ``D_RO`` below the 30 m detection radius
(:func:`deepsea_rl.td3_parts.no_obstacle_detected`), the rows that
``algo.exploration_env_scales_scope=obstacle_free`` explores with the plain sigma.
"""

from __future__ import annotations

import argparse

import torch

from deepsea_rl.checkpoint import load_actor
from deepsea_rl.env import MiningEnv
from deepsea_rl.td3_parts import no_obstacle_detected


def detected_share(checkpoint: str, steps: int, num_envs: int = 64, seed: int = 123) -> float:
    """Fraction of ``steps × num_envs`` observations that detect an obstacle."""
    actor = load_actor(checkpoint)
    env = MiningEnv({"num_envs": num_envs, "scenario": "dte"}, seed=seed)
    td = env.reset()
    free = 0
    with torch.no_grad():
        for _ in range(steps):
            free += int(no_obstacle_detected(td["observation"]).sum())
            _, td = env.step_and_maybe_reset(actor(td))
    return 1.0 - free / (steps * num_envs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for ckpt in args.checkpoints:
        print(f"{ckpt}: obstacle detected on {detected_share(ckpt, args.steps):.3f} of the steps")


if __name__ == "__main__":
    main()
