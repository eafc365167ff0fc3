"""Reward terms of Eqs. 11-14 and the case order of Eq. 15 on constructed states."""

from __future__ import annotations

import math

import pytest
import torch

from deepsea_rl.config import RewardConfig
from deepsea_rl.rewards import (
    heading_reward,
    obstacle_reward,
    slip_reward,
    speed_reward,
    step_reward,
)

CFG = RewardConfig()
R_EFF, SAFE = 3.355, 6.355


def t(*values):
    return torch.tensor(values, dtype=torch.float32)


def test_heading_reward():
    """r_TF = exp(-5 φ²) inside ±π/2 (0.3 → e^-0.45), -1 beyond."""
    r = heading_reward(t(0.0, 0.3, -0.3, math.pi / 2, math.pi / 2 + 0.01, -3.0), CFG.k1)
    expected = [1.0, math.exp(-0.45), math.exp(-0.45), math.exp(-5 * (math.pi / 2) ** 2), -1, -1]
    assert r.tolist() == pytest.approx(expected, rel=1e-5)


def test_obstacle_reward():
    """r_OA = -1 strictly inside R_eff + D_safe, 0 at or beyond it."""
    r = obstacle_reward(t(0.0, SAFE - 1e-3, SAFE, 30.0), SAFE)
    assert r.tolist() == [-1.0, -1.0, 0.0, 0.0]


def test_speed_reward():
    """r_V = 2 (V - 0.5) from 0.5 m/s (0 at 0.5, 1 at 1.0), -1 below."""
    r = speed_reward(t(0.49, 0.5, 0.84, 1.0), CFG.k2, CFG.v_min)
    assert r.tolist() == pytest.approx([-1.0, 0.0, 0.68, 1.0])


def test_slip_reward():
    """r_Slip = -1 when the largest slip exceeds 0.5, else 0 (0.5 itself is allowed)."""
    slip = torch.tensor([[0.1, 0.2, 0.5, 0.0], [0.0, 0.0, 0.0, 0.51], [-0.9, 0, 0, 0]])
    assert slip_reward(slip, CFG.slip_limit).tolist() == [0.0, -1.0, 0.0]


def outcome(**kw):
    """Step outcome of one robot with defaults: on target line, far from goal and obstacles."""
    args = dict(
        phi_rt=0.0, d_rt=50.0, d_ro=30.0, speed=0.84, slip=[0.04] * 4, timeout=False, final=True
    )
    args.update(kw)
    return step_reward(
        t(args["phi_rt"]),
        t(args["d_rt"]),
        t(args["d_ro"]),
        t(args["speed"]),
        torch.tensor([args["slip"]]),
        torch.tensor([args["timeout"]]),
        torch.tensor([args["final"]]),
        CFG,
        R_EFF,
        SAFE,
    )


def test_shaped_reward_case_4():
    """Case 4: (2·1 + 1·0.68 + 3·0 + 1·0) / 3 on the line at 0.84 m/s."""
    out = outcome()
    assert out["reward"].item() == pytest.approx((2 * 1 + 0.68) / 3, rel=1e-6)


def test_shaped_reward_all_penalties():
    """Case 4 with every penalty: (2·(-1) + (-1) + 3·(-1) + (-1)) / 3 = -7/3."""
    out = outcome(phi_rt=2.0, speed=0.1, d_ro=4.0, slip=[0.0, 0.0, 0.0, 0.9])
    assert out["reward"].item() == pytest.approx(-7 / 3)


def test_goal_reward():
    """Case 2: D_RT <= L/2 at the final target gives +60 and the goal event."""
    out = outcome(d_rt=3.0)
    assert out["reward"].item() == 60.0 and out["goal"].item() and not out["collision"].item()


def test_intermediate_waypoint_is_not_a_goal():
    """Reaching a non-final waypoint gives the shaped reward, not +60."""
    out = outcome(d_rt=1.0, final=False)
    assert not out["goal"].item() and out["reward"].item() == pytest.approx((2 + 0.68) / 3)


def test_collision_reward():
    """Case 3: D_RO <= R_eff gives -120 and the collision event."""
    out = outcome(d_ro=R_EFF)
    assert out["reward"].item() == -120.0 and out["collision"].item()


def test_timeout_beats_goal_beats_collision():
    """Case order: timeout (-5) over goal (+60) over collision (-120)."""
    both = outcome(d_rt=1.0, d_ro=1.0)
    assert both["reward"].item() == 60.0 and both["goal"].item() and not both["collision"].item()
    all3 = outcome(d_rt=1.0, d_ro=1.0, timeout=True)
    assert all3["reward"].item() == -5.0
    assert all3["timeout"].item() and not all3["goal"].item() and not all3["collision"].item()
    coll = outcome(d_ro=1.0, timeout=True)
    assert coll["reward"].item() == -5.0 and not coll["collision"].item()


def test_custom_weights_change_the_sum():
    """Weights come from RewardConfig: ε1 = 4 changes case 4 to (4 + 0.68) / 5."""
    cfg = RewardConfig(eps1=4.0)
    out = step_reward(
        t(0.0),
        t(50.0),
        t(30.0),
        t(0.84),
        torch.full((1, 4), 0.04),
        torch.tensor([False]),
        torch.tensor([True]),
        cfg,
        R_EFF,
        SAFE,
    )
    assert out["reward"].item() == pytest.approx((4 + 0.68) / 5, rel=1e-6)


@pytest.mark.parametrize("field", ["eps1", "eps3", "k1", "goal_radius"])
def test_negative_weights_are_rejected(field):
    """Negative reward weights or radii raise a ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        RewardConfig(**{field: -1.0})
