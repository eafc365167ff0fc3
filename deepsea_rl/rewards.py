"""Pure reward functions of Eqs. 11-15 (SPEC §3). Inputs are true (noise-free) quantities."""

from __future__ import annotations

import math

import torch

from deepsea_rl.config import RewardConfig

__all__ = [
    "heading_reward",
    "obstacle_reward",
    "speed_reward",
    "slip_reward",
    "StepOutcome",
    "step_reward",
]


def heading_reward(phi_rt: torch.Tensor, k1: float) -> torch.Tensor:
    """r_TF (Eq. 11): ``exp(-K1 φ_RT²)`` if ``|φ_RT| <= π/2`` else -1."""
    return torch.where(phi_rt.abs() <= math.pi / 2, torch.exp(-k1 * phi_rt * phi_rt), -1.0)


def obstacle_reward(d_ro: torch.Tensor, threshold: float) -> torch.Tensor:
    """r_OA (Eq. 12): -1 if ``D_RO < R_eff + D_safe`` (= ``threshold``, m) else 0."""
    return torch.where(d_ro < threshold, -1.0, 0.0).to(d_ro.dtype)


def speed_reward(speed: torch.Tensor, k2: float, v_min: float) -> torch.Tensor:
    """r_V (Eq. 13): ``K2 (V - v_min)`` if ``V >= v_min`` else -1 (V in m/s)."""
    return torch.where(speed >= v_min, k2 * (speed - v_min), -1.0)


def slip_reward(slip: torch.Tensor, limit: float) -> torch.Tensor:
    """r_Slip (Eq. 14): -1 if the largest of the four slips exceeds ``limit`` else 0."""
    return torch.where(slip.amax(dim=-1) > limit, -1.0, 0.0).to(slip.dtype)


class StepOutcome(dict):
    """Reward, per-term rewards and exclusive event flags of one step (all [B])."""


def step_reward(
    phi_rt: torch.Tensor,
    d_rt: torch.Tensor,
    d_ro: torch.Tensor,
    speed: torch.Tensor,
    slip: torch.Tensor,
    timeout: torch.Tensor,
    at_final_target: torch.Tensor,
    cfg: RewardConfig,
    collision_radius: float,
    safety_radius: float,
) -> StepOutcome:
    """Eq. 15, first matching case wins: timeout, goal, collision, shaped sum.

    Args:
        timeout: [B] bool, the step counter reached the budget.
        at_final_target: [B] bool, the current target is the last waypoint (a goal ends the
            episode only there; intermediate waypoints just switch the target).
        collision_radius: R_eff (m); safety_radius: R_eff + D_safe (m).

    Returns a :class:`StepOutcome` with ``reward``, ``r_tf``, ``r_v``, ``r_oa``, ``r_slip`` and the
    mutually exclusive events ``timeout``, ``goal``, ``collision``.
    """
    r_tf = heading_reward(phi_rt, cfg.k1)
    r_v = speed_reward(speed, cfg.k2, cfg.v_min)
    r_oa = obstacle_reward(d_ro, safety_radius)
    r_slip = slip_reward(slip, cfg.slip_limit)
    shaped = (cfg.eps1 * r_tf + cfg.eps2 * r_v + cfg.eps3 * r_oa + cfg.eps4 * r_slip) / (
        cfg.eps1 + cfg.eps2
    )
    goal = (d_rt <= cfg.goal_radius) & at_final_target & ~timeout
    collision = (d_ro <= collision_radius) & ~timeout & ~goal
    reward = torch.where(
        timeout,
        cfg.timeout_reward,
        torch.where(goal, cfg.goal_reward, torch.where(collision, cfg.collision_reward, shaped)),
    )
    return StepOutcome(
        reward=reward,
        r_tf=r_tf,
        r_v=r_v,
        r_oa=r_oa,
        r_slip=r_slip,
        timeout=timeout,
        goal=goal,
        collision=collision,
    )
