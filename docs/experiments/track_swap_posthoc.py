"""Evaluate a checkpoint's deployed actor averaged over the front/rear track swap (a probe).

    python docs/experiments/track_swap_posthoc.py CHECKPOINT OUT_DIR

The front and rear track of a side are interchangeable in the model
(``deepsea_rl.td3_parts.swap_tracks_observation``), so ``π'(s) = (π(s) + T π(T s)) / 2``
(``T``: swap the two tracks of each side, in the observation's slips and in the action) is
as valid a controller as ``π``, and it drives both tracks of a side alike. The script wraps
the checkpoint's deployed actor (its ``train.deploy_mirror`` included) that way and runs every
``evaluate.py`` protocol on it (500 trials, seed 0, no figures or rollouts) into ``OUT_DIR``.
Not adopted (docs/experiments.md, "Averaging over the track swap").
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule
from torch import nn

from deepsea_rl.evaluation.run import run_evaluation
from deepsea_rl.policies import load_policy
from deepsea_rl.td3_parts import swap_tracks_action, swap_tracks_observation

ROOT = Path(__file__).resolve().parents[2]


class TrackSwapMean(nn.Module):
    """``x -> (net(x) + T net(T x)) / 2`` with ``T`` the front/rear track swap."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 0.5 * (self.net(x) + swap_tracks_action(self.net(swap_tracks_observation(x))))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("out", type=Path)
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = load_policy({"name": "checkpoint", "path": str(args.checkpoint)})
    inner = next(m for m in policy.modules() if isinstance(m, TensorDictModule))
    inner.module = TrackSwapMean(inner.module)
    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "evaluate.yaml"), resolve=False)
    for key in ("defaults", "hydra"):
        cfg.pop(key, None)
    cfg.update(
        checkpoint=str(args.checkpoint),
        trials=500,
        seed=0,
        progress=False,
        figures=False,
        save_rollouts=False,
    )
    run_evaluation(cfg, args.out, policy=policy)
    print(f"{args.out}: done")


if __name__ == "__main__":
    main()
