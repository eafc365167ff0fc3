"""Learning-rate (and Polyak-rate) schedules over a run's env frames.

``algo.lr_schedule`` names the shape of a factor ``f(t)`` in ``[final, 1]`` over the env frames
``t`` of ``train.frames``; the optimizers' learning rates are ``algo.actor_lr * f`` and
``algo.critic_lr * f`` and, with ``algo.schedule_tau``, the target networks' Polyak rate is
``algo.tau * f``. ``constant`` is ``f = 1`` (fixed rates, as in Table 4 and
``algo=td3_paper``); the project default (``conf/algo/td3.yaml``) is ``cosine`` to 0.1.
"""

from __future__ import annotations

import math

LR_SCHEDULES = ("constant", "linear", "cosine")


def schedule_factor(kind: str, frames: int, total_frames: int, final_factor: float) -> float:
    """Multiplier of the base rates after ``frames`` of ``total_frames`` env frames.

    ``linear``: ``1 → final_factor`` in a straight line; ``cosine``: half a cosine from 1 to
    ``final_factor``; both hold ``final_factor`` after ``total_frames``. ``constant``: 1.
    """
    if kind not in LR_SCHEDULES:
        raise ValueError(f"algo.lr_schedule must be one of {LR_SCHEDULES}, got {kind!r}")
    if kind == "constant":
        return 1.0
    if total_frames <= 0:
        raise ValueError(f"a {kind} schedule needs total_frames > 0, got {total_frames!r}")
    p = min(max(frames / total_frames, 0.0), 1.0)
    if kind == "linear":
        return 1.0 - (1.0 - final_factor) * p
    return final_factor + (1.0 - final_factor) * 0.5 * (1.0 + math.cos(math.pi * p))
