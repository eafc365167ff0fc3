"""Physics core: SPEC §1.4 acceptance envelope, fine-step agreement, properties, bad input."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deepsea_rl.config import RobotParams, SoilParams
from deepsea_rl.dynamics import (
    DynamicsParams,
    PhysicsConstants,
    control_step,
    initial_state,
    simulate,
    substep,
    traction_and_derivative,
    velocity_derivatives,
)

W_MAX = RobotParams().wheel_speed_max
NO_RANDOM = DynamicsParams(soil=SoilParams(random_resistance=False))


def manoeuvres(dtype=torch.float32) -> torch.Tensor:
    """The four SPEC §1.4 command sets: straight, 50/100, 70/100, 0/100 (left/right)."""
    left = torch.tensor([1.0, 0.5, 0.7, 0.0], dtype=dtype) * W_MAX
    right = torch.full((4,), W_MAX, dtype=dtype)
    return torch.stack((left, left, right, right), dim=-1)


@pytest.fixture(scope="module")
def steady():
    """60 s of each manoeuvre with the production integrator."""
    return simulate(manoeuvres(), 60.0, NO_RANDOM, seed=3)


def within(value: float, expected: float, rel: float = 0.03) -> bool:
    """±rel of the SPEC figure, or within its rounding (half a unit of its last quoted digit)."""
    text = f"{expected:g}"
    decimals = len(text.split(".")[1]) if "." in text else 0
    return abs(value - expected) <= max(rel * abs(expected), 0.5 * 10.0**-decimals)


def test_full_command_reaches_0p8_within_1p5_s(steady):
    """Full command from rest: speed passes 0.8 m/s within 1.5 s."""
    t = steady["time"][0]
    first = t[steady["speed"][0] > 0.8][0].item()
    assert first <= 1.5


def test_full_command_steady_speed_and_slip(steady):
    """Full command: steady v = 0.842 m/s and slip 0.040 on every track (±3 %)."""
    assert within(steady["speed"][0, -1].item(), 0.842)
    for k in range(4):
        assert within(steady["slip"][0, -1, k].item(), 0.040)
    assert abs(steady["yaw_rate"][0, -1].item()) < 1e-6


@pytest.mark.parametrize(
    "row, v, wz, slip_left, slip_right",
    [
        (1, 0.508, 0.0778, 0.007, 0.337),
        (2, 0.655, 0.0514, None, 0.197),
        (3, 0.269, 0.286, None, 0.387),
    ],
)
def test_turning_steady_state(steady, row, v, wz, slip_left, slip_right):
    """Turning manoeuvres: steady speed, yaw rate and slips of SPEC §1.4 (±3 %)."""
    assert within(steady["speed"][row, -1].item(), v)
    assert within(steady["yaw_rate"][row, -1].item(), wz)
    slip = steady["slip"][row, -1]
    assert within(slip[2].item(), slip_right) and within(slip[3].item(), slip_right)
    if slip_left is not None:
        assert within(slip[0].item(), slip_left) and within(slip[1].item(), slip_left)


def test_turning_radius_50_100(steady):
    """50 %/100 % turn: radius v / ω_z ≈ 6.5 m."""
    radius = steady["speed"][1, -1] / steady["yaw_rate"][1, -1]
    assert within(radius.item(), 6.5, 0.03)


def test_implicit_step_matches_fine_explicit_integration():
    """Implicit Euler at 0.05 s vs explicit Euler at 0.5 ms: 1 % in v and ω_z, 0.5 m in position."""
    cmds = manoeuvres(torch.float64)
    coarse = simulate(cmds, 60.0, NO_RANDOM, seed=5)
    fine = simulate(cmds, 60.0, NO_RANDOM, seed=5, explicit_substeps=100)
    for key in ("speed", "yaw_rate"):
        a, b = coarse[key][:, -1], fine[key][:, -1]
        assert torch.all((a - b).abs() <= 0.01 * b.abs() + 1e-9), key
    dist = torch.hypot(coarse["x"][:, -1] - fine["x"][:, -1], coarse["y"][:, -1] - fine["y"][:, -1])
    assert dist.max().item() <= 0.5


def test_traction_series_matches_closed_form():
    """The small-slip Taylor branch joins the closed form continuously (F and dF/di)."""
    c = PhysicsConstants.from_params()
    x0 = 0.1 / c.l_over_k  # slip where the branch switches
    slip = torch.tensor([x0 * (1 - 1e-6), x0 * (1 + 1e-6)], dtype=torch.float64)
    f, df = traction_and_derivative(slip, c)
    assert f[0].item() == pytest.approx(f[1].item(), rel=1e-4)
    assert df[0].item() == pytest.approx(df[1].item(), rel=1e-4)


def test_jacobian_matches_finite_differences():
    """The analytic 2×2 Jacobian equals central finite differences of (dv/dt, dω/dt)."""
    c = PhysicsConstants.from_params()
    wheel = torch.tensor([[1.2, 1.3, 2.6, 2.5]], dtype=torch.float64)
    res = torch.tensor([300.0], dtype=torch.float64)
    v, w = torch.tensor([0.5], dtype=torch.float64), torch.tensor([0.08], dtype=torch.float64)
    _, _, jac, _ = velocity_derivatives(v, w, wheel, res, c)
    h = 1e-6
    fv_p, fw_p, _, _ = velocity_derivatives(v + h, w, wheel, res, c)
    fv_m, fw_m, _, _ = velocity_derivatives(v - h, w, wheel, res, c)
    gv_p, gw_p, _, _ = velocity_derivatives(v, w + h, wheel, res, c)
    gv_m, gw_m, _, _ = velocity_derivatives(v, w - h, wheel, res, c)
    fd = [
        (fv_p - fv_m) / (2 * h),
        (gv_p - gv_m) / (2 * h),
        (fw_p - fw_m) / (2 * h),
        (gw_p - gw_m) / (2 * h),
    ]
    for analytic, numeric in zip(jac, fd, strict=True):
        assert analytic.item() == pytest.approx(numeric.item(), rel=1e-5, abs=1e-9)


def test_random_actions_stay_finite_and_slip_bounded():
    """512 episodes of random actions in [-1, 1]^4 for 5 min: finite state and |slip| <= 1."""
    gen = torch.Generator().manual_seed(11)
    c = PhysicsConstants.from_params()
    n = 512
    state = initial_state(n)
    for step in range(600):
        # mix extremes (±1) and uniform values, held for random lengths
        a = torch.rand(n, 4, generator=gen) * 2 - 1
        if step % 7 < 3:
            a = torch.sign(a)
        cmd = W_MAX * (a + 1) / 2
        xi = 0.8 + 0.2 * torch.rand(n, 10, 4, generator=gen)
        res = 0.02 * c.weight * torch.rand(n, generator=gen)
        state = control_step(state, cmd, xi, res, c)
        assert all(torch.isfinite(t).all() for t in state)
        assert state.slip.abs().max().item() <= 1.0


@settings(max_examples=25, deadline=None)
@given(
    action=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
    seconds=st.floats(0.5, 120.0),
)
def test_any_held_action_is_finite(action, seconds):
    """Any action in [-1, 1]^4 held for any duration gives finite state and |slip| <= 1."""
    cmd = W_MAX * (torch.tensor([action]) + 1) / 2
    traj = simulate(cmd, seconds, seed=1)
    for key in ("x", "y", "heading", "speed", "yaw_rate", "wheel_speed", "slip"):
        assert torch.isfinite(traj[key]).all(), key
    assert traj["slip"].abs().max().item() <= 1.0


def test_batch_equals_single_rows():
    """A batch of commands equals each command simulated alone with the same seed."""
    cmds = manoeuvres()
    batch = simulate(cmds, 10.0, seed=7)
    for i in range(cmds.shape[0]):
        single = simulate(cmds[i : i + 1], 10.0, seed=7)
        for key in ("x", "y", "speed", "slip"):
            torch.testing.assert_close(batch[key][i], single[key][0], rtol=0, atol=1e-6)


def test_simulate_shapes_dtype_and_seed():
    """simulate returns [batch, control_steps] in the caller's dtype; seeds change the draws."""
    cmds = manoeuvres(torch.float64)
    traj = simulate(cmds, 3.2, seed=0)
    assert traj.batch_size == torch.Size([4, 6])
    assert traj["wheel_speed"].shape == (4, 6, 4) and traj["slip"].shape == (4, 6, 4)
    assert traj["speed"].dtype == torch.float64
    assert traj["time"][0, -1].item() == pytest.approx(3.0)
    other = simulate(cmds, 3.2, seed=1)
    assert not torch.equal(traj["speed"], other["speed"])
    assert torch.equal(traj["speed"], simulate(cmds, 3.2, seed=0)["speed"])


def test_tracks_never_reverse_and_start_at_rest():
    """From rest with zero command the robot stays at rest (no creep from resistance)."""
    traj = simulate(torch.zeros(1, 4), 5.0, seed=0)
    assert traj["speed"].abs().max().item() < 1e-6
    assert traj["x"].abs().max().item() < 1e-6


@pytest.mark.parametrize(
    "cmd, match",
    [
        (torch.tensor([[math.nan, 0.0, 0.0, 0.0]]), "NaN"),
        (torch.zeros(2, 3), "shape"),
    ],
)
def test_simulate_rejects_bad_commands(cmd, match):
    """NaN commands or a wrong shape raise a ValueError that says so."""
    with pytest.raises(ValueError, match=match):
        simulate(cmd, 1.0)


def test_simulate_rejects_bad_duration():
    """A non-positive duration is refused by name."""
    with pytest.raises(ValueError, match="seconds"):
        simulate(torch.zeros(1, 4), -1.0)


@pytest.mark.parametrize(
    "factory, match",
    [
        (lambda: RobotParams(mass=-1.0), "mass"),
        (lambda: RobotParams(substeps=0), "substeps"),
        (lambda: SoilParams(cohesion=0.0), "cohesion"),
        (lambda: SoilParams(friction_angle_deg=95.0), "friction_angle_deg"),
    ],
)
def test_bad_physical_parameters(factory, match):
    """Non-physical robot/soil parameters raise a ValueError naming the field."""
    with pytest.raises(ValueError, match=match):
        factory()


def test_wheel_command_eq10_by_hand():
    """Eq. 10: a = -1, 0, 1 -> 0, omega_max / 2, omega_max; beyond [-1, 1] it is clipped."""
    from deepsea_rl.dynamics import wheel_command

    a = torch.tensor([-1.0, 0.0, 1.0, 2.0, -3.0])
    assert wheel_command(a, 4.0).tolist() == [0.0, 2.0, 4.0, 4.0, 0.0]


def test_control_step_skipping_intermediate_slips_changes_no_bit():
    """control_step (slip only after the last substep) equals substeps that all compute it."""
    c = PhysicsConstants.from_params()
    g = torch.Generator().manual_seed(3)
    state = initial_state(64)
    for _ in range(5):
        cmd = torch.rand(64, 4, generator=g) * 2.0
        xi = 0.8 + 0.2 * torch.rand(64, c.substeps, 4, generator=g)
        res = torch.rand(64, generator=g) * 100.0
        full = state
        for k in range(c.substeps):
            full = substep(full, cmd, xi[:, k], res, c, with_slip=True)
        state = control_step(state, cmd, xi, res, c)
        for a, b in zip(state, full, strict=True):
            assert torch.equal(a, b)


def _derivatives_written_out(v, w, wheel, res, c):
    """SPEC §1.3's (dv/dt, dω/dt) and Jacobian, every term written out where it is used."""
    from deepsea_rl.dynamics import slip_and_derivative

    hb = c.half_gauge
    ground = torch.stack((v - w * hb, v - w * hb, v + w * hb, v + w * hb), dim=-1)
    slip, dslip = slip_and_derivative(wheel * c.wheel_radius, ground, c.speed_eps)
    force, dforce = traction_and_derivative(slip, c)
    ds = dforce * dslip
    s_l, s_r = ds[:, 0] + ds[:, 1], ds[:, 2] + ds[:, 3]
    f_l, f_r = force[:, 0] + force[:, 1], force[:, 2] + force[:, 3]
    th_v, th_w = torch.tanh(v / c.speed_eps), torch.tanh(w / c.yaw_rate_eps)
    resist_v = (c.rolling + res) * th_v + c.drag * v * v.abs()
    dresist_v = (c.rolling + res) * (1.0 - th_v * th_v) / c.speed_eps + 2.0 * c.drag * v.abs()
    dresist_w = c.yaw_resistance * (1.0 - th_w * th_w) / c.yaw_rate_eps
    dv = (f_l + f_r - resist_v) / c.mass
    dw = (hb * (f_r - f_l) - c.yaw_resistance * th_w) / c.yaw_inertia
    j = (
        (s_l + s_r - dresist_v) / c.mass,
        hb * (s_r - s_l) / c.mass,
        hb * (s_r - s_l) / c.yaw_inertia,
        (hb * hb * (s_l + s_r) - dresist_w) / c.yaw_inertia,
    )
    return dv, dw, j, slip


def test_velocity_derivatives_share_terms_without_changing_a_bit():
    """The shared terms (ω·hb, rolling + R_rand, |v|, s_L ± s_R computed once) round exactly as
    the formulas written out twice: same dv, dω, Jacobian and slips, bit for bit."""
    c = PhysicsConstants.from_params()
    g = torch.Generator().manual_seed(5)
    n = 4096
    v = torch.randn(n, generator=g) * 0.6
    w = torch.randn(n, generator=g) * 0.1
    wheel = torch.rand(n, 4, generator=g) * W_MAX
    wheel[:64] = 0.0  # at rest / tiny slips: the series branch of the traction
    v[:32] = 0.0
    res = torch.rand(n, generator=g) * 200.0
    dv, dw, j, slip = velocity_derivatives(v, w, wheel, res, c)
    rv, rw, rj, rslip = _derivatives_written_out(v, w, wheel, res, c)
    assert torch.equal(dv, rv) and torch.equal(dw, rw) and torch.equal(slip, rslip)
    for a, b in zip(j, rj, strict=True):
        assert torch.equal(a, b)


def _mirror_state(s):
    """The robot mirrored about the x axis: y, heading and yaw rate negated, sides swapped."""
    swap = [2, 3, 0, 1]
    return type(s)(
        s.x, -s.y, -s.heading, s.speed, -s.yaw_rate, s.wheel_speed[:, swap], s.slip[:, swap]
    )


def _swap_tracks_state(s):
    """Front and rear track of each side swapped: wheel speeds and slips L1<->L2, R1<->R2."""
    swap = [1, 0, 3, 2]
    return type(s)(
        s.x, s.y, s.heading, s.speed, s.yaw_rate, s.wheel_speed[:, swap], s.slip[:, swap]
    )


@pytest.mark.parametrize(
    ("state_map", "perm"),
    [(_mirror_state, [2, 3, 0, 1]), (_swap_tracks_state, [1, 0, 3, 2])],
    ids=["left_right_mirror", "front_rear_swap"],
)
def test_physics_is_symmetric_under_the_task_symmetries(state_map, perm):
    """The mapped state with permuted commands and gains steps to the mapped state: the
    left-right mirror (premise of algo.actor_mirror / algo.mirror_augment) and the front/rear
    track swap (algo.track_swap_augment)."""
    gen = torch.Generator().manual_seed(5)
    c = PhysicsConstants.from_params(DynamicsParams())
    s = initial_state(6, x=1.0, y=torch.rand(6, generator=gen), heading=0.3)
    cmd = torch.rand(6, 4, generator=gen) * W_MAX
    xi = 0.9 + 0.2 * torch.rand(6, c.substeps, 4, generator=gen)
    res = torch.rand(6, generator=gen) * 2000.0
    for _ in range(5):  # a few steps from rest so speed, yaw rate and slip are non-trivial
        s = control_step(s, cmd, xi, res, c)
    cmd = torch.rand(6, 4, generator=gen) * W_MAX  # a new command: the gains xi matter
    out = control_step(s, cmd, xi, res, c)
    mapped = control_step(state_map(s), cmd[:, perm], xi[..., perm], res, c)
    for a, b in zip(state_map(out), mapped, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    assert out.yaw_rate.abs().max() > 1e-3  # the commands do turn the robot
    assert (s.slip[:, 0] - s.slip[:, 1]).abs().max() > 1e-4  # front and rear tracks differ


@pytest.mark.parametrize("n", [1, 3, 64, 100])
def test_tracks_first_layout_is_the_same_arithmetic(n):
    """control_step(track_dim=0) on [4, n] tracks equals the default [n, 4] layout bit for bit."""
    c = PhysicsConstants.from_params()
    g = torch.Generator().manual_seed(n)
    state = initial_state(n)._replace(
        speed=torch.rand(n, generator=g) - 0.2,
        yaw_rate=torch.rand(n, generator=g) - 0.5,
        wheel_speed=torch.rand(n, 4, generator=g) * 3.0,
    )
    for _ in range(3):
        cmd = torch.rand(n, 4, generator=g) * W_MAX
        xi = 0.8 + 0.2 * torch.rand(n, c.substeps, 4, generator=g)
        res = torch.rand(n, generator=g) * 100.0
        first = state._replace(
            wheel_speed=state.wheel_speed.t().contiguous(), slip=state.slip.t().contiguous()
        )
        got = control_step(
            first, cmd.t().contiguous(), xi.permute(1, 2, 0).contiguous(), res, c, track_dim=0
        )
        state = control_step(state, cmd, xi, res, c)
        assert got.wheel_speed.shape == (4, n) and got.slip.shape == (4, n)
        got = got._replace(wheel_speed=got.wheel_speed.t(), slip=got.slip.t())
        for a, b in zip(state, got, strict=True):
            assert torch.equal(a, b)


def test_control_step_rejects_a_bad_track_dim():
    """track_dim is -1 (tracks last) or 0 (tracks first); anything else is named."""
    c = PhysicsConstants.from_params()
    with pytest.raises(ValueError, match="track_dim must be -1 .* got 1"):
        control_step(initial_state(2), torch.zeros(2, 4), torch.ones(2, c.substeps, 4),
                     torch.zeros(2), c, track_dim=1)  # fmt: skip
