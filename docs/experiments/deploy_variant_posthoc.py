"""Evaluate a checkpoint's deployed actor changed at deployment in one of four ways (probes).

    python docs/experiments/deploy_variant_posthoc.py swap CHECKPOINT OUT_DIR
    python docs/experiments/deploy_variant_posthoc.py bend CHECKPOINT OUT_DIR --bearing 0.3 0.6
    python docs/experiments/deploy_variant_posthoc.py throttle CHECKPOINT OUT_DIR
    python docs/experiments/deploy_variant_posthoc.py throttle_sides CHECKPOINT OUT_DIR
    python docs/experiments/deploy_variant_posthoc.py throttle_mean CHECKPOINT OUT_DIR
    python docs/experiments/deploy_variant_posthoc.py throttle_mean_gated CK OUT --bearing 0.1 0.3

``swap``: the front and rear track of a side are interchangeable in the model
(``deepsea_rl.td3_parts.swap_tracks_observation``), so ``π'(s) = (π(s) + T π(T s)) / 2``
(``T``: swap the two tracks of each side, in the observation's slips and in the action) is
as valid a controller as ``π``, and it drives both tracks of a side alike. The checkpoint's
deployed actor (its ``train.deploy_mirror`` included) is wrapped that way.

``bend`` (a checkpoint deployed with ``deploy_mirror=obstacle_free``): the mirror mean is
faded out as the bearing to the target grows, ``π' = f + w (π - f)`` with
``w = clip((hi - |φ_RT|) / (hi - lo), 0, 1)`` (``--bearing lo hi``, rad; ``φ_RT`` as observed),
so the actor turns as ``f`` in sharp bends and keeps the mirror on straight stretches.

``throttle``: while no obstacle is detected, all four track actions are raised by the same
amount until the largest is 1, ``a' = a + (1 - max_k a_k)``: the same differential wheel
command (so about the same yaw rate), the highest forward speed that keeps it; with an
obstacle in range the action is unchanged. ``throttle_sides`` first gives both tracks of a
side the faster one's action (``max(a_L1, a_L2)``, ``max(a_R1, a_R2)``), then shifts as
``throttle`` does: the slower track of a side no longer holds the speed down.
``throttle_mean`` gives both tracks of a side their mean action instead (the sum per side, and
so the differential between the sides, is kept), then shifts as ``throttle`` does;
``throttle_mean_gated`` balances only by the weight ``w`` of ``bend`` (``a_bal = a + w (mean
- a)``, full where ``|φ_RT| <= lo``, none beyond ``hi``), so the actor keeps its per-track
steering in bends: with ``--bearing 0.1 0.3`` on a ``deploy_throttle=true`` checkpoint it is
the actor of ``train.deploy_throttle=balanced`` (``evaluate.py deploy_throttle=balanced``),
up to float rounding.

Every ``evaluate.py`` protocol then runs on it (500 trials, seed 0, no figures or rollouts)
into ``OUT_DIR``. ``throttle`` is now ``train.deploy_throttle`` (``evaluate.py
deploy_throttle=true`` gives the same actor); the others are not adopted
(docs/experiments.md, "Where the path speed goes" and "Fading the mirror out in bends").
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
from deepsea_rl.td3_parts import (
    ObstacleFreeMirror,
    ThrottleOffObstacles,
    bend_weight,
    check_bearing_band,
    no_obstacle_detected,
    swap_tracks_action,
    swap_tracks_observation,
    throttle_up,
)

ROOT = Path(__file__).resolve().parents[2]


class TrackSwapMean(nn.Module):
    """``x -> (net(x) + T net(T x)) / 2`` with ``T`` the front/rear track swap."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 0.5 * (self.net(x) + swap_tracks_action(self.net(swap_tracks_observation(x))))


def check_bearing(lo: float, hi: float) -> tuple[float, float]:
    """``(lo, hi)`` of ``--bearing`` (rad) if ``0 <= lo < hi``; else exit naming them."""
    try:
        return check_bearing_band((lo, hi), "--bearing")
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


class BendGate(nn.Module):
    """``f + w (mirror(f) - f)``, ``w`` falling from 1 to 0 as ``|φ_RT|`` goes ``lo -> hi``."""

    def __init__(self, mirrored: ObstacleFreeMirror, lo: float, hi: float) -> None:
        super().__init__()
        self.mirrored, (self.lo, self.hi) = mirrored, check_bearing(lo, hi)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a_m, a_f = self.mirrored(x), self.mirrored.net(x)
        return a_f + bend_weight(x, self.lo, self.hi) * (a_m - a_f)


class ThrottleUp(nn.Module):
    """``a + (1 - max_k a_k)`` on the rows that detect no obstacle, ``a`` elsewhere; with
    ``sides="max"`` (``"mean"``) each side's two tracks first take the larger (the mean) of
    their two actions. (``throttle_mean_gated`` is ``ThrottleOffObstacles(balance=...)``.)"""

    def __init__(self, net: nn.Module, sides: str | None = None) -> None:
        super().__init__()
        self.net, self.sides = net, sides

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.net(x)
        if not self.sides:
            return throttle_up(x, a)  # what train.deploy_throttle deploys
        per_side = a.unflatten(-1, (2, 2))  # order L1 L2 R1 R2
        per_side = per_side.amax(-1) if self.sides == "max" else per_side.mean(-1)
        left, right = per_side[..., 0:1], per_side[..., 1:2]
        balanced = torch.cat((left, left, right, right), dim=-1)
        up = throttle_up(x, balanced)
        return torch.where(no_obstacle_detected(x), up, a)


def inner_module(policy: nn.Module) -> TensorDictModule:
    """The policy's ``TensorDictModule`` (the deployed actor network)."""
    return next(m for m in policy.modules() if isinstance(m, TensorDictModule))


def evaluate_on_test_set(policy: nn.Module, checkpoint: Path, out: Path) -> None:
    """Every ``evaluate.py`` protocol on ``policy`` (500 trials, seed 0, no figures or
    rollouts) into ``out``; ``checkpoint`` is the file the policy came from (for the report)."""
    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "evaluate.yaml"), resolve=False)
    for key in ("defaults", "hydra"):
        cfg.pop(key, None)
    cfg.update(
        checkpoint=str(checkpoint),
        trials=500,
        seed=0,
        progress=False,
        figures=False,
        save_rollouts=False,
    )
    run_evaluation(cfg, out, policy=policy)
    print(f"{out}: done")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "variant",
        choices=(
            "swap",
            "bend",
            "throttle",
            "throttle_sides",
            "throttle_mean",
            "throttle_mean_gated",
        ),
    )
    p.add_argument("checkpoint", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--bearing", type=float, nargs=2, default=(0.3, 0.6), metavar=("LO", "HI"))
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = load_policy({"name": "checkpoint", "path": str(args.checkpoint)})
    inner = inner_module(policy)
    if args.variant == "swap":
        inner.module = TrackSwapMean(inner.module)
    elif args.variant == "throttle_mean_gated":  # the balanced mode's transform
        inner.module = ThrottleOffObstacles(inner.module, balance=check_bearing(*args.bearing))
    elif args.variant.startswith("throttle"):
        sides = {"throttle": None, "throttle_sides": "max"}.get(args.variant, "mean")
        inner.module = ThrottleUp(inner.module, sides=sides)
    else:
        seq = inner.module
        if not (isinstance(seq, nn.Sequential) and isinstance(seq[0], ObstacleFreeMirror)):
            raise SystemExit(f"{args.checkpoint}: bend needs an actor deployed as obstacle_free")
        seq[0] = BendGate(seq[0], *args.bearing)
    evaluate_on_test_set(policy, args.checkpoint, args.out)


if __name__ == "__main__":
    main()
