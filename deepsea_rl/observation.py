"""Pure functions for the relative quantities (Eqs. 6-8) and the 12-value observation (Eq. 9).

Beyond SPEC (opt-in, ``env.observed_obstacles = k > 1``): the observation gains ``(D_RO_j,
φ_RO_j)`` for the 2nd ... k-th nearest obstacle, appended after the 12 SPEC values and
normalised like ``(D_RO, φ_RO)`` (:func:`observation_dim`, :func:`next_nearest_obstacles`).
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "OBSERVATION_NAMES",
    "wrap_angle",
    "relative_bearing",
    "nearest_obstacle",
    "nearest_obstacles",
    "next_nearest_obstacles",
    "build_observation",
    "observation_dim",
    "observed_obstacles_of",
    "SPEC_OBS_DIM",
    "sensor_noise",
]

OBSERVATION_NAMES = (
    "D_RT",
    "D_RO",
    "phi_RT",
    "phi_RO",
    "V_L",
    "V_R",
    "A_x",
    "A_omega",
    "slip_L1",
    "slip_L2",
    "slip_R1",
    "slip_R2",
)


#: Width of SPEC §2.3's observation (Eq. 9); one obstacle observed.
SPEC_OBS_DIM = 12


def observation_dim(observed_obstacles: int = 1) -> int:
    """Observation width with the ``observed_obstacles`` nearest obstacles: ``12 + 2 (k - 1)``."""
    if (
        isinstance(observed_obstacles, bool)
        or not isinstance(observed_obstacles, int)
        or observed_obstacles < 1
    ):
        raise ValueError(f"observed_obstacles must be an integer >= 1, got {observed_obstacles!r}")
    return SPEC_OBS_DIM + 2 * (observed_obstacles - 1)


def observed_obstacles_of(obs_dim: int) -> int:
    """The inverse of :func:`observation_dim`: ``k`` of a width ``12 + 2 (k - 1)`` (ValueError
    for any other width)."""
    if (
        isinstance(obs_dim, bool)
        or not isinstance(obs_dim, int)
        or obs_dim < SPEC_OBS_DIM
        or (obs_dim - SPEC_OBS_DIM) % 2
    ):
        raise ValueError(
            f"observation width {obs_dim!r} is not 12 + 2 (k - 1) for k >= 1 observed obstacles"
        )
    return (obs_dim - SPEC_OBS_DIM) // 2 + 1


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wrap into [-π, π]: ``a - 2π round(a / 2π)`` (Eq. 8)."""
    return angle - 2.0 * math.pi * torch.round(angle / (2.0 * math.pi))


def relative_bearing(
    robot_xy: torch.Tensor, heading: torch.Tensor, point_xy: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance (m) and angle ``wrap(ψ - atan2(Δy, Δx))`` (rad) from the robot to points.

    ``robot_xy`` [B, 2], ``heading`` [B], ``point_xy`` [B, 2] or [B, N, 2] (then outputs [B, N]).
    """
    if point_xy.ndim == robot_xy.ndim + 1:
        robot_xy, heading = robot_xy.unsqueeze(-2), heading.unsqueeze(-1)
    delta = point_xy - robot_xy
    dist = delta.norm(dim=-1)
    angle = wrap_angle(heading - torch.atan2(delta[..., 1], delta[..., 0]))
    return dist, angle


def _surface_and_bearing(
    robot_xy: torch.Tensor,
    heading: torch.Tensor,
    obstacles_xy: torch.Tensor,
    radius: torch.Tensor,
    mask: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(surface distance [B, M] (m; +inf where masked), bearing [B, M] (rad))``."""
    dist, angle = relative_bearing(robot_xy, heading, obstacles_xy)
    return torch.where(mask, dist - radius, math.inf), angle


def _pick(
    surface: torch.Tensor, angle: torch.Tensor, detection_radius: float, none_angle: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The smallest ``surface`` per row: ``(D [B], φ [B], its column [B], detected [B])``."""
    # argmin + gather rather than min(dim=): the latter is ~1000x slower on tiny [B, 3] inputs
    # with 2 intra-op threads on a busy CPU (measured in bench/env_throughput.py)
    idx = surface.argmin(dim=-1)
    d_min = surface.gather(-1, idx.unsqueeze(-1)).squeeze(-1)
    detected = d_min < detection_radius
    phi = angle.gather(-1, idx.unsqueeze(-1)).squeeze(-1)
    d = torch.where(detected, d_min, detection_radius)
    return d, torch.where(detected, phi, none_angle), idx, detected


def _later_picks(
    surface: torch.Tensor,
    angle: torch.Tensor,
    first: torch.Tensor,
    count: int,
    detection_radius: float,
    none_angle: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(D [B, count], φ [B, count])`` of the picks after column ``first`` [B], each one left
    out once picked (:func:`_pick`'s rules)."""
    cols = torch.arange(surface.shape[-1], device=surface.device)
    taken = cols == first.unsqueeze(-1)
    ds, phis = [], []
    for _ in range(count):
        surface = torch.where(taken, math.inf, surface)
        d, phi, idx, _ = _pick(surface, angle, detection_radius, none_angle)
        ds.append(d)
        phis.append(phi)
        taken = cols == idx.unsqueeze(-1)
    return torch.stack(ds, dim=-1), torch.stack(phis, dim=-1)


def nearest_obstacle(
    robot_xy: torch.Tensor,
    heading: torch.Tensor,
    obstacles_xy: torch.Tensor,
    radius: torch.Tensor,
    mask: torch.Tensor,
    detection_radius: float,
    none_angle: float = math.pi / 2,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nearest obstacle by surface distance within ``detection_radius`` (Eqs. 6-7, §2.2.2).

    Returns ``(D_RO [B], φ_RO [B], index [B])``; where no valid obstacle has a surface distance
    below ``detection_radius``, ``D_RO = detection_radius``, ``φ_RO = none_angle`` and index -1.
    """
    batch = robot_xy.shape[0]
    if obstacles_xy.shape[-2] == 0:
        full = torch.full((batch,), detection_radius, dtype=robot_xy.dtype, device=robot_xy.device)
        return (
            full,
            torch.full_like(full, none_angle),
            torch.full((batch,), -1, dtype=torch.int64, device=robot_xy.device),
        )
    surface, angle = _surface_and_bearing(robot_xy, heading, obstacles_xy, radius, mask)
    d_ro, phi, idx, detected = _pick(surface, angle, detection_radius, none_angle)
    return d_ro, phi, torch.where(detected, idx, -1)


def nearest_obstacles(
    robot_xy: torch.Tensor,
    heading: torch.Tensor,
    obstacles_xy: torch.Tensor,
    radius: torch.Tensor,
    mask: torch.Tensor,
    detection_radius: float,
    count: int,
    none_angle: float = math.pi / 2,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``count`` nearest obstacles from one distance computation (``env.observed_obstacles``).

    Returns ``(D_RO [B], φ_RO [B], D [B, count - 1], φ [B, count - 1])``: the first two exactly
    :func:`nearest_obstacle`'s, then the 2nd ... ``count``-th nearest as
    :func:`next_nearest_obstacles` gives them.
    """
    if obstacles_xy.shape[-2] == 0 or count == 1:
        d_ro, phi_ro, nearest = nearest_obstacle(
            robot_xy, heading, obstacles_xy, radius, mask, detection_radius, none_angle
        )
        more_d, more_phi = next_nearest_obstacles(
            robot_xy,
            heading,
            obstacles_xy,
            radius,
            mask,
            detection_radius,
            nearest,
            count - 1,
            none_angle,
        )
        return d_ro, phi_ro, more_d, more_phi
    surface, angle = _surface_and_bearing(robot_xy, heading, obstacles_xy, radius, mask)
    d_ro, phi_ro, idx, _ = _pick(surface, angle, detection_radius, none_angle)
    more_d, more_phi = _later_picks(surface, angle, idx, count - 1, detection_radius, none_angle)
    return d_ro, phi_ro, more_d, more_phi


def next_nearest_obstacles(
    robot_xy: torch.Tensor,
    heading: torch.Tensor,
    obstacles_xy: torch.Tensor,
    radius: torch.Tensor,
    mask: torch.Tensor,
    detection_radius: float,
    nearest: torch.Tensor,
    count: int,
    none_angle: float = math.pi / 2,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(D [B, count], φ [B, count])`` of the 2nd ... ``count + 1``-th nearest obstacle.

    Same rules as :func:`nearest_obstacle` (surface distance, detection within
    ``detection_radius``, else ``D = detection_radius`` and ``φ = none_angle``), after the
    obstacle ``nearest`` [B] (its index, -1 for none) and each one picked before are left out.
    """
    batch = robot_xy.shape[0]
    if obstacles_xy.shape[-2] == 0 or count == 0:
        d_out = torch.full(
            (batch, count), detection_radius, dtype=robot_xy.dtype, device=robot_xy.device
        )
        return d_out, torch.full_like(d_out, none_angle)
    surface, angle = _surface_and_bearing(robot_xy, heading, obstacles_xy, radius, mask)
    return _later_picks(surface, angle, nearest, count, detection_radius, none_angle)


def build_observation(
    d_rt: torch.Tensor,
    d_ro: torch.Tensor,
    phi_rt: torch.Tensor,
    phi_ro: torch.Tensor,
    v_left: torch.Tensor,
    v_right: torch.Tensor,
    acc_x: torch.Tensor,
    acc_w: torch.Tensor,
    slip: torch.Tensor,
    more_d: torch.Tensor | None = None,
    more_phi: torch.Tensor | None = None,
) -> torch.Tensor:
    """Stack and normalise Eq. 9 into [B, 12], every entry clipped to [-1, 1].

    ``more_d``, ``more_phi`` [B, m] (m, rad; opt-in beyond SPEC): further obstacles, appended
    as ``(D_j / 15 - 1, φ_j / π)`` pairs, giving [B, 12 + 2 m].
    """
    obs = torch.cat(
        (
            torch.stack(
                (
                    d_rt / 50.0 - 1.0,
                    d_ro / 15.0 - 1.0,
                    phi_rt / math.pi,
                    phi_ro / math.pi,
                    v_left / 0.5 - 1.0,
                    v_right / 0.5 - 1.0,
                    (acc_x + 0.4) / 4.8,
                    acc_w / 2.2,
                ),
                dim=-1,
            ),
            slip,
        ),
        dim=-1,
    )
    if more_d is not None:
        pairs = torch.stack((more_d / 15.0 - 1.0, more_phi / math.pi), dim=-1)
        obs = torch.cat((obs, pairs.flatten(-2)), dim=-1)
    return obs.clamp(-1.0, 1.0)


def sensor_noise(
    shape: tuple[int, ...],
    mu: float,
    generator: torch.Generator | None,
    device=None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Eq. 5 noise ``μ · clip(N(0, 1), -1, 1)`` of the given shape (m)."""
    z = torch.randn(shape, generator=generator, device=device, dtype=dtype)
    return mu * z.clamp(-1.0, 1.0)
