"""Batched scenario generation (SPEC §4 and the test layouts of §6).

A :class:`Layout` row holds everything that defines one episode: start pose, waypoint targets,
obstacles (with a validity mask so layouts of different obstacle counts share one tensor) and the
step budget. All sampling is batched in torch and driven by a ``torch.Generator``.

Frames: the world frame has the origin at the nominal start; angles are radians internally and
degrees in :class:`~deepsea_rl.config.ScenarioConfig`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import torch
from tensordict import TensorDictBase, tensorclass

from deepsea_rl.config import SCENARIOS, RobotParams, ScenarioConfig

__all__ = [
    "KIND_IDS",
    "LAYOUT_FIELDS",
    "TEST_PATHS",
    "PathShape",
    "Layout",
    "endpoint_clearance",
    "sample_layouts",
    "sample_directional_layouts",
    "path_layouts",
    "path_shape",
    "path_waypoints",
    "blocks_segment",
    "layout_from_td",
    "save_failures",
    "load_failures",
    "shortest_path_lengths",
]

KIND_IDS = {"free": 0, "roe": 1, "ope": 2, "path": 3}
LAYOUT_FIELDS = (
    "start",
    "waypoints",
    "num_waypoints",
    "obstacles",
    "obstacle_mask",
    "max_steps",
    "kind",
)


class PathShape(NamedTuple):
    """A SPEC §6 test path ``y = amplitude sin(2π x / wavelength)`` (m); straight: amplitude 0."""

    amplitude: float
    wavelength: float

    @property
    def min_radius(self) -> float:
        """Smallest turn radius (m), at the crests: ``1 / (A (2π/λ)^2)``; ``inf`` if straight."""
        curvature = self.amplitude * (2 * math.pi / self.wavelength) ** 2
        return math.inf if curvature == 0 else 1.0 / curvature


#: The single definition of the test paths (SPEC §6), x in [0, 100] m, waypoints every 10 m.
#: ``s_path``: one full S, min radius 25 m; ``s_tight`` (beyond the paper): min radius 6.3 m.
TEST_PATHS: dict[str, PathShape] = {
    "straight": PathShape(0.0, math.inf),
    "s_path": PathShape(10.0, 100.0),
    "s_tight": PathShape(10.0, 50.0),
}


def path_shape(
    kind: str, amplitude: float | None = None, wavelength: float | None = None
) -> PathShape:
    """``TEST_PATHS[kind]`` with optional overrides; an unknown ``kind`` raises ``ValueError``."""
    if kind not in TEST_PATHS:
        raise ValueError(f"unknown path {kind!r}; choose from {list(TEST_PATHS)}")
    base = TEST_PATHS[kind]
    return PathShape(
        base.amplitude if amplitude is None else float(amplitude),
        base.wavelength if wavelength is None else float(wavelength),
    )


@tensorclass
class Layout:
    """A batch of episode layouts (leading dim = batch).

    Fields: ``start`` [B, 3] (x m, y m, heading rad); ``waypoints`` [B, P, 2] m (the last valid
    one is the goal); ``num_waypoints`` [B] int64; ``obstacles`` [B, N, 3] (x m, y m, radius m);
    ``obstacle_mask`` [B, N] bool; ``max_steps`` [B] int64 control steps; ``kind`` [B] int64
    (see ``KIND_IDS``).
    """

    start: torch.Tensor
    waypoints: torch.Tensor
    num_waypoints: torch.Tensor
    obstacles: torch.Tensor
    obstacle_mask: torch.Tensor
    max_steps: torch.Tensor
    kind: torch.Tensor

    @property
    def goal(self) -> torch.Tensor:
        """[B, 2] final waypoint (m)."""
        idx = (self.num_waypoints - 1).clamp(min=0)
        return self.waypoints[torch.arange(idx.shape[0], device=idx.device), idx]


def endpoint_clearance(cfg: ScenarioConfig, robot: RobotParams) -> float:
    """Minimum obstacle-surface distance to start and target: R_eff + D_safe + margin (m)."""
    return robot.effective_radius + robot.safety_distance + cfg.endpoint_clearance


def _uniform(n: int, low: float, high: float, gen: torch.Generator, device) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=gen, device=device)


def _deg(pair: tuple[float, float]) -> tuple[float, float]:
    return math.radians(pair[0]), math.radians(pair[1])


def blocks_segment(
    start: torch.Tensor, target: torch.Tensor, obstacle: torch.Tensor
) -> torch.Tensor:
    """True where the disc ``obstacle [..., 3]`` intersects the segment start -> target [..., 2]."""
    seg = target - start
    rel = obstacle[..., :2] - start
    t = ((rel * seg).sum(-1) / (seg * seg).sum(-1).clamp(min=1e-12)).clamp(0.0, 1.0)
    closest = start + t.unsqueeze(-1) * seg
    return (obstacle[..., :2] - closest).norm(dim=-1) <= obstacle[..., 2]


def _surface_distance(points: torch.Tensor, obstacles: torch.Tensor) -> torch.Tensor:
    """[B, N] distance from points [B, 2] to obstacle surfaces [B, N, 3]."""
    return (obstacles[..., :2] - points.unsqueeze(1)).norm(dim=-1) - obstacles[..., 2]


def _random_obstacles(
    n: int,
    k: int,
    cfg: ScenarioConfig,
    gen: torch.Generator,
    device,
    frame_angle: torch.Tensor,
) -> torch.Tensor:
    """ROE obstacles [n, k, 3]: R ~ U(R range), angle ~ frame + U(angle range), rho as SPEC §4."""
    r_lo, r_hi = cfg.obstacle_radius
    a_lo, a_hi = _deg(cfg.obstacle_angle_deg)
    radius = _uniform(n * k, r_lo, r_hi, gen, device).view(n, k)
    angle = _uniform(n * k, a_lo, a_hi, gen, device).view(n, k) + frame_angle.unsqueeze(-1)
    lo = radius + cfg.obstacle_margin
    hi = cfg.target_distance - radius - cfg.obstacle_margin
    rho = lo + (hi - lo) * torch.rand(n, k, generator=gen, device=device)
    return torch.stack((rho * torch.cos(angle), rho * torch.sin(angle), radius), dim=-1)


def _blocking_obstacle(
    start: torch.Tensor, target: torch.Tensor, cfg: ScenarioConfig, gen: torch.Generator
) -> torch.Tensor:
    """OPE's first obstacle [n, 3] on the start-target line (Eq. 16, in the start's frame).

    For centre distance rho (from the start) its bearing is drawn within ±arcsin(R/rho) of the
    start-target bearing, so the disc always intersects the start-target segment.
    """
    n, device = start.shape[0], start.device
    seg = target - start
    dist = seg.norm(dim=-1)
    bearing = torch.atan2(seg[:, 1], seg[:, 0])
    r_lo, r_hi = cfg.obstacle_radius
    radius = _uniform(n, r_lo, r_hi, gen, device)
    lo = radius + cfg.obstacle_margin
    hi = (dist - radius - cfg.obstacle_margin).clamp(min=lo)
    rho = lo + (hi - lo) * torch.rand(n, generator=gen, device=device)
    half = torch.asin((radius / rho).clamp(max=1.0))
    angle = bearing + half * (2.0 * torch.rand(n, generator=gen, device=device) - 1.0)
    return torch.stack(
        (start[:, 0] + rho * torch.cos(angle), start[:, 1] + rho * torch.sin(angle), radius), dim=-1
    )


def _resample_until_clear(
    obstacles: torch.Tensor,
    start: torch.Tensor,
    target: torch.Tensor,
    clearance: float,
    redraw,
    cfg: ScenarioConfig,
) -> torch.Tensor:
    """Redraw obstacles closer than ``clearance`` (surface) to start or target; raise if stuck."""
    for _ in range(cfg.max_resample):
        bad = (_surface_distance(start[:, :2], obstacles) < clearance) | (
            _surface_distance(target, obstacles) < clearance
        )
        if not bad.any():
            return obstacles
        obstacles = torch.where(bad.unsqueeze(-1), redraw(), obstacles)
    raise ValueError(
        f"could not place obstacles at least {clearance:.3f} m from start and target in "
        f"{cfg.max_resample} rounds; loosen ScenarioConfig (obstacle_radius={cfg.obstacle_radius}, "
        f"obstacle_margin={cfg.obstacle_margin}, endpoint_clearance={cfg.endpoint_clearance})"
    )


def _obstacle_layouts(
    start: torch.Tensor,
    target: torch.Tensor,
    frame_angle: torch.Tensor,
    ope: torch.Tensor,
    cfg: ScenarioConfig,
    robot: RobotParams,
    gen: torch.Generator,
) -> torch.Tensor:
    """Obstacles [n, N, 3] for rows where ``ope`` picks OPE (first one blocking) or ROE."""
    n, k, device = start.shape[0], cfg.num_obstacles, start.device
    clearance = endpoint_clearance(cfg, robot)

    def redraw() -> torch.Tensor:
        return _random_obstacles(n, k, cfg, gen, device, frame_angle)

    obstacles = _resample_until_clear(redraw(), start, target, clearance, redraw, cfg)
    if k > 0 and bool(ope.any()):
        # Eq. 16 in the start's frame (always blocks), or literally from the origin
        frame_origin = torch.zeros_like(start[:, :2]) if cfg.ope_from_origin else start[:, :2]

        def redraw_first() -> torch.Tensor:
            return _blocking_obstacle(frame_origin, target, cfg, gen).unsqueeze(1)

        first = _resample_until_clear(redraw_first(), start, target, clearance, redraw_first, cfg)
        obstacles = obstacles.clone()
        obstacles[:, 0] = torch.where(ope.unsqueeze(-1), first[:, 0], obstacles[:, 0])
    return obstacles


def _make_layout(
    start: torch.Tensor,
    waypoints: torch.Tensor,
    obstacles: torch.Tensor,
    mask: torch.Tensor,
    max_steps: int | torch.Tensor,
    kind: torch.Tensor,
) -> Layout:
    n = start.shape[0]
    device = start.device
    max_steps = torch.as_tensor(max_steps, dtype=torch.int64, device=device).expand(n).clone()
    return Layout(
        start=start,
        waypoints=waypoints,
        num_waypoints=torch.full((n,), waypoints.shape[1], dtype=torch.int64, device=device),
        obstacles=obstacles,
        obstacle_mask=mask,
        max_steps=max_steps,
        kind=kind,
        batch_size=[n],
    )


def sample_layouts(
    scenario: str,
    n: int,
    generator: torch.Generator,
    cfg: ScenarioConfig | None = None,
    robot: RobotParams | None = None,
    max_steps: int = 600,
    device: torch.device | str | None = None,
) -> Layout:
    """Sample ``n`` training layouts of ``scenario`` ('free', 'roe', 'ope' or 'dte').

    Start uniform in a disc of ``start_radius`` around the origin with heading in
    ``start_heading_deg``; target ``target_distance`` from the origin at a bearing in
    ``target_angle_deg``. 'free' has no obstacles (mask all False, same tensor shapes).
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {list(SCENARIOS)}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"number of layouts must be an integer >= 1, got {n!r}")
    cfg = cfg or ScenarioConfig()
    robot = robot or RobotParams()
    device = torch.device(device) if device is not None else generator.device
    radius = cfg.start_radius * torch.sqrt(torch.rand(n, generator=generator, device=device))
    phi = _uniform(n, 0.0, 2 * math.pi, generator, device)
    h_lo, h_hi = _deg(cfg.start_heading_deg)
    start = torch.stack(
        (
            radius * torch.cos(phi),
            radius * torch.sin(phi),
            _uniform(n, h_lo, h_hi, generator, device),
        ),
        dim=-1,
    )
    t_lo, t_hi = _deg(cfg.target_angle_deg)
    theta = _uniform(n, t_lo, t_hi, generator, device)
    target = cfg.target_distance * torch.stack((torch.cos(theta), torch.sin(theta)), dim=-1)
    if scenario == "dte":
        ope = torch.rand(n, generator=generator, device=device) < cfg.ope_probability
    else:
        ope = torch.full((n,), scenario == "ope", device=device)
    frame = torch.zeros(n, device=device)
    obstacles = _obstacle_layouts(start, target, frame, ope, cfg, robot, generator)
    mask = torch.full(obstacles.shape[:2], scenario != "free", dtype=torch.bool, device=device)
    kind = torch.where(ope, KIND_IDS["ope"], KIND_IDS["roe"])
    if scenario == "free":
        kind = torch.full_like(kind, KIND_IDS["free"])
    return _make_layout(start, target.unsqueeze(1), obstacles, mask, max_steps, kind)


def sample_directional_layouts(
    direction_deg: float | torch.Tensor,
    n: int,
    generator: torch.Generator,
    cfg: ScenarioConfig | None = None,
    robot: RobotParams | None = None,
    max_steps: int = 600,
    position_jitter: float = 1.0,
    heading_jitter_deg: float = 10.0,
    obstructed: bool = True,
    device: torch.device | str | None = None,
) -> Layout:
    """OPE-style layouts with a chosen target bearing (multi-directional test, SPEC §6).

    The robot starts at the origin, heading 0, jittered by ±``position_jitter`` m per coordinate
    and ±``heading_jitter_deg``; the target is ``target_distance`` away at ``direction_deg``
    (scalar or [n] tensor). The obstacle field is the ROE/OPE field rotated so that its angular
    range is centred on the target bearing; with ``obstructed`` the first obstacle blocks the line.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"number of layouts must be an integer >= 1, got {n!r}")
    if position_jitter < 0 or heading_jitter_deg < 0:
        raise ValueError(
            f"jitter must be non-negative, got position_jitter={position_jitter!r}, "
            f"heading_jitter_deg={heading_jitter_deg!r}"
        )
    cfg = cfg or ScenarioConfig()
    robot = robot or RobotParams()
    device = torch.device(device) if device is not None else generator.device
    bearing = torch.deg2rad(torch.as_tensor(direction_deg, dtype=torch.float32, device=device))
    bearing = bearing.expand(n).clone()
    start = _jittered_start(n, 0.0, position_jitter, heading_jitter_deg, generator, device)
    target = cfg.target_distance * torch.stack((torch.cos(bearing), torch.sin(bearing)), dim=-1)
    a_lo, a_hi = _deg(cfg.obstacle_angle_deg)
    frame = bearing - 0.5 * (a_lo + a_hi)  # centre the obstacle sector on the target bearing
    ope = torch.full((n,), obstructed, device=device)
    obstacles = _obstacle_layouts(start, target, frame, ope, cfg, robot, generator)
    mask = torch.ones(obstacles.shape[:2], dtype=torch.bool, device=device)
    kind = torch.full((n,), KIND_IDS["ope" if obstructed else "roe"], device=device)
    return _make_layout(start, target.unsqueeze(1), obstacles, mask, max_steps, kind)


def _jittered_start(
    n: int,
    heading: float | torch.Tensor,
    position_jitter: float,
    heading_jitter_deg: float,
    gen: torch.Generator,
    device,
) -> torch.Tensor:
    xy = position_jitter * (2.0 * torch.rand(n, 2, generator=gen, device=device) - 1.0)
    dh = math.radians(heading_jitter_deg) * (
        2.0 * torch.rand(n, generator=gen, device=device) - 1.0
    )
    return torch.cat((xy, (torch.as_tensor(heading, device=device) + dh).unsqueeze(-1)), dim=-1)


def path_waypoints(
    kind: str,
    length: float = 100.0,
    spacing: float = 10.0,
    amplitude: float | None = None,
    wavelength: float | None = None,
    include_start: bool = False,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Waypoints [P, 2] (m) every ``spacing`` m in x from the start (0, 0) to ``length``.

    ``kind`` names a :data:`TEST_PATHS` entry: ``y = amplitude sin(2π x / wavelength)`` with the
    entry's parameters unless ``amplitude`` / ``wavelength`` override them ('straight': the x
    axis). The start row (0, 0) is left out unless ``include_start``; a last, shorter interval
    ends the path exactly at ``length`` when it is not a multiple of ``spacing``. This is the
    single definition of the test paths (``deepsea_rl.metrics`` builds its references from it).
    """
    shape = path_shape(kind, amplitude, wavelength)
    if not (length > 0 and spacing > 0 and shape.wavelength > 0):
        raise ValueError(
            f"path length, spacing and wavelength must be positive, got length={length!r}, "
            f"spacing={spacing!r}, wavelength={shape.wavelength!r}"
        )
    count = int(math.floor(length / spacing + 1e-9))
    xs = torch.arange(count + 1, dtype=torch.float64) * spacing
    if length - xs[-1].item() > 1e-9 * max(1.0, length):
        xs = torch.cat([xs, torch.tensor([float(length)], dtype=torch.float64)])
    if shape.amplitude == 0 or math.isinf(shape.wavelength):
        ys = torch.zeros_like(xs)
    else:
        ys = shape.amplitude * torch.sin(2 * math.pi * xs / shape.wavelength)
    points = torch.stack((xs, ys), dim=-1)
    if not include_start:
        points = points[1:]
    return points.to(dtype=dtype, device=device)


def path_layouts(
    kind: str,
    n: int,
    generator: torch.Generator,
    steps_per_100m: int = 600,
    position_jitter: float = 1.0,
    heading_jitter_deg: float = 10.0,
    num_obstacles: int = 0,
    device: torch.device | str | None = None,
    **path_kwargs: float,
) -> Layout:
    """Path-following layouts: waypoints of :func:`path_waypoints`, no obstacles (SPEC §6).

    ``kind``: a :data:`TEST_PATHS` name (``straight``, ``s_path``, ``s_tight``). The start is
    jittered around (0, 0) with the path's initial tangent as nominal heading; the budget is
    ``steps_per_100m`` per 100 m of path length (arc length of the waypoint polyline).
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"number of layouts must be an integer >= 1, got {n!r}")
    device = torch.device(device) if device is not None else generator.device
    wp = path_waypoints(kind, **path_kwargs).to(device)
    shape = path_shape(kind, path_kwargs.get("amplitude"), path_kwargs.get("wavelength"))
    heading0 = math.atan(shape.amplitude * 2 * math.pi / shape.wavelength)  # tangent at x = 0
    start = _jittered_start(n, heading0, position_jitter, heading_jitter_deg, generator, device)
    pts = torch.cat((torch.zeros(1, 2, device=device), wp))
    path_len = float((pts[1:] - pts[:-1]).norm(dim=-1).sum())
    budget = int(math.ceil(steps_per_100m * path_len / 100.0))
    obstacles = torch.zeros(n, num_obstacles, 3, device=device)
    mask = torch.zeros(n, num_obstacles, dtype=torch.bool, device=device)
    kind_t = torch.full((n,), KIND_IDS["path"], device=device)
    return _make_layout(start, wp.expand(n, -1, -1).clone(), obstacles, mask, budget, kind_t)


# --------------------------------------------------------------------------------------------
# layout I/O and a reachability check
# --------------------------------------------------------------------------------------------
def layout_from_td(td: TensorDictBase) -> Layout:
    """Rebuild a :class:`Layout` from its saved TensorDict (``load_rollout(...)["layout"]``)."""
    return Layout(**{k: td.get(k).clone() for k in LAYOUT_FIELDS}, batch_size=td.batch_size)


def save_failures(layout: Layout, failed_mask: torch.Tensor, path: str | Path, **extra) -> int:
    """Save the Layout rows where ``failed_mask`` is True (and per-row ``extra`` tensors).

    Written with ``torch.save`` as a plain dict of tensors (``start``, ``waypoints``,
    ``num_waypoints``, ``obstacles``, ``obstacle_mask``, ``max_steps``, ``kind`` + extras);
    reload with :func:`load_failures`. Returns the number of rows saved.
    """
    mask = failed_mask.reshape(-1).to(torch.bool).cpu()
    rows = layout[mask.to(layout.start.device)].cpu()
    data = {f: getattr(rows, f).clone() for f in LAYOUT_FIELDS}
    for k, v in extra.items():
        data[k] = torch.as_tensor(v).cpu()[mask].clone()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(data, path)
    return int(mask.sum())


def load_failures(path: str | Path) -> tuple[Layout, dict[str, torch.Tensor]]:
    """Reload :func:`save_failures` output: ``(Layout, extras dict)``."""
    data = torch.load(Path(path), weights_only=True)
    n = data["start"].shape[0]
    layout = Layout(**{f: data[f] for f in LAYOUT_FIELDS}, batch_size=[n])
    return layout, {k: v for k, v in data.items() if k not in LAYOUT_FIELDS}


def shortest_path_lengths(
    layout: Layout, robot: RobotParams | None = None, resolution: float = 1.0, extent: float = 130
) -> torch.Tensor:
    """Grid geodesic length (m) start -> goal for a disc robot of radius R_eff; inf if cut off.

    Free cells are those whose centre is more than R_eff from every obstacle surface (the env's
    collision rule); distances propagate with 8-neighbour steps (error below ~8 %).
    """
    robot = robot or RobotParams()
    n = layout.batch_size[0]
    ticks = torch.arange(-extent, extent + 1e-6, resolution)
    gx, gy = torch.meshgrid(ticks, ticks, indexing="xy")
    pts = torch.stack((gx, gy), dim=-1).view(1, -1, 1, 2)
    obs = layout.obstacles.cpu().view(n, 1, -1, 3)
    surf = (pts - obs[..., :2]).norm(dim=-1) - obs[..., 2]
    surf = torch.where(layout.obstacle_mask.cpu().view(n, 1, -1), surf, math.inf)
    free = (surf.min(dim=-1).values > robot.effective_radius).view(n, *gx.shape)
    size = ticks.numel()

    def cell(p: torch.Tensor) -> torch.Tensor:
        return ((p + extent) / resolution).round().long().clamp(0, size - 1)

    dist = torch.full((n, size, size), math.inf)
    s = cell(layout.start[:, :2].cpu())
    rows = torch.arange(n)
    dist[rows, s[:, 1], s[:, 0]] = 0.0
    steps = [(dy, dx, resolution * math.hypot(dx, dy)) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    steps = [t for t in steps if t[2] > 0]
    pad = torch.full((n, size + 2, size + 2), math.inf)
    for _ in range(4 * size):
        pad[:, 1:-1, 1:-1] = dist
        new = dist
        for dy, dx, w in steps:
            shifted = pad[:, 1 + dy : 1 + dy + size, 1 + dx : 1 + dx + size] + w
            new = torch.minimum(new, shifted)
        new = torch.where(free, new, math.inf)
        new[rows, s[:, 1], s[:, 0]] = 0.0
        if torch.equal(new, dist):
            break
        dist = new
    g = cell(layout.goal.cpu())
    return dist[rows, g[:, 1], g[:, 0]]
