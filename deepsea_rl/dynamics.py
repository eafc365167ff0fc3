"""Functional, batched pure-torch physics of the four-tracked miner (SPEC §1).

The core is a set of pure functions on tensors: no module state, no hidden randomness. Random
inputs (track-response gains xi, random resistance) are drawn by the caller and passed in, which
keeps the physics deterministic, easy to test alone, and friendly to ``torch.compile``.

Conventions: tracks are ordered L1, L2, R1, R2 in the last dimension; SI units (m, s, rad, N).

>>> import torch
>>> from deepsea_rl.dynamics import simulate
>>> traj = simulate(torch.full((1, 4), 2.8274), seconds=10.0)
>>> traj["speed"].shape
torch.Size([1, 20])
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from tensordict import TensorDict

from deepsea_rl.config import RobotParams, SoilParams

__all__ = [
    "DynamicsParams",
    "PhysicsConstants",
    "RobotState",
    "initial_state",
    "slip_and_derivative",
    "traction_and_derivative",
    "velocity_derivatives",
    "substep",
    "control_step",
    "wheel_command",
    "draw_step_noise",
    "simulate",
]

SERIES_X = 0.1  # below this x = |i| l / K the Janosi bracket uses its Taylor series


@dataclass
class DynamicsParams:
    """Robot + soil parameters of one simulation (defaults = SPEC §1)."""

    robot: RobotParams = field(default_factory=RobotParams)
    soil: SoilParams = field(default_factory=SoilParams)


@dataclass(frozen=True)
class PhysicsConstants:
    """Derived plain-float constants used inside the hot loop (precomputed once)."""

    mass: float
    yaw_inertia: float
    half_gauge: float  # m, B/2
    wheel_radius: float
    track_length: float
    l_over_k: float  # l / K
    max_traction: float  # N per track, A*c + W_k*tan(phi)
    rolling: float  # N, f_r m g
    drag: float  # kg/m, 0.5 rho C_d A_f
    yaw_resistance: float  # N m, mu_l m g (2l + d) / 4
    speed_eps: float
    yaw_rate_eps: float
    weight: float  # N, m g
    dt: float  # s, substep
    substeps: int
    control_dt: float

    @classmethod
    def from_params(cls, params: DynamicsParams | None = None) -> PhysicsConstants:
        """Precompute the constants of ``params`` (defaults if None)."""
        p = params or DynamicsParams()
        r, s = p.robot, p.soil
        weight = r.mass * r.gravity
        area = r.track_width * r.track_length
        return cls(
            mass=r.mass,
            yaw_inertia=r.yaw_inertia,
            half_gauge=r.track_gauge / 2,
            wheel_radius=r.wheel_radius,
            track_length=r.track_length,
            l_over_k=r.track_length / s.shear_modulus,
            max_traction=area * s.cohesion
            + weight / 4 * math.tan(math.radians(s.friction_angle_deg)),
            rolling=s.rolling_resistance * weight,
            drag=0.5 * s.water_density * s.drag_coefficient * s.frontal_area,
            yaw_resistance=s.lateral_resistance * weight * (2 * r.track_length + r.track_gap) / 4,
            speed_eps=s.speed_eps,
            yaw_rate_eps=s.yaw_rate_eps,
            weight=weight,
            dt=r.dt,
            substeps=r.substeps,
            control_dt=r.control_dt,
        )


class RobotState(NamedTuple):
    """Batched robot state; every field has leading shape ``[batch]``."""

    x: torch.Tensor  # m
    y: torch.Tensor  # m
    heading: torch.Tensor  # rad
    speed: torch.Tensor  # m/s, forward
    yaw_rate: torch.Tensor  # rad/s
    wheel_speed: torch.Tensor  # [batch, 4] rad/s
    slip: torch.Tensor  # [batch, 4], slip of the last substep


def initial_state(
    batch: int,
    x: torch.Tensor | float = 0.0,
    y: torch.Tensor | float = 0.0,
    heading: torch.Tensor | float = 0.0,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> RobotState:
    """A robot at rest at the given pose(s)."""

    def full(v: torch.Tensor | float) -> torch.Tensor:
        return torch.as_tensor(v, dtype=dtype, device=device).expand(batch).clone()

    zeros = torch.zeros(batch, dtype=dtype, device=device)
    return RobotState(
        full(x),
        full(y),
        full(heading),
        zeros.clone(),
        zeros.clone(),
        torch.zeros(batch, 4, dtype=dtype, device=device),
        torch.zeros(batch, 4, dtype=dtype, device=device),
    )


def slip_and_derivative(
    belt_speed: torch.Tensor, ground_speed: torch.Tensor, speed_eps: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Slip ``i = clip((u - v) / max(|u|, |v|, v_eps), -1, 1)`` and ``di/dv`` (SPEC §1.3)."""
    abs_u, abs_v = belt_speed.abs(), ground_speed.abs()
    denom = torch.clamp(torch.maximum(abs_u, abs_v), min=speed_eps)
    raw = (belt_speed - ground_speed) / denom
    # d(denom)/dv is sign(v) where |v| is the active maximum, else 0.
    ddenom = torch.where((abs_v > abs_u) & (abs_v > speed_eps), torch.sign(ground_speed), 0.0)
    draw = -1.0 / denom - raw / denom * ddenom
    slip = raw.clamp(-1.0, 1.0)
    dslip = torch.where(raw.abs() < 1.0, draw, 0.0)
    return slip, dslip


def traction_and_derivative(
    slip: torch.Tensor, c: PhysicsConstants
) -> tuple[torch.Tensor, torch.Tensor]:
    """Janosi-Hanamoto force ``F(i)`` per track (N) and ``dF/di`` (SPEC §1.3).

    ``F = sign(i) F_max g(x)``, ``g(x) = 1 - (1 - e^-x)/x``, ``x = |i| l / K``; the Taylor series
    of ``g`` and ``g'`` is used for small ``x`` where the closed form loses precision.
    """
    x = slip.abs() * c.l_over_k
    xs = torch.clamp(x, min=SERIES_X)
    ex = torch.exp(-xs)
    g_closed = 1.0 - (1.0 - ex) / xs
    dg_closed = (1.0 - ex * (1.0 + xs)) / (xs * xs)
    g_series = x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0)))
    dg_series = 0.5 - x * (1.0 / 3.0 - x * (1.0 / 8.0 - x / 30.0))
    small = x < SERIES_X
    g = torch.where(small, g_series, g_closed)
    dg = torch.where(small, dg_series, dg_closed)
    force = torch.sign(slip) * c.max_traction * g
    dforce = c.max_traction * c.l_over_k * dg
    return force, dforce


def velocity_derivatives(
    speed: torch.Tensor,
    yaw_rate: torch.Tensor,
    wheel_speed: torch.Tensor,
    resistance: torch.Tensor,
    c: PhysicsConstants,
    track_dim: int = -1,
) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...], torch.Tensor]:
    """``(dv/dt, dω/dt)``, the analytic 2×2 Jacobian ``(J11, J12, J21, J22)`` and the slips.

    ``resistance`` is the random resistance force ``R_rand`` (N), shape ``[batch]``.
    ``track_dim``: the axis of ``wheel_speed`` (and of the returned slips) that holds the four
    tracks: ``-1`` for ``[batch, 4]`` (the default), ``0`` for ``[4, batch]`` (see
    :func:`control_step`).
    """
    hb = c.half_gauge
    turn = yaw_rate * hb  # each shared term below is computed once (the same IEEE operations)
    v_left = speed - turn
    v_right = speed + turn
    ground = torch.stack((v_left, v_left, v_right, v_right), dim=track_dim)
    belt = wheel_speed * c.wheel_radius
    slip, dslip = slip_and_derivative(belt, ground, c.speed_eps)
    force, dforce = traction_and_derivative(slip, c)
    ds = dforce * dslip  # dF_k / dv_k
    s_left = ds.select(track_dim, 0) + ds.select(track_dim, 1)
    s_right = ds.select(track_dim, 2) + ds.select(track_dim, 3)
    f_left = force.select(track_dim, 0) + force.select(track_dim, 1)
    f_right = force.select(track_dim, 2) + force.select(track_dim, 3)

    th_v = torch.tanh(speed / c.speed_eps)
    th_w = torch.tanh(yaw_rate / c.yaw_rate_eps)
    rolling = c.rolling + resistance
    abs_speed = speed.abs()
    resist_v = rolling * th_v + c.drag * speed * abs_speed
    dresist_v = rolling * (1.0 - th_v * th_v) / c.speed_eps + 2.0 * c.drag * abs_speed
    resist_w = c.yaw_resistance * th_w
    dresist_w = c.yaw_resistance * (1.0 - th_w * th_w) / c.yaw_rate_eps

    s_sum = s_left + s_right
    s_diff = hb * (s_right - s_left)
    dv = (f_left + f_right - resist_v) / c.mass
    dw = (hb * (f_right - f_left) - resist_w) / c.yaw_inertia
    j11 = (s_sum - dresist_v) / c.mass
    j12 = s_diff / c.mass
    j21 = s_diff / c.yaw_inertia
    j22 = (hb * hb * s_sum - dresist_w) / c.yaw_inertia
    return dv, dw, (j11, j12, j21, j22), slip


def substep(
    state: RobotState,
    wheel_cmd: torch.Tensor,
    xi: torch.Tensor,
    resistance: torch.Tensor,
    c: PhysicsConstants,
    dt: float | None = None,
    explicit_substeps: int = 0,
    with_slip: bool = True,
    track_dim: int = -1,
) -> RobotState:
    """Advance one physics substep of ``dt`` (default ``c.dt``).

    Track response Eq. 1 (``w += xi (u - w)``), then either the linearly implicit Euler step
    ``(I - dt J) Δ = dt f`` (default) or, with ``explicit_substeps = K > 0``, ``K`` explicit
    Euler steps of ``dt / K`` (the fine reference integrator of the acceptance tests).
    The pose uses the midpoint heading of the substep and the new velocities.

    ``with_slip=False`` (implicit step only) skips the end-of-substep slip and returns
    ``state.slip`` unchanged: the next substep recomputes the slip from the velocities, so
    ``control_step`` only needs it after its last substep. ``track_dim``: see
    :func:`control_step`.
    """
    h = c.dt if dt is None else dt
    wheel = state.wheel_speed + xi * (wheel_cmd - state.wheel_speed)
    x, y, psi, v, w = state.x, state.y, state.heading, state.speed, state.yaw_rate
    if explicit_substeps > 0:
        hk = h / explicit_substeps
        slip = state.slip
        for _ in range(explicit_substeps):
            dv, dw, _, slip = velocity_derivatives(v, w, wheel, resistance, c, track_dim)
            v, w = v + hk * dv, w + hk * dw
            mid = psi + 0.5 * hk * w
            x = x + hk * v * torch.cos(mid)
            y = y + hk * v * torch.sin(mid)
            psi = psi + hk * w
        return RobotState(x, y, psi, v, w, wheel, slip)
    dv, dw, (j11, j12, j21, j22), _ = velocity_derivatives(v, w, wheel, resistance, c, track_dim)
    a11, a12, a21, a22 = 1.0 - h * j11, -h * j12, -h * j21, 1.0 - h * j22
    b1, b2 = h * dv, h * dw
    det = a11 * a22 - a12 * a21
    v = v + (b1 * a22 - a12 * b2) / det
    w = w + (a11 * b2 - a21 * b1) / det
    mid = psi + 0.5 * h * w
    x = x + h * v * torch.cos(mid)
    y = y + h * v * torch.sin(mid)
    psi = psi + h * w
    if not with_slip:
        return RobotState(x, y, psi, v, w, wheel, state.slip)
    # Slip reported at the end of the substep, consistent with the new velocities.
    turn = w * c.half_gauge
    v_left, v_right = v - turn, v + turn
    ground = torch.stack((v_left, v_left, v_right, v_right), dim=track_dim)
    slip, _ = slip_and_derivative(wheel * c.wheel_radius, ground, c.speed_eps)
    return RobotState(x, y, psi, v, w, wheel, slip)


def control_step(
    state: RobotState,
    wheel_cmd: torch.Tensor,
    xi: torch.Tensor,
    resistance: torch.Tensor,
    c: PhysicsConstants,
    explicit_substeps: int = 0,
    track_dim: int = -1,
) -> RobotState:
    """One control step: ``c.substeps`` substeps with the command held.

    Args:
        state: batched state.
        wheel_cmd: ``[batch, 4]`` commanded wheel speeds (rad/s).
        xi: ``[batch, substeps, 4]`` track-response gains (Eq. 1).
        resistance: ``[batch]`` random resistance force R_rand (N), constant over the step.
        c: precomputed constants.
        explicit_substeps: 0 for the production implicit step, K > 0 for the fine reference.
        track_dim: ``-1`` (default): the layouts above. ``0``: **tracks first**, i.e.
            ``wheel_cmd``, ``state.wheel_speed`` and ``state.slip`` are ``[4, batch]`` and
            ``xi`` is ``[substeps, 4, batch]`` (the returned state too). The same arithmetic
            (eager results are bit-identical to the default layout, transposed); it exists for
            ``torch.compile``, whose CPU kernels vectorise over the batch only when every
            operand is contiguous along it (``MiningEnv``'s compiled step: 3.1 M control
            steps/s of physics at 4096 envs on one CPU thread, bench/README.md).
    """
    if track_dim not in (-1, 0):
        raise ValueError(f"track_dim must be -1 (tracks last) or 0 (tracks first), got {track_dim}")
    last = c.substeps - 1
    for k in range(c.substeps):
        state = substep(
            state,
            wheel_cmd,
            xi[k] if track_dim == 0 else xi[:, k],
            resistance,
            c,
            explicit_substeps=explicit_substeps,
            with_slip=k == last,  # only the last substep's slip is observed (SPEC §2.3)
            track_dim=track_dim,
        )
    return state


def wheel_command(action: torch.Tensor, wheel_speed_max: float) -> torch.Tensor:
    """Eq. 10: normalised track actions in [-1, 1] -> commanded wheel speeds (rad/s).

    ``omega_cmd = omega_max (a + 1) / 2``, with ``a`` clipped to [-1, 1] first, so the command
    lies in ``[0, omega_max]`` (the tracks never reverse). Any shape, order L1 L2 R1 R2.
    """
    return wheel_speed_max * (action.clamp(-1.0, 1.0) + 1.0) * 0.5


def draw_step_noise(
    batch: int,
    params: DynamicsParams,
    episode_resistance: torch.Tensor,
    generator: torch.Generator | None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Draw one control step's random inputs: ``xi [batch, substeps, 4]`` and ``R_rand [batch]``.

    ``episode_resistance`` is ``f_rand`` (fraction of the weight, drawn per episode). White noise of
    std ``random_resistance_noise * m g`` is added per control step; the total is clamped at 0 so
    the random resistance never pushes the robot (a deviation from a literal reading of SPEC §1.3,
    where it could turn negative for f_rand < noise).
    """
    r, s = params.robot, params.soil
    xi = torch.rand(batch, r.substeps, 4, generator=generator, dtype=dtype, device=device)
    xi = r.xi_low + (r.xi_high - r.xi_low) * xi
    if not s.random_resistance:
        return xi, torch.zeros(batch, dtype=dtype, device=device)
    noise = torch.randn(batch, generator=generator, dtype=dtype, device=device)
    frac = (episode_resistance + s.random_resistance_noise * noise).clamp(min=0.0)
    return xi, frac * (r.mass * r.gravity)


def simulate(
    wheel_commands: torch.Tensor,
    seconds: float,
    params: DynamicsParams | None = None,
    seed: int = 0,
    explicit_substeps: int = 0,
) -> TensorDict:
    """Hold a batch of wheel-speed commands from rest and return the trajectory.

    Args:
        wheel_commands: ``[batch, 4]`` wheel speeds (rad/s), order L1 L2 R1 R2. Any dtype/device.
        seconds: simulated time (s); rounded down to whole 0.5 s control steps (at least one).
        params: robot/soil parameters (defaults = SPEC §1, random resistance on).
        seed: seeds the random draws. All rows share the same draws (common random numbers), so
            rows differ only by their commands and a row simulated alone gives the same result.
        explicit_substeps: 0 = production integrator; K > 0 = explicit Euler at ``dt / K``.

    Returns:
        TensorDict ``[batch, control_steps]`` with ``time`` (s), ``x``, ``y`` (m), ``heading``
        (rad), ``speed`` (m/s), ``yaw_rate`` (rad/s), ``wheel_speed`` and ``slip`` ``[..., 4]``:
        values at the end of each control step.
    """
    params = DynamicsParams() if params is None else params
    if not isinstance(params, DynamicsParams):
        raise ValueError(f"params must be a DynamicsParams, got {type(params).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if isinstance(explicit_substeps, bool) or not isinstance(explicit_substeps, numbers.Integral):
        raise ValueError(f"explicit_substeps must be an integer >= 0, got {explicit_substeps!r}")
    if explicit_substeps < 0:
        raise ValueError(f"explicit_substeps must be an integer >= 0, got {explicit_substeps!r}")
    try:
        cmd = torch.as_tensor(wheel_commands)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(
            f"wheel_commands must be a [batch, 4] array of numbers, got {wheel_commands!r}"
        ) from None
    if cmd.dtype == torch.bool or cmd.is_complex():
        raise ValueError(f"wheel_commands must be real numbers, got dtype {cmd.dtype}")
    if not cmd.is_floating_point():
        cmd = cmd.float()
    if cmd.ndim != 2 or cmd.shape[-1] != 4 or cmd.shape[0] < 1:
        raise ValueError(
            f"wheel_commands must have shape [batch, 4] with batch >= 1, got {tuple(cmd.shape)}"
        )
    if not torch.isfinite(cmd).all():
        raise ValueError("wheel_commands contains NaN or inf")
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a positive finite number, got {seconds!r}")
    c = PhysicsConstants.from_params(params)
    steps = max(1, int(seconds / c.control_dt + 1e-9))
    batch, dtype, device = cmd.shape[0], cmd.dtype, cmd.device
    gen = torch.Generator(device="cpu").manual_seed(int(seed))
    f_rand = torch.rand(1, generator=gen) * params.soil.random_resistance_max
    state = initial_state(batch, dtype=dtype, device=device)
    records = []
    for _ in range(steps):
        xi, res = draw_step_noise(1, params, f_rand, gen)
        xi = xi.to(dtype=dtype, device=device).expand(batch, -1, -1)
        res = res.to(dtype=dtype, device=device).expand(batch)
        state = control_step(state, cmd, xi, res, c, explicit_substeps=explicit_substeps)
        records.append(state)
    stack = RobotState(*(torch.stack(items, dim=1) for items in zip(*records, strict=True)))
    time = torch.arange(1, steps + 1, dtype=dtype, device=device) * c.control_dt
    return TensorDict(
        {
            "time": time.expand(batch, steps),
            "x": stack.x,
            "y": stack.y,
            "heading": stack.heading,
            "speed": stack.speed,
            "yaw_rate": stack.yaw_rate,
            "wheel_speed": stack.wheel_speed,
            "slip": stack.slip,
        },
        batch_size=[batch, steps],
        device=device,
    )
