"""Scenario generator statistics (SPEC §4) and test layouts (SPEC §6)."""

from __future__ import annotations

import math

import pytest
import torch

from deepsea_rl.config import RobotParams, ScenarioConfig
from deepsea_rl.scenarios import (
    KIND_IDS,
    TEST_PATHS,
    blocks_segment,
    endpoint_clearance,
    path_layouts,
    path_waypoints,
    sample_directional_layouts,
    sample_layouts,
)

N = 4000


def layouts(kind: str, seed: int = 0, n: int = N):
    return sample_layouts(kind, n, torch.Generator().manual_seed(seed))


def blocking(layout) -> torch.Tensor:
    """[B, N] which obstacles intersect the start-target segment."""
    start = layout.start[:, None, :2].expand(-1, layout.obstacles.shape[1], -1)
    goal = layout.goal[:, None, :].expand_as(start)
    return blocks_segment(start, goal, layout.obstacles) & layout.obstacle_mask


def surface_clearance(layout) -> torch.Tensor:
    """[B] smallest surface distance of any obstacle to start or target."""
    obs = layout.obstacles
    d_start = (obs[..., :2] - layout.start[:, None, :2]).norm(dim=-1) - obs[..., 2]
    d_goal = (obs[..., :2] - layout.goal[:, None]).norm(dim=-1) - obs[..., 2]
    return torch.minimum(d_start, d_goal).min(dim=-1).values


def test_ope_first_obstacle_always_blocks():
    """OPE: the first obstacle intersects the start-target segment in every layout."""
    assert blocking(layouts("ope"))[:, 0].all()


def test_ope_from_origin_misses_the_segment_sometimes():
    """Eq. 16 from the origin (start jittered 5 m) misses the segment in a few % of layouts."""
    gen = torch.Generator().manual_seed(0)
    literal = sample_layouts("ope", N, gen, ScenarioConfig(ope_from_origin=True))
    miss = 1.0 - blocking(literal)[:, 0].float().mean().item()
    print(f"OPE first obstacle from the origin misses the segment in {miss:.3f} of layouts")
    assert 0.02 < miss < 0.2


def test_ope_from_origin_equals_start_frame_when_start_is_origin():
    """With the start at the origin, both placements of Eq. 16 give the same layouts."""
    cfgs = [ScenarioConfig(start_radius=0.0, ope_from_origin=o) for o in (False, True)]
    a, b = (sample_layouts("ope", 64, torch.Generator().manual_seed(5), c) for c in cfgs)
    assert torch.equal(a.obstacles, b.obstacles)


def test_roe_rarely_blocks_compared_to_ope():
    """ROE: one obstacle blocks the line in ~11 % of draws (any of 3: ~31 %), OPE in 100 %."""
    blk = blocking(layouts("roe"))
    per_obstacle = blk.float().mean().item()
    any_rate = blk.any(dim=1).float().mean().item()
    print(f"ROE obstruction rate: per obstacle {per_obstacle:.3f}, per layout {any_rate:.3f}")
    assert 0.08 < per_obstacle < 0.15
    assert 0.25 < any_rate < 0.38


def test_dte_mixes_roe_and_ope_half_half():
    """DTE picks OPE in 50 % of episodes (within 4 standard errors) and those always block."""
    lay = layouts("dte")
    ope = lay.kind == KIND_IDS["ope"]
    assert abs(ope.float().mean().item() - 0.5) < 4 * math.sqrt(0.25 / N)
    assert blocking(lay)[ope, 0].all()
    assert set(lay.kind.unique().tolist()) == {KIND_IDS["roe"], KIND_IDS["ope"]}


@pytest.mark.parametrize("kind", ["roe", "ope", "dte"])
def test_no_obstacle_near_start_or_target(kind):
    """Every obstacle surface stays >= R_eff + D_safe + 5 m from start and target."""
    needed = endpoint_clearance(ScenarioConfig(), RobotParams())
    assert needed == pytest.approx(11.355)
    assert surface_clearance(layouts(kind)).min().item() >= needed


def test_training_layout_geometry():
    """Target 100 m from the origin at 0-180°, start within 5 m, heading 0-180°, R in [2, 15]."""
    lay = layouts("roe")
    assert torch.allclose(lay.goal.norm(dim=-1), torch.tensor(100.0))
    bearing = torch.atan2(lay.goal[:, 1], lay.goal[:, 0])
    assert bearing.min() >= -1e-6 and bearing.max() <= math.pi + 1e-6
    assert lay.start[:, :2].norm(dim=-1).max() <= 5.0
    assert lay.start[:, 2].min() >= 0 and lay.start[:, 2].max() <= math.pi
    radius = lay.obstacles[..., 2]
    assert radius.min() >= 2.0 and radius.max() <= 15.0
    assert lay.obstacles.shape == (N, 3, 3) and lay.max_steps.unique().tolist() == [600]


def test_free_scenario_has_no_obstacles():
    """'free' masks every obstacle out."""
    lay = layouts("free", n=100)
    assert not lay.obstacle_mask.any() and (lay.kind == KIND_IDS["free"]).all()


def test_same_generator_seed_same_layouts():
    """Same seed → identical layouts; another seed → different ones."""
    a, b, c = layouts("dte", 1, 64), layouts("dte", 1, 64), layouts("dte", 2, 64)
    assert torch.equal(a.obstacles, b.obstacles) and torch.equal(a.start, b.start)
    assert not torch.equal(a.obstacles, c.obstacles)


@pytest.mark.parametrize("direction", [-135, -90, -45, 0, 45, 90, 135, 180])
def test_directional_layouts_block_the_line(direction):
    """Multi-directional layouts: target 100 m at the bearing, first obstacle on the line."""
    lay = sample_directional_layouts(direction, 500, torch.Generator().manual_seed(3))
    expected = 100 * torch.tensor(
        [math.cos(math.radians(direction)), math.sin(math.radians(direction))]
    )
    assert torch.allclose(lay.goal, expected.expand(500, 2), atol=1e-4)
    assert blocking(lay)[:, 0].all()
    assert surface_clearance(lay).min().item() >= 11.355
    assert lay.start[:, :2].abs().max() <= 1.0
    assert lay.start[:, 2].abs().max() <= math.radians(10) + 1e-6


def test_test_path_registry():
    """SPEC §6: s_path y = 10 sin(2π x / 100), min radius 25 m; s_tight λ = 50 m, 6.3 m."""
    assert list(TEST_PATHS) == ["straight", "s_path", "s_tight"]
    assert TEST_PATHS["s_path"] == (10.0, 100.0) and TEST_PATHS["s_tight"] == (10.0, 50.0)
    assert TEST_PATHS["straight"].amplitude == 0.0
    # 1 / (A (2π/λ)^2) = λ^2 / (4 π^2 A): 1000 / (4 π^2) and 250 / (4 π^2)
    assert TEST_PATHS["s_path"].min_radius == pytest.approx(1000 / (4 * math.pi**2))
    assert TEST_PATHS["s_path"].min_radius == pytest.approx(25.33, abs=0.01)
    assert TEST_PATHS["s_tight"].min_radius == pytest.approx(6.33, abs=0.01)
    assert TEST_PATHS["straight"].min_radius == math.inf


def test_path_waypoints():
    """Straight: (10,0)..(100,0); S: y = 10 sin(2π x / 100); tight S: y = 10 sin(2π x / 50)."""
    straight = path_waypoints("straight")
    assert straight.shape == (10, 2) and straight[-1].tolist() == [100.0, 0.0]
    assert torch.all(straight[:, 1] == 0)
    s = path_waypoints("s_path")
    assert s.shape == (10, 2)
    assert s[0].tolist() == pytest.approx([10.0, 10 * math.sin(2 * math.pi / 10)], abs=1e-5)
    assert s[0, 1].item() == pytest.approx(5.877853, abs=1e-5)
    assert s[1, 1].item() == pytest.approx(10 * math.sin(2 * math.pi / 5), abs=1e-5)
    assert s[4, 1].item() == pytest.approx(0.0, abs=1e-5)  # x = 50: half way, back on the axis
    assert s[6, 1].item() == pytest.approx(-10 * math.sin(2 * math.pi / 5), abs=1e-5)  # x = 70
    assert s[-1, 1].item() == pytest.approx(0.0, abs=1e-4)
    t = path_waypoints("s_tight")
    assert t.shape == (10, 2)
    assert t[0].tolist() == pytest.approx([10.0, 10 * math.sin(2 * math.pi / 5)], abs=1e-5)
    assert t[0, 1].item() == pytest.approx(9.510565, abs=1e-5)
    assert t[1, 1].item() == pytest.approx(10 * math.sin(4 * math.pi / 5), abs=1e-5)
    assert t[-1, 1].item() == pytest.approx(0.0, abs=1e-4)
    assert torch.equal(path_waypoints("s_path", wavelength=50.0), t)


@pytest.mark.parametrize(
    "kind, budget, wavelength", [("s_path", 654, 100.0), ("s_tight", 772, 50.0)]
)
def test_path_layout_budget_and_jitter(kind, budget, wavelength):
    """600 steps per 100 m of path; start jitter within ±1 m and ±10° of the path tangent."""
    gen = torch.Generator().manual_seed(0)
    straight = path_layouts("straight", 200, gen)
    assert straight.max_steps.unique().tolist() == [600]
    assert straight.start[:, :2].abs().max() <= 1.0
    assert straight.start[:, 2].abs().max() <= math.radians(10) + 1e-6
    s = path_layouts(kind, 200, gen)
    pts = torch.cat((torch.zeros(1, 2), path_waypoints(kind)))
    length = (pts[1:] - pts[:-1]).norm(dim=-1).sum().item()
    assert s.max_steps[0].item() == math.ceil(6 * length) == budget
    tangent = math.atan(10 * 2 * math.pi / wavelength)
    assert (s.start[:, 2] - tangent).abs().max() <= math.radians(10) + 1e-6
    assert s.start[:, :2].abs().max() <= 1.0
    assert s.obstacles.shape == (200, 0, 3) and s.num_waypoints.unique().tolist() == [10]
    assert torch.equal(s.waypoints[0], path_waypoints(kind))


def test_unknown_path_names_the_choices():
    """An unknown path name raises a ValueError naming it and every valid path."""
    for call in (
        lambda: path_waypoints("s"),
        lambda: path_layouts("zigzag", 2, torch.Generator().manual_seed(0)),
    ):
        with pytest.raises(ValueError, match="unknown path") as err:
            call()
        for name in ("straight", "s_path", "s_tight"):
            assert repr(name) in str(err.value)
    with pytest.raises(ValueError, match="'zigzag'"):
        path_waypoints("zigzag")


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda g: sample_layouts("maze", 4, g), "maze"),
        (lambda g: sample_layouts("roe", 0, g), ">= 1"),
        (lambda g: path_layouts("circle", 4, g), "circle"),
        (lambda g: sample_directional_layouts(0.0, 4, g, position_jitter=-1.0), "jitter"),
    ],
)
def test_bad_scenario_arguments(call, match):
    """Unknown scenario/path names, n < 1 and negative jitter raise a ValueError naming them."""
    with pytest.raises(ValueError, match=match):
        call(torch.Generator().manual_seed(0))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obstacle_radius": (-2.0, 5.0)}, "obstacle_radius"),
        ({"obstacle_radius": (5.0, 2.0)}, "obstacle_radius"),
        ({"start_radius": -1.0}, "start_radius"),
        ({"num_obstacles": -1}, "num_obstacles"),
        ({"ope_probability": 1.5}, "ope_probability"),
        ({"obstacle_radius": (2.0, 40.0)}, "no room"),
    ],
)
def test_bad_scenario_config(kwargs, match):
    """Negative radii and impossible ranges raise a ValueError naming the field."""
    with pytest.raises(ValueError, match=match):
        ScenarioConfig(**kwargs)
