"""Hand-computed checks of deepsea_rl.evaluation.metrics."""

import math

import pytest
import torch

from deepsea_rl.evaluation.metrics import (
    average_speed,
    clearance_per_obstacle,
    completion_counts,
    control_smoothness,
    dense_reference,
    masked_mean,
    max_deviation,
    min_clearance,
    neighbour_gap,
    pass_side,
    polyline_distance,
    rms_deviation,
    s_path,
    s_tight,
    straight_path,
    trajectory_deviation,
    trajectory_spread,
)


def test_straight_path_waypoints():
    """The straight path is (0,0), (10,0), ..., (100,0)."""
    wp = straight_path()
    assert wp.shape == (11, 2)
    assert torch.allclose(wp[:, 0], torch.arange(11, dtype=torch.float32) * 10)
    assert torch.all(wp[:, 1] == 0)


def test_s_path_waypoints():
    """The S path waypoints lie on y = 10 sin(2 pi x / 100) every 10 m, starting at the origin."""
    wp = s_path()
    assert wp.shape == (11, 2)
    assert wp[0].tolist() == [0.0, 0.0]
    expected = 10 * torch.sin(2 * math.pi * wp[:, 0].double() / 100)
    assert torch.allclose(wp[:, 1].double(), expected, atol=1e-5)
    assert wp[1].tolist() == pytest.approx([10.0, 10 * math.sin(2 * math.pi / 10)], abs=1e-5)
    assert wp[1, 1].item() == pytest.approx(5.877853, abs=1e-5)


def test_s_tight_waypoints():
    """The tight S path waypoints lie on y = 10 sin(2 pi x / 50) every 10 m."""
    wp = s_tight()
    assert wp.shape == (11, 2)
    assert wp[0].tolist() == [0.0, 0.0]
    expected = 10 * torch.sin(2 * math.pi * wp[:, 0].double() / 50)
    assert torch.allclose(wp[:, 1].double(), expected, atol=1e-5)
    assert wp[1].tolist() == pytest.approx([10.0, 10 * math.sin(2 * math.pi / 5)], abs=1e-5)
    assert wp[1, 1].item() == pytest.approx(9.510565, abs=1e-5)
    assert torch.equal(s_path(wavelength=50.0), wp)


def test_dense_reference_kinds_and_bad_kind():
    """Aliases pick the right curve; an unknown kind names itself and the valid choices."""
    s = dense_reference("s_path")
    assert s.shape == (1001, 2)
    assert torch.equal(dense_reference("s"), s) and torch.equal(dense_reference("S-path"), s)
    assert s[250].tolist() == pytest.approx([25.0, 10.0], abs=1e-4)  # crest of the one full S
    t = dense_reference("s_tight")
    assert torch.equal(dense_reference("s-tight"), t)
    assert t[125].tolist() == pytest.approx([12.5, 10.0], abs=1e-4)  # first crest, lambda = 50
    assert t[250, 1].item() == pytest.approx(0.0, abs=1e-4)
    assert torch.all(dense_reference("straight")[:, 1] == 0)
    with pytest.raises(ValueError, match="'zigzag'") as err:
        dense_reference("zigzag")
    for name in ("straight", "s_path", "s_tight"):
        assert repr(name) in str(err.value)


def test_offset_trajectory_deviation_is_exact():
    """A trajectory 0.3 m off the straight path has mean, RMS and max deviation 0.3 m."""
    x = torch.linspace(0, 100, 201)
    above = torch.stack([x, torch.full_like(x, 0.3)], -1)
    below = torch.stack([x, torch.full_like(x, -0.3)], -1)
    xy = torch.stack([above, below])  # [2, 201, 2]
    ref = straight_path()
    for fn in (trajectory_deviation, rms_deviation, max_deviation):
        out = fn(xy, ref)
        assert out.shape == (2,)
        assert torch.allclose(out, torch.full((2,), 0.3), atol=1e-6), fn.__name__


@pytest.mark.parametrize("kind, wavelength", [("s_path", 100.0), ("s_tight", 50.0)])
def test_points_on_s_curve_have_zero_deviation_against_dense_reference(kind, wavelength):
    """Points on the true S curves are < 1e-3 m from the dense reference."""
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, 500, generator=g, dtype=torch.float64) * 100
    y = 10 * torch.sin(2 * math.pi * x / wavelength)
    xy = torch.stack([x, y], -1).float()
    dev = max_deviation(xy, dense_reference(kind))
    assert dev.item() < 1e-3


def test_s_curve_chords_are_not_the_reference():
    """The 10 m waypoint chords miss the S crests; the dense references pass through them."""
    # s_path crest (25, 10) lies above the flat chord (20, y) - (30, y), y = 10 sin(2 pi / 5)
    crest = torch.tensor([[25.0, 10.0]])
    chord_gap = 10 * (1 - math.sin(2 * math.pi / 5))  # 0.4894 m
    assert polyline_distance(crest, s_path()).item() == pytest.approx(chord_gap, abs=1e-5)
    assert polyline_distance(crest, dense_reference("s_path")).item() < 1e-3
    tight_crest = torch.tensor([[12.5, 10.0]])
    assert polyline_distance(tight_crest, s_tight()).item() > 0.5
    assert polyline_distance(tight_crest, dense_reference("s_tight")).item() < 1e-3


def test_point_beyond_segment_endpoints():
    """Points past either end of the straight path measure to the end vertex."""
    pts = torch.tensor([[110.0, 5.0], [-3.0, -4.0], [50.0, -2.0]])
    d = polyline_distance(pts, straight_path())
    assert torch.allclose(d, torch.tensor([math.sqrt(125.0), 5.0, 2.0]), atol=1e-5)


def test_polyline_distance_corner_and_degenerate_segment():
    """At an L-shaped corner the nearest segment wins; repeated vertices are harmless."""
    poly = torch.tensor([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts = torch.tensor([[12.0, 5.0], [5.0, 1.0], [13.0, -4.0]])
    d = polyline_distance(pts, poly)
    assert torch.allclose(d, torch.tensor([2.0, 1.0, 5.0]), atol=1e-6)
    assert polyline_distance(torch.tensor([3.0, 4.0]), torch.zeros(1, 2)).item() == 5.0


def test_batched_polyline():
    """A per-trial polyline [B, P, 2] is used against that trial's points only."""
    polys = torch.stack([straight_path(), straight_path() + torch.tensor([0.0, 1.0])])
    xy = torch.zeros(2, 3, 2)
    xy[:, :, 0] = torch.tensor([10.0, 20.0, 30.0])
    d = polyline_distance(xy, polys)
    assert torch.allclose(d, torch.tensor([[0.0] * 3, [1.0] * 3]))


def test_polyline_distance_chunking_matches_direct():
    """Many points (chunked internally) give the same distances as a per-point loop."""
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(40, 300, 2, generator=g) * 120 - 10
    ref = dense_reference("s_tight")
    d = polyline_distance(pts, ref)
    idx = [(0, 0), (17, 123), (39, 299)]
    for i, j in idx:
        assert d[i, j].item() == pytest.approx(polyline_distance(pts[i, j], ref).item(), abs=1e-6)


def test_masked_steps_are_ignored():
    """Masked steps (even with NaN or huge values) never affect deviation or speed."""
    xy = torch.tensor([[[0.0, 0.3], [10.0, 0.3], [50.0, 1e6], [float("nan"), 0.0]]])
    mask = torch.tensor([[True, True, False, False]])
    ref = straight_path()
    assert trajectory_deviation(xy, ref, mask).item() == pytest.approx(0.3, abs=1e-6)
    assert rms_deviation(xy, ref, mask).item() == pytest.approx(0.3, abs=1e-6)
    assert max_deviation(xy, ref, mask).item() == pytest.approx(0.3, abs=1e-6)
    speed = torch.tensor([[0.8, 0.6, 100.0, float("nan")]])
    assert average_speed(speed, mask).item() == pytest.approx(0.7)
    assert average_speed(speed.unsqueeze(-1), mask).item() == pytest.approx(0.7)


def test_no_valid_step_gives_nan():
    """A trial with no valid step reports NaN, not a perfect score."""
    xy = torch.zeros(2, 3, 2)
    mask = torch.tensor([[True, True, True], [False, False, False]])
    d = trajectory_deviation(xy, straight_path(), mask)
    assert d[0].item() == 0.0 and math.isnan(d[1].item())
    assert math.isnan(masked_mean(torch.ones(3), torch.zeros(3, dtype=torch.bool)).item())


def test_min_clearance():
    """Clearance is centre distance minus R, over valid steps and existing obstacles only."""
    xy = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]])
    obstacles = torch.tensor([[[20.0, 10.0, 4.0], [0.0, 0.0, 100.0], [10.0, 3.0, 1.0]]])
    obs_mask = torch.tensor([[True, False, True]])
    full = min_clearance(xy, obstacles, obs_mask)
    assert full.item() == pytest.approx(2.0)  # step 1 to obstacle 2: 3 - 1
    mask = torch.tensor([[True, False, True]])
    # without step 1: step 2 to obstacle 0: 10 - 4 = 6; step 0 to obstacle 2: sqrt(109) - 1
    assert min_clearance(xy, obstacles, obs_mask, mask).item() == pytest.approx(6.0)


def test_min_clearance_without_obstacles_is_inf():
    """With no (existing) obstacle the clearance is +inf."""
    xy = torch.zeros(2, 4, 2)
    assert torch.isinf(min_clearance(xy, torch.zeros(2, 0, 3))).all()
    obstacles = torch.tensor([[[5.0, 0.0, 1.0]], [[5.0, 0.0, 1.0]]])
    out = min_clearance(xy, obstacles, torch.tensor([[False], [True]]))
    assert math.isinf(out[0].item()) and out[1].item() == pytest.approx(4.0)


def test_clearance_per_obstacle():
    """Per obstacle the closest surface distance; a missing obstacle reads +inf."""
    xy = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]])
    obstacles = torch.tensor([[[20.0, 10.0, 4.0], [0.0, 0.0, 100.0], [10.0, 3.0, 1.0]]])
    per = clearance_per_obstacle(xy, obstacles, torch.tensor([[True, False, True]]))
    assert per[0, 0].item() == pytest.approx(6.0) and per[0, 2].item() == pytest.approx(2.0)
    assert math.isinf(per[0, 1].item())


def test_neighbour_gap_of_the_closest_obstacle():
    """The gap runs from the closest-approached obstacle to its nearest other one, surfaces."""
    xy = torch.tensor([[[0.0, 0.0], [14.0, 0.0]]])
    # closest: obstacle 0 (centre 20, R 5: clearance 1 at x = 14); neighbours at 33 (R 5,
    # gap 13 - 10 = 3) and at (20, 40) (R 5, gap 40 - 10 = 30)
    obstacles = torch.tensor([[[20.0, 0.0, 5.0], [33.0, 0.0, 5.0], [20.0, 40.0, 5.0]]])
    per = clearance_per_obstacle(xy, obstacles)
    assert neighbour_gap(per, obstacles).item() == pytest.approx(3.0)
    masked = torch.tensor([[True, False, True]])  # without the close one: 30 m
    per = clearance_per_obstacle(xy, obstacles, masked)
    assert neighbour_gap(per, obstacles, masked).item() == pytest.approx(30.0)


def test_neighbour_gap_overlap_and_lone_obstacle():
    """Overlapping obstacles give a negative gap; one existing obstacle gives +inf."""
    xy = torch.zeros(2, 1, 2)
    obstacles = torch.tensor([[[10.0, 0.0, 5.0], [16.0, 0.0, 3.0]]]).expand(2, 2, 3)
    exists = torch.tensor([[True, True], [True, False]])
    gap = neighbour_gap(clearance_per_obstacle(xy, obstacles, exists), obstacles, exists)
    assert gap[0].item() == pytest.approx(-2.0) and math.isinf(gap[1].item())


def test_completion_counts():
    """Outcomes are exclusive: collision > timeout > success > unfinished."""
    goal = torch.tensor([1, 1, 0, 0, 1, 0, 1, 0], dtype=torch.bool)
    collision = torch.tensor([0, 0, 1, 0, 1, 0, 0, 0], dtype=torch.bool)
    timeout = torch.tensor([0, 0, 0, 1, 0, 1, 1, 0], dtype=torch.bool)
    out = completion_counts(goal, collision, timeout)
    assert out["n_trials"] == 8
    assert out["n_success"] == 2
    assert out["n_collision"] == 2
    assert out["n_timeout"] == 3
    assert out["n_unfinished"] == 1
    assert out["success_rate"] == pytest.approx(0.25)
    assert out["collision_rate"] == pytest.approx(0.25)
    assert out["timeout_rate"] == pytest.approx(0.375)
    assert out["unfinished_rate"] == pytest.approx(0.125)
    assert out["success_ci_low"] < 0.25 < out["success_ci_high"]


def test_completion_counts_all_success_and_shapes():
    """[B, 1] flags work and 500/500 successes give rate 1 with a CI below 1."""
    ones = torch.ones(500, 1, dtype=torch.bool)
    out = completion_counts(ones, ~ones, ~ones)
    assert out["success_rate"] == 1.0 and out["success_ci_high"] == 1.0
    assert 0.99 < out["success_ci_low"] < 1.0


def _pass(lateral: float, n: int = 21) -> torch.Tensor:
    """Trajectory from (0,0) to (100,0) bulging to y = lateral around x = 50."""
    x = torch.linspace(0, 100, n)
    y = lateral * torch.exp(-(((x - 50) / 15) ** 2))
    return torch.stack([x, y], -1)


def test_pass_side_left_right_and_never():
    """Passing above the +x line is left (+1), below is right (-1), stopping short is 0."""
    xy = torch.stack([_pass(20.0), _pass(-20.0), _pass(20.0)])
    start = torch.zeros(3, 2)
    target = torch.tensor([[100.0, 0.0]] * 3)
    obstacle = torch.tensor([[50.0, 0.0, 10.0]] * 3)
    mask = torch.ones(3, 21, dtype=torch.bool)
    mask[2, 10:] = False  # third robot stops at x = 45 < 50
    side = pass_side(xy, start, target, obstacle, mask)
    assert side.dtype == torch.int64
    assert side.tolist() == [1, -1, 0]
    assert pass_side(xy, start, target, obstacle, mask, relative_to="line").tolist() == [1, -1, 0]


def test_pass_side_rotated_direction():
    """Left/right follow the start->target direction: heading -y, passing at +x is left."""
    # start (0,0), target (0,-100): left of the direction of travel is +x.
    base = _pass(20.0)  # (s, n) coordinates along +x
    xy = torch.stack([base[:, 1], -base[:, 0]], -1).unsqueeze(0)  # rotate by -90 deg
    side = pass_side(
        xy,
        torch.zeros(1, 2),
        torch.tensor([[0.0, -100.0]]),
        torch.tensor([[0.0, -50.0, 10.0]]),
    )
    assert side.tolist() == [1]
    # the mirrored trajectory passes on the right
    assert pass_side(
        xy * torch.tensor([-1.0, 1.0]),
        torch.zeros(1, 2),
        torch.tensor([[0.0, -100.0]]),
        torch.tensor([[0.0, -50.0, 10.0]]),
    ).tolist() == [-1]


def test_pass_side_offset_obstacle_reference():
    """Off-line obstacle: the default side is w.r.t. its centre, 'line' w.r.t. the line."""
    x = torch.linspace(0, 100, 11)
    xy = torch.stack([x, torch.full_like(x, 2.0)], -1).unsqueeze(0)  # straight at y = 2
    obstacle = torch.tensor([[50.0, 20.0, 5.0]])  # centre well to the left
    args = (xy, torch.zeros(1, 2), torch.tensor([[100.0, 0.0]]), obstacle)
    assert pass_side(*args).tolist() == [-1]
    assert pass_side(*args, relative_to="line").tolist() == [1]


def test_control_smoothness():
    """Mean |delta a| per step: constant actions give 0, masked steps are skipped."""
    actions = torch.zeros(2, 4, 4)
    actions[1, 1] = 1.0  # 0 -> 1 -> 0 -> 0 on every track
    actions[1, 3] = -1.0  # masked step with a jump
    mask = torch.tensor([[True] * 4, [True, True, True, False]])
    out = control_smoothness(actions, mask)
    assert out[0].item() == 0.0
    assert out[1].item() == pytest.approx(1.0)  # (1 + 1) / 2 valid pairs
    # one track only changing by 0.4: mean over 4 components = 0.1 per step
    a = torch.zeros(1, 2, 4)
    a[0, 1, 2] = 0.4
    assert control_smoothness(a).item() == pytest.approx(0.1)


def test_trajectory_spread_identical_is_zero():
    """Three identical runs have zero step spread and zero Hausdorff distance."""
    xy = _pass(5.0).expand(3, -1, -1).clone()
    out = trajectory_spread(xy)
    assert out["step_spread"].item() == 0.0
    assert out["max_step_spread"].item() == 0.0
    assert out["hausdorff"].item() == pytest.approx(0.0, abs=1e-6)


def test_trajectory_spread_offset_runs():
    """Two straight runs 0.5 m apart have step spread and Hausdorff distance 0.5 m."""
    x = torch.linspace(0, 100, 101)
    a = torch.stack([x, torch.zeros_like(x)], -1)
    b = a + torch.tensor([0.0, 0.5])
    out = trajectory_spread(torch.stack([a, b]))
    assert out["step_spread"].item() == pytest.approx(0.5, abs=1e-6)
    assert out["max_step_spread"].item() == pytest.approx(0.5, abs=1e-6)
    assert out["hausdorff"].item() == pytest.approx(0.5, abs=1e-6)


def test_trajectory_spread_unequal_lengths():
    """Step spread uses only steps where all runs are valid; Hausdorff sees the longer tail."""
    x = torch.linspace(0, 100, 101)
    a = torch.stack([x, torch.zeros_like(x)], -1)
    b = a + torch.tensor([0.0, 0.5])
    b[60:] = 1e6  # garbage after b ended
    mask = torch.ones(2, 101, dtype=torch.bool)
    mask[1, 60:] = False
    out = trajectory_spread(torch.stack([a, b]), mask)
    assert out["step_spread"].item() == pytest.approx(0.5, abs=1e-6)
    # a continues to x = 100 while b ends at x = 59: distance from (100, 0) to (59, 0.5)
    assert out["hausdorff"].item() == pytest.approx(math.hypot(41.0, 0.5), abs=1e-4)


def test_classify_outcome_precedence():
    """Collision beats timeout beats goal; no flag at all is unfinished (codes of OUTCOMES)."""
    from deepsea_rl.evaluation.metrics import OUTCOMES, classify_outcome

    goal = torch.tensor([1, 0, 0, 1, 1, 0, 1, 0], dtype=torch.bool)
    coll = torch.tensor([0, 1, 0, 1, 0, 1, 1, 0], dtype=torch.bool)
    tout = torch.tensor([0, 0, 1, 0, 1, 1, 1, 0], dtype=torch.bool)
    names = [OUTCOMES[k] for k in classify_outcome(goal, coll, tout).tolist()]
    assert names == [
        "success",
        "collision",
        "timeout",
        "collision",
        "timeout",
        "collision",
        "collision",
        "unfinished",
    ]


def test_completion_counts_use_the_outcome_rule():
    """completion_counts counts exactly the classes of classify_outcome."""
    goal = torch.tensor([1, 1, 1, 0, 0], dtype=torch.bool)
    coll = torch.tensor([0, 1, 0, 0, 0], dtype=torch.bool)
    tout = torch.tensor([0, 0, 1, 1, 0], dtype=torch.bool)
    cc = completion_counts(goal, coll, tout)
    assert (cc["n_success"], cc["n_collision"], cc["n_timeout"], cc["n_unfinished"]) == (1, 1, 2, 1)


def test_deviation_metrics_by_hand():
    """Points 1, 2, 3 m off the x axis: mean 2, RMS sqrt(14/3), max 3; a masked 9 m is ignored."""
    from deepsea_rl.evaluation.metrics import deviation_metrics

    xy = torch.tensor([[[1.0, 1.0], [2.0, -2.0], [3.0, 3.0], [4.0, 9.0]]])
    line = torch.tensor([[0.0, 0.0], [10.0, 0.0]])
    mask = torch.tensor([[True, True, True, False]])
    out = deviation_metrics(xy, line, mask)
    assert out["deviation"].item() == pytest.approx(2.0)
    assert out["rms_deviation"].item() == pytest.approx(math.sqrt(14.0 / 3.0))
    assert out["max_deviation"].item() == pytest.approx(3.0)
    assert trajectory_deviation(xy, line, mask).item() == out["deviation"].item()
