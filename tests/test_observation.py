"""Observation entries (Eqs. 5-9) against hand computations on constructed states."""

from __future__ import annotations

import math

import pytest
import torch

from deepsea_rl.observation import (
    build_observation,
    nearest_obstacle,
    relative_bearing,
    sensor_noise,
    wrap_angle,
)


def test_wrap_angle_values():
    """wrap maps 3π/2 → -π/2, -3π/2 → π/2, 2π + 0.1 → 0.1 and keeps ±0.5."""
    a = torch.tensor([1.5 * math.pi, -1.5 * math.pi, 2 * math.pi + 0.1, 0.5, -0.5])
    expected = torch.tensor([-0.5 * math.pi, 0.5 * math.pi, 0.1, 0.5, -0.5])
    torch.testing.assert_close(wrap_angle(a), expected, atol=1e-6, rtol=0)


def test_relative_bearing_3_4_5():
    """Robot at origin heading 0, target (3, 4): D = 5, φ = -atan2(4, 3) (target to the left)."""
    d, phi = relative_bearing(torch.zeros(1, 2), torch.zeros(1), torch.tensor([[3.0, 4.0]]))
    assert d.item() == pytest.approx(5.0)
    assert phi.item() == pytest.approx(-math.atan2(4, 3))


def test_relative_bearing_wraps_across_pi():
    """Heading π - 0.1 and bearing -π + 0.1 differ by -0.2 rad after wrapping, not 2π - 0.2."""
    heading = torch.tensor([math.pi - 0.1])
    target = torch.tensor([[math.cos(-math.pi + 0.1), math.sin(-math.pi + 0.1)]]) * 10
    _, phi = relative_bearing(torch.zeros(1, 2), heading, target)
    assert phi.item() == pytest.approx(-0.2, abs=1e-5)


def test_nearest_obstacle_by_surface_distance():
    """Surface distance picks the big far obstacle (18 - 12 = 6 m) over the small near one (8 m)."""
    obstacles = torch.tensor([[[10.0, 0.0, 2.0], [0.0, 18.0, 12.0], [3.0, 0.0, 1.0]]])
    mask = torch.tensor([[True, True, False]])  # the third (nearest) is masked out
    d, phi, idx = nearest_obstacle(
        torch.zeros(1, 2), torch.zeros(1), obstacles[..., :2], obstacles[..., 2], mask, 30.0
    )
    assert d.item() == pytest.approx(6.0)
    assert phi.item() == pytest.approx(-math.pi / 2)
    assert idx.item() == 1


def test_no_obstacle_detected_gives_30_m_and_half_pi():
    """Nothing inside the 30 m detection radius: D_RO = 30 m, φ_RO = π/2, index -1."""
    obstacles = torch.tensor([[[50.0, 0.0, 5.0]]])
    d, phi, idx = nearest_obstacle(
        torch.zeros(1, 2),
        torch.zeros(1),
        obstacles[..., :2],
        obstacles[..., 2],
        torch.tensor([[True]]),
        30.0,
    )
    assert (d.item(), phi.item(), idx.item()) == (30.0, pytest.approx(math.pi / 2), -1)


def test_no_obstacles_at_all():
    """A layout with zero obstacles also gives D_RO = 30 m and φ_RO = π/2."""
    d, phi, _ = nearest_obstacle(
        torch.zeros(2, 2),
        torch.zeros(2),
        torch.zeros(2, 0, 2),
        torch.zeros(2, 0),
        torch.zeros(2, 0, dtype=torch.bool),
        30.0,
    )
    assert d.tolist() == [30.0, 30.0]
    assert phi.tolist() == pytest.approx([math.pi / 2] * 2)


def test_build_observation_each_entry():
    """Eq. 9 normalisation of each of the 12 entries, including clipping."""
    obs = build_observation(
        d_rt=torch.tensor([60.0]),
        d_ro=torch.tensor([6.0]),
        phi_rt=torch.tensor([math.pi / 4]),
        phi_ro=torch.tensor([-math.pi / 2]),
        v_left=torch.tensor([0.8]),
        v_right=torch.tensor([1.2]),
        acc_x=torch.tensor([1.0]),
        acc_w=torch.tensor([-1.1]),
        slip=torch.tensor([[0.04, -0.2, 0.5, 1.0]]),
    )
    expected = [0.2, 6 / 15 - 1, 0.25, -0.5, 0.6, 1.0, 1.4 / 4.8, -0.5, 0.04, -0.2, 0.5, 1.0]
    assert obs.shape == (1, 12)
    assert obs[0].tolist() == pytest.approx(expected, abs=1e-6)


def test_build_observation_clips_far_target():
    """A target 150 m away saturates the first entry at 1 (not 2)."""
    obs = build_observation(
        *(torch.tensor([v]) for v in (150.0, 30.0, 0, 0, 0, 0, 0, 0)), slip=torch.zeros(1, 4)
    )
    assert obs[0, 0].item() == 1.0 and obs[0, 1].item() == 1.0
    assert obs[0, 4].item() == -1.0 and obs[0, 6].item() == pytest.approx(0.4 / 4.8)


def test_sensor_noise_is_clipped_normal():
    """Eq. 5 noise is bounded by μ, has zero mean and the clipped-normal spread."""
    gen = torch.Generator().manual_seed(0)
    z = sensor_noise((200_000,), 0.5, gen)
    assert z.abs().max().item() <= 0.5
    assert abs(z.mean().item()) < 0.005
    # E[clip(N,-1,1)^2] = P(|N|<1) - 2 pdf(1) + P(|N|>1) = 1 - 2 pdf(1) (closed form)
    pdf1 = math.exp(-0.5) / math.sqrt(2 * math.pi)
    assert z.std().item() == pytest.approx(0.5 * math.sqrt(1 - 2 * pdf1), rel=0.01)
