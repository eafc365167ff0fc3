"""What a faster approach to the target is worth under Eq. 15, per discount γ (no simulation).

    python docs/experiments/goal_vs_stream.py [--gammas 0.95 0.97 0.98 0.99]

A one-dimensional model of the last metres before the target: the robot is ``d`` m from the
goal radius, heads straight at it (``r_TF = 1``, no obstacle, no slip) and holds a forward
speed ``V`` (m/s), so it covers ``V · T_c`` m per control step (``T_c = 0.5`` s). Each step
before the goal pays Eq. 15, ``(ε1 · 1 + ε2 · K2 · (V − v_min)) / (ε1 + ε2)``; the step that
reaches the goal pays ``goal_reward`` (+60) and ends the episode. The discounted return

    Q(d, V) = sum_{k < n-1} γ^k r(V)  +  γ^(n-1) · goal_reward,    n = ceil(d / (V · T_c))

is printed for full command (0.84 m/s, SPEC §1.4) against 0.75 m/s, at the distances that the
path protocols keep the target at (their waypoint is 3-13 m ahead, SPEC §6) and farther out.

The stream of step rewards is worth up to ``r(V) / (1 − γ)``: 89 at γ = 0.99, more than the
goal bonus. Near the goal, arriving sooner then buys almost nothing (and at γ = 0.99 ``Q``
even rises with the distance left), so the critic's speed preference there is small against
its noise. Weights and constants come from :class:`deepsea_rl.config.RewardConfig`, the step reward
from the env's own :func:`deepsea_rl.rewards.step_reward`.
"""

from __future__ import annotations

import argparse
import math

import torch

from deepsea_rl import rewards
from deepsea_rl.config import RewardConfig, RobotParams

FULL_SPEED = 0.84  # m/s, full command on all four tracks (SPEC §1.4 envelope, measured)
SLOW_SPEED = 0.75  # m/s, a typical slow learned actor on the paths
DISTANCES = (2.0, 5.0, 10.0, 30.0, 80.0)  # m to the goal radius


def step_reward(speed: float, rw: RewardConfig) -> float:
    """Eq. 15 (:func:`deepsea_rl.rewards.step_reward`) on a straight approach: heading error 0,
    no obstacle in range, no slip, not yet at the goal."""
    one = torch.ones(1, dtype=torch.float64)
    no = torch.zeros(1, dtype=torch.bool)
    out = rewards.step_reward(
        phi_rt=0.0 * one,
        d_rt=math.inf * one,
        d_ro=math.inf * one,
        speed=speed * one,
        slip=torch.zeros(1, 4, dtype=torch.float64),
        timeout=no,
        at_final_target=no,
        cfg=rw,
        collision_radius=0.0,
        safety_radius=0.0,
    )
    return float(out["reward"])


def approach_value(d: float, speed: float, gamma: float, rw: RewardConfig, dt: float) -> float:
    """Discounted return of driving ``d`` m at ``speed`` m/s into the goal (the model above)."""
    n = max(1, math.ceil(d / (speed * dt)))
    r = step_reward(speed, rw)
    return r * (1.0 - gamma ** (n - 1)) / (1.0 - gamma) + gamma ** (n - 1) * rw.goal_reward


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gammas", type=float, nargs="+", default=[0.95, 0.97, 0.98, 0.99])
    args = parser.parse_args()
    rw = RewardConfig()
    dt = RobotParams().control_dt
    head = " | ".join(f"{d:g} m" for d in DISTANCES)
    print(f"Q({FULL_SPEED}) - Q({SLOW_SPEED}) [Q({FULL_SPEED})] at the distance to the goal")
    print(f"gamma | stream r/(1-gamma) | {head}")
    for gamma in args.gammas:
        if not 0.0 < gamma < 1.0:
            raise SystemExit(f"--gammas: every gamma must be in (0, 1), got {gamma}")
        cells = []
        for d in DISTANCES:
            fast = approach_value(d, FULL_SPEED, gamma, rw, dt)
            slow = approach_value(d, SLOW_SPEED, gamma, rw, dt)
            cells.append(f"{fast - slow:+.2f} [{fast:.1f}]")
        stream = step_reward(FULL_SPEED, rw) / (1.0 - gamma)
        print(f"{gamma:g} | {stream:.1f} | " + " | ".join(cells))


if __name__ == "__main__":
    main()
