"""Two trained actors as one controller: one drives while an obstacle is detected, the other off
obstacles (a post-hoc probe, not a deployment mode of the package).

    python docs/experiments/composite_posthoc.py OBSTACLE_CHECKPOINT PATH_CHECKPOINT OUT_DIR

Each checkpoint is loaded as ``evaluate.py`` loads it (its deployed actor, with the
``train.deploy_mirror`` / ``train.deploy_throttle`` transforms it was saved with). The
composite acts as ``a = where(D_RO at the detection radius, π_path(s), π_obstacle(s))``: the
same switch (:func:`deepsea_rl.td3_parts.no_obstacle_detected`) at which the deployed
transforms of the default already change the actor. Every ``evaluate.py`` protocol then runs
on it (500 trials, seed 0, no figures or rollouts) into ``OUT_DIR``.
``docs/experiments/composite_bound.py`` says on which pairs this could meet more targets.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from deploy_variant_posthoc import evaluate_on_test_set, inner_module
from torch import nn

from deepsea_rl.policies import load_policy
from deepsea_rl.td3_parts import no_obstacle_detected


class DetectionSwitch(nn.Module):
    """``obstacle_net(x)`` on rows that detect an obstacle, ``path_net(x)`` on the others."""

    def __init__(self, obstacle_net: nn.Module, path_net: nn.Module) -> None:
        super().__init__()
        self.obstacle_net, self.path_net = obstacle_net, path_net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(no_obstacle_detected(x), self.path_net(x), self.obstacle_net(x))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("obstacle_checkpoint", type=Path)
    p.add_argument("path_checkpoint", type=Path)
    p.add_argument("out", type=Path)
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = load_policy({"name": "checkpoint", "path": str(args.obstacle_checkpoint)})
    other = load_policy({"name": "checkpoint", "path": str(args.path_checkpoint)})
    inner = inner_module(policy)
    inner.module = DetectionSwitch(inner.module, inner_module(other).module)
    evaluate_on_test_set(policy, args.obstacle_checkpoint, args.out)


if __name__ == "__main__":
    main()
