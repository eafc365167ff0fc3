"""Pure, batched evaluation metrics on robot trajectories (SPEC.md §6).

Every function is a plain torch function of tensors: no environment, no state, no I/O.
Conventions used throughout:

* positions are in metres in the world frame, ``x`` forward (heading 0), ``y`` to the left
  (counter-clockwise positive), as everywhere in ``deepsea_rl``;
* ``B`` = trials, ``T`` = control steps, ``P`` = polyline vertices, ``N`` = obstacles,
  ``K`` = repeated runs of one layout;
* a ``mask`` / ``valid_mask`` of shape ``[B, T]`` (bool) marks the steps that belong to the
  trial (``True`` = counted). ``None`` means every step is valid. Masked-out steps never
  influence a result, whatever values they hold (NaN included).
* A per-trial mean over zero valid steps is ``NaN`` (so that it can't silently pass as a
  perfect score); a minimum over nothing is ``+inf``.

Reference paths (SPEC.md §6, defined once in :data:`deepsea_rl.scenarios.TEST_PATHS`): waypoints
every 10 m for the straight 100 m line, the S path ``y = 10 sin(2 pi x / 100)`` and the tight S
path ``y = 10 sin(2 pi x / 50)``; deviations are measured against :func:`dense_reference`, a
finely sampled version of the true curve, never against the 10 m waypoint chords.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from deepsea_rl.scenarios import TEST_PATHS, path_waypoints

__all__ = [
    "masked_mean",
    "polyline_distance",
    "deviation_metrics",
    "trajectory_deviation",
    "rms_deviation",
    "max_deviation",
    "average_speed",
    "clearance_per_obstacle",
    "min_clearance",
    "neighbour_gap",
    "OUTCOMES",
    "classify_outcome",
    "completion_counts",
    "pass_side",
    "control_smoothness",
    "trajectory_spread",
    "straight_path",
    "s_path",
    "s_tight",
    "dense_reference",
]

# Upper bound on the number of (point, segment) pairs materialised at once by
# polyline_distance (~16 MB per float32 temporary).
_PAIR_BUDGET = 1 << 22
# Block-pruned search of long shared polylines: segments per block, blocks searched per point.
_BLOCK = 25
_KEEP = 4


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def _full_mask(x: Tensor, mask: Tensor | None) -> Tensor:
    """``mask`` as bool of ``x``'s shape (all ``True`` when ``None``)."""
    if mask is None:
        return torch.ones(x.shape, dtype=torch.bool, device=x.device)
    mask = mask.to(device=x.device, dtype=torch.bool)
    if mask.shape != x.shape:
        mask = mask.expand(x.shape)
    return mask


def _squeeze_last_one(x: Tensor, ndim: int) -> Tensor:
    """``[B, T, 1]`` -> ``[B, T]``: drop a trailing singleton dim if ``x`` has ``ndim + 1`` dims."""
    if x.dim() == ndim + 1 and x.shape[-1] == 1:
        return x.squeeze(-1)
    return x


def masked_mean(x: Tensor, mask: Tensor | None = None, dim: int = -1) -> Tensor:
    """Mean of ``x`` over ``dim`` counting only ``mask`` entries; ``NaN`` where none is valid.

    Args:
        x: values, any shape.
        mask: bool, broadcastable to ``x``; ``None`` = all valid.
        dim: reduced dimension.

    Returns:
        ``x``'s shape without ``dim``, same units as ``x``.
    """
    m = _full_mask(x, mask)
    xs = torch.where(m, x, torch.zeros((), dtype=x.dtype, device=x.device))
    count = m.sum(dim=dim)
    total = xs.sum(dim=dim)
    nan = torch.full_like(total, float("nan"))
    return torch.where(count > 0, total / count.clamp_min(1).to(total.dtype), nan)


def _masked_max(x: Tensor, mask: Tensor | None, dim: int = -1) -> Tensor:
    """Max over ``dim`` of valid entries; ``NaN`` where none is valid."""
    m = _full_mask(x, mask)
    xs = torch.where(m, x, torch.full((), float("-inf"), dtype=x.dtype, device=x.device))
    out = xs.amax(dim=dim)
    return torch.where(m.any(dim=dim), out, torch.full_like(out, float("nan")))


# --------------------------------------------------------------------------------------------
# distance to a polyline
# --------------------------------------------------------------------------------------------
def polyline_distance(points: Tensor, polyline: Tensor) -> Tensor:
    """Distance (m) from each point to the nearest segment of a polyline.

    Args:
        points: ``[..., 2]`` positions (m).
        polyline: ``[P, 2]`` vertices (m), shared by every point; or ``[*Bp, P, 2]`` with
            ``Bp`` a (broadcastable) prefix of the points' leading dims, one polyline per batch
            element, e.g. polyline ``[B, P, 2]`` against points ``[B, T, 2]``. ``P == 1`` is a
            single point; repeated vertices (zero-length segments) are allowed.

    Returns:
        ``points.shape[:-1]``: the Euclidean distance (m) to the closest point of the polyline
        (segments include their endpoints, so beyond the ends it is the distance to the end
        vertex).

    Memory is bounded: the point set is processed in chunks of about ``2**22`` point–segment
    pairs. A long shared polyline (``[P, 2]`` with more than ``_BLOCK * _KEEP`` segments, e.g.
    the dense S references) is searched block-pruned (:func:`_pruned_distance`): the same
    numbers, fewer segment tests.
    """
    if points.shape[-1] != 2 or polyline.shape[-1] != 2:
        raise ValueError(
            f"points and polyline must end in a dim of size 2, got {tuple(points.shape)} "
            f"and {tuple(polyline.shape)}"
        )
    if polyline.dim() < 2 or polyline.shape[-2] < 1:
        raise ValueError(f"polyline must be [..., P>=1, 2], got {tuple(polyline.shape)}")
    dtype = torch.promote_types(points.dtype, polyline.dtype)
    if not dtype.is_floating_point:
        dtype = torch.get_default_dtype()
    points = points.to(dtype)
    polyline = polyline.to(device=points.device, dtype=dtype)

    lead = points.shape[:-1]
    nb = polyline.dim() - 2  # number of batch dims of the polyline
    if nb > len(lead):
        raise ValueError(
            f"polyline batch dims {tuple(polyline.shape[:-2])} exceed points' leading dims "
            f"{tuple(lead)}"
        )
    batch = torch.broadcast_shapes(tuple(polyline.shape[:-2]), tuple(lead[:nb]))
    rest = lead[nb:]
    nbatch = math.prod(batch)
    nrest = math.prod(rest)
    pts = points.expand(*batch, *rest, 2).reshape(nbatch, nrest, 2)
    poly = polyline.expand(*batch, *polyline.shape[-2:]).reshape(nbatch, -1, 2)
    if nb == 0 and polyline.shape[0] - 1 > _BLOCK * _KEEP and nrest > 0:
        return _pruned_distance(pts.reshape(-1, 2), polyline).reshape(lead)
    return _full_distance(pts, poly, lead)


def _full_distance(pts: Tensor, poly: Tensor, lead: torch.Size) -> Tensor:
    """Every point ``pts [nb, n, 2]`` against every segment of ``poly [nb, P, 2]``."""
    nbatch, nrest, dtype = pts.shape[0], pts.shape[1], pts.dtype

    if poly.shape[1] == 1:  # a single vertex: plain point distance
        d = pts - poly
        return torch.hypot(d[..., 0], d[..., 1]).reshape(lead)

    a = poly[:, :-1, :].unsqueeze(1)  # [nb, 1, S, 2]
    ab = (poly[:, 1:, :] - poly[:, :-1, :]).unsqueeze(1)  # [nb, 1, S, 2]
    ab2 = (ab * ab).sum(-1)  # [nb, 1, S]
    tiny = torch.finfo(dtype).tiny
    nseg = a.shape[2]
    chunk = max(1, _PAIR_BUDGET // max(1, nbatch * nseg))

    out = []
    for start in range(0, nrest, chunk):
        p = pts[:, start : start + chunk, :].unsqueeze(2)  # [nb, c, 1, 2]
        ap = p - a  # [nb, c, S, 2]
        t = ((ap * ab).sum(-1) / ab2.clamp_min(tiny)).clamp(0.0, 1.0)
        d = ap - t.unsqueeze(-1) * ab
        out.append(torch.hypot(d[..., 0], d[..., 1]).amin(dim=-1))
    if not out:  # no points at all
        return torch.empty(lead, dtype=dtype, device=pts.device)
    return torch.cat(out, dim=1).reshape(lead)


def _segment_distance(p: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Distance from points ``p [N, 1, 2]`` to segments ``a -> b [N, S, 2]`` -> ``[N, S]``."""
    ab = b - a
    ap = p - a
    tiny = torch.finfo(p.dtype).tiny
    t = ((ap * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(tiny)).clamp(0.0, 1.0)
    d = ap - t.unsqueeze(-1) * ab
    return torch.hypot(d[..., 0], d[..., 1])


def _pruned_distance(pts: Tensor, polyline: Tensor) -> Tensor:
    """:func:`polyline_distance` of ``pts [N, 2]`` to one long polyline ``[P, 2]``, pruned.

    Segments are grouped in blocks of ``_BLOCK``; each block's bounding circle gives a lower
    bound of the distance to its segments. Only the ``_KEEP`` blocks with the smallest bounds
    are searched; a point whose best distance exceeds the next block's bound falls back to the
    full search, so the result is exact.
    """
    n_seg = polyline.shape[0] - 1
    n_blk = math.ceil(n_seg / _BLOCK)
    seg = torch.arange(n_blk * _BLOCK, device=pts.device).clamp(max=n_seg - 1).view(n_blk, _BLOCK)
    a, b = polyline[:-1][seg], polyline[1:][seg]  # [n_blk, block, 2]
    verts = torch.cat((a, b), dim=1)
    centre = 0.5 * (verts.amin(dim=1) + verts.amax(dim=1))  # [n_blk, 2]
    radius = (verts - centre[:, None]).norm(dim=-1).amax(dim=1)  # [n_blk]
    out = torch.empty(pts.shape[0], dtype=pts.dtype, device=pts.device)
    chunk = max(1, (1 << 21) // (_KEEP * _BLOCK))
    for lo in range(0, pts.shape[0], chunk):
        p = pts[lo : lo + chunk]
        bound = ((p[:, None] - centre[None]).norm(dim=-1) - radius[None]).clamp_min(0.0)
        order = bound.argsort(dim=1)
        cand = order[:, :_KEEP]  # [c, keep]
        d = _segment_distance(p[:, None], a[cand].flatten(1, 2), b[cand].flatten(1, 2))
        d = d.amin(dim=1)
        next_bound = bound.gather(1, order[:, _KEEP : _KEEP + 1]).squeeze(1)
        bad = d > next_bound
        if bool(bad.any()):
            d[bad] = _full_distance(p[bad][None], polyline[None], p[bad].shape[:1])
        out[lo : lo + chunk] = d
    return out


def deviation_metrics(
    xy: Tensor, polyline: Tensor, valid_mask: Tensor | None = None
) -> dict[str, Tensor]:
    """Path deviation of each trial (SPEC.md §6), from one distance computation.

    Args:
        xy: ``[B, T, 2]`` true positions (m).
        polyline: ``[P, 2]`` or ``[B, P, 2]`` reference (use :func:`dense_reference` for curves).
        valid_mask: ``[B, T]`` bool, steps that belong to the trial; ``None`` = all.

    Returns:
        ``{"deviation", "rms_deviation", "max_deviation"}``, each ``[B]`` (m): the mean, root
        mean square and largest distance from the true position to the reference over valid
        steps; ``NaN`` for a trial without valid steps.
    """
    d = polyline_distance(xy, polyline)
    return {
        "deviation": masked_mean(d, valid_mask, dim=-1),
        "rms_deviation": masked_mean(d * d, valid_mask, dim=-1).sqrt(),
        "max_deviation": _masked_max(d, valid_mask, dim=-1),
    }


def trajectory_deviation(xy: Tensor, polyline: Tensor, valid_mask: Tensor | None = None) -> Tensor:
    """Mean distance (m) to the reference; ``deviation_metrics(...)["deviation"]``."""
    return deviation_metrics(xy, polyline, valid_mask)["deviation"]


def rms_deviation(xy: Tensor, polyline: Tensor, valid_mask: Tensor | None = None) -> Tensor:
    """Root-mean-square distance (m); ``deviation_metrics(...)["rms_deviation"]``."""
    return deviation_metrics(xy, polyline, valid_mask)["rms_deviation"]


def max_deviation(xy: Tensor, polyline: Tensor, valid_mask: Tensor | None = None) -> Tensor:
    """Largest distance (m); ``deviation_metrics(...)["max_deviation"]``."""
    return deviation_metrics(xy, polyline, valid_mask)["max_deviation"]


# --------------------------------------------------------------------------------------------
# speed, clearance, outcomes
# --------------------------------------------------------------------------------------------
def average_speed(speed: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean forward speed (m/s) over valid steps.

    Args:
        speed: ``[B, T]`` (or ``[B, T, 1]``) forward speed (m/s), signed (reversing counts
            negative).
        mask: ``[B, T]`` bool valid steps; ``None`` = all.

    Returns:
        ``[B]`` m/s; ``NaN`` for a trial without valid steps.
    """
    speed = _squeeze_last_one(speed, 2 if mask is None else mask.dim())
    return masked_mean(speed, mask, dim=-1)


def clearance_per_obstacle(
    xy: Tensor,
    obstacles: Tensor,
    obstacle_mask: Tensor | None = None,
    mask: Tensor | None = None,
) -> Tensor:
    """Smallest distance (m) from the robot centre to each obstacle's surface over a trial.

    Clearance at one step = ``||p - c|| - R`` (centre distance minus the obstacle radius; the
    robot's own size is *not* subtracted: the env's collision test is ``clearance <= R_eff``).

    Args:
        xy: ``[B, T, 2]`` true robot positions (m).
        obstacles: ``[B, N, 3]`` obstacle ``(x, y, R)`` in m (``N`` may be 0).
        obstacle_mask: ``[B, N]`` bool, ``True`` = the obstacle exists; ``None`` = all exist.
        mask: ``[B, T]`` bool valid steps; ``None`` = all.

    Returns:
        ``[B, N]`` minimum clearance (m) per obstacle, negative if the centre entered it;
        ``+inf`` for an obstacle that does not exist and for a trial with no valid step.
    """
    B, T = xy.shape[:2]
    N = obstacles.shape[1]
    dtype = xy.dtype if xy.dtype.is_floating_point else torch.get_default_dtype()
    if N == 0 or T == 0:
        return torch.full((B, N), float("inf"), dtype=dtype, device=xy.device)
    obstacles = obstacles.to(device=xy.device, dtype=dtype)
    diff = xy.to(dtype).unsqueeze(2) - obstacles[:, None, :, :2]  # [B, T, N, 2]
    clear = torch.hypot(diff[..., 0], diff[..., 1]) - obstacles[:, None, :, 2]
    valid = _full_mask(clear, None)
    if obstacle_mask is not None:
        valid = valid & obstacle_mask.to(device=xy.device, dtype=torch.bool)[:, None, :]
    if mask is not None:
        valid = valid & mask.to(device=xy.device, dtype=torch.bool)[:, :, None]
    clear = torch.where(valid, clear, torch.full((), float("inf"), dtype=dtype, device=xy.device))
    return clear.amin(dim=1)


def min_clearance(
    xy: Tensor,
    obstacles: Tensor,
    obstacle_mask: Tensor | None = None,
    mask: Tensor | None = None,
) -> Tensor:
    """Smallest distance (m) from the robot centre to any obstacle surface over a trial.

    The minimum over obstacles of :func:`clearance_per_obstacle` (same arguments).

    Returns:
        ``[B]`` minimum clearance (m), negative if the centre entered an obstacle; ``+inf`` for
        a trial with no existing obstacle or no valid step.
    """
    per = clearance_per_obstacle(xy, obstacles, obstacle_mask, mask)
    if per.shape[1] == 0:
        return torch.full(per.shape[:1], float("inf"), dtype=per.dtype, device=per.device)
    return per.amin(dim=1)


def neighbour_gap(
    per_obstacle_clearance: Tensor, obstacles: Tensor, obstacle_mask: Tensor | None = None
) -> Tensor:
    """Surface gap (m) between the obstacle a trial came closest to and its nearest neighbour.

    The closest obstacle is the argmin of ``per_obstacle_clearance`` ``[B, N]`` (from
    :func:`clearance_per_obstacle`; for a collision, the obstacle hit). The gap to another
    obstacle ``j`` is ``||c_j - c_k|| - R_j - R_k``: negative where the two overlap, below
    ``2 R_eff`` a passage the robot does not fit through. The observation (SPEC §2.2–2.3) shows
    only the nearest obstacle, so small gaps are where a second one is hidden.

    Returns:
        ``[B]`` m; ``+inf`` for a trial with fewer than two existing obstacles or no valid step.
    """
    B, N = per_obstacle_clearance.shape
    dtype, device = per_obstacle_clearance.dtype, per_obstacle_clearance.device
    if N < 2:
        return torch.full((B,), float("inf"), dtype=dtype, device=device)
    obstacles = obstacles.to(device=device, dtype=dtype)
    exists = (
        torch.ones(B, N, dtype=torch.bool, device=device)
        if obstacle_mask is None
        else obstacle_mask.to(device=device, dtype=torch.bool)
    )
    k = per_obstacle_clearance.argmin(dim=1)  # [B]
    rows = torch.arange(B, device=device)
    centre, radius = obstacles[rows, k, :2], obstacles[rows, k, 2]  # [B, 2], [B]
    gap = (obstacles[..., :2] - centre[:, None]).norm(dim=-1) - obstacles[..., 2] - radius[:, None]
    other = exists & (torch.arange(N, device=device)[None] != k[:, None])
    other = other & torch.isfinite(per_obstacle_clearance).any(dim=1, keepdim=True)
    gap = torch.where(other, gap, torch.full((), float("inf"), dtype=dtype, device=device))
    return gap.amin(dim=1)


def _wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval (default 95 %) of a binomial rate; ``(nan, nan)`` for ``n == 0``."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


#: Outcome of a trial or episode; :func:`classify_outcome` returns indices into this tuple.
OUTCOMES = ("success", "collision", "timeout", "unfinished")


def classify_outcome(goal: Tensor, collision: Tensor, timeout: Tensor) -> Tensor:
    """The one outcome rule: each trial gets exactly one code (index into :data:`OUTCOMES`).

    Decided in this order: ``collision`` (1) if it collided, whatever else happened; else
    ``timeout`` (2), also when the goal was flagged on the timeout step (the env's reward rule
    lets the timeout win); else ``success`` (0) if the goal was reached; else ``unfinished``
    (3: the trial was cut before any end). Inputs: bool flags of the same shape; returns int64.
    """
    goal, collision, timeout = (x.to(torch.bool) for x in (goal, collision, timeout))
    code = torch.full(goal.shape, 3, dtype=torch.int64, device=goal.device)
    code = torch.where(goal, 0, code)
    code = torch.where(timeout, 2, code)
    return torch.where(collision, 1, code)


def completion_counts(goal: Tensor, collision: Tensor, timeout: Tensor) -> dict[str, float]:
    """Outcome counts and rates of a set of trials (completion rate, SPEC.md §6).

    Each trial falls in exactly one class of :func:`classify_outcome`.

    Args:
        goal, collision, timeout: ``[B]`` (or ``[B, 1]``) bool event flags per trial.

    Returns:
        dict with ``n_trials``, ``n_success``, ``n_collision``, ``n_timeout``, ``n_unfinished``
        (ints), ``success_rate``, ``collision_rate``, ``timeout_rate``, ``unfinished_rate``
        (fractions in [0, 1], ``NaN`` when there are no trials) and ``success_ci_low``,
        ``success_ci_high`` (95 % Wilson interval of the success rate).
    """
    g = goal.reshape(-1).to(torch.bool)
    c = collision.reshape(-1).to(torch.bool)
    t = timeout.reshape(-1).to(torch.bool)
    if not (g.numel() == c.numel() == t.numel()):
        raise ValueError(
            f"goal, collision, timeout must have the same number of trials, got "
            f"{g.numel()}, {c.numel()}, {t.numel()}"
        )
    n = int(g.numel())
    code = classify_outcome(g, c, t)
    n_success, n_collision, n_timeout, n_unfinished = (int((code == k).sum()) for k in range(4))

    def rate(k: int) -> float:
        return k / n if n > 0 else float("nan")

    lo, hi = _wilson(n_success, n)
    return {
        "n_trials": n,
        "n_success": n_success,
        "n_collision": n_collision,
        "n_timeout": n_timeout,
        "n_unfinished": n_unfinished,
        "success_rate": rate(n_success),
        "collision_rate": rate(n_collision),
        "timeout_rate": rate(n_timeout),
        "unfinished_rate": rate(n_unfinished),
        "success_ci_low": lo,
        "success_ci_high": hi,
    }


# --------------------------------------------------------------------------------------------
# which side an obstacle was passed on
# --------------------------------------------------------------------------------------------
def pass_side(
    xy: Tensor,
    start: Tensor,
    target: Tensor,
    obstacle: Tensor,
    mask: Tensor | None = None,
    relative_to: Literal["obstacle", "line"] = "obstacle",
) -> Tensor:
    """Side on which the robot passed an obstacle: +1 left, -1 right, 0 never passed.

    Along-track coordinate ``s = (p - start) . u`` and lateral coordinate
    ``n = u x (p - start)`` (z of the 2-D cross product, positive to the left), with ``u`` the
    unit start→target direction. The robot *passes* the obstacle at the first pair of
    consecutive valid steps with ``s[t-1] < s_obs <= s[t]``; its lateral coordinate there is
    interpolated linearly between the two steps and the side is the sign of

    * ``n_robot - n_obs`` for ``relative_to="obstacle"`` (default: left/right of the obstacle
      centre), or
    * ``n_robot`` for ``relative_to="line"`` (left/right of the start–target line).

    The two agree for every collision-free pass of an obstacle that intersects the
    start–target line (OPE's first obstacle), since then ``|n_robot - n_obs| > R > |n_obs|``.

    Args:
        xy: ``[B, T, 2]`` true robot positions (m).
        start: ``[B, 2]`` start position (m).
        target: ``[B, 2]`` target position (m).
        obstacle: ``[B, 3]`` obstacle ``(x, y, R)`` (m); ``R`` is not used.
        mask: ``[B, T]`` bool valid steps; ``None`` = all.
        relative_to: reference of the side, see above.

    Returns:
        ``[B]`` int64 in {-1, 0, +1}; 0 when the robot never reached the obstacle's along-track
        position (or already started beyond it), when start == target, or when the lateral
        offset at the crossing is exactly zero.
    """
    if relative_to not in ("obstacle", "line"):
        raise ValueError(f"relative_to must be 'obstacle' or 'line', got {relative_to!r}")
    dtype = xy.dtype if xy.dtype.is_floating_point else torch.get_default_dtype()
    dev = xy.device
    xy = xy.to(dtype)
    start = start.to(device=dev, dtype=dtype)
    target = target.to(device=dev, dtype=dtype)
    obstacle = obstacle.to(device=dev, dtype=dtype)
    B, T = xy.shape[:2]
    zero = torch.zeros(B, dtype=torch.int64, device=dev)
    if T < 2:
        return zero

    d = target - start
    length = torch.hypot(d[:, 0], d[:, 1])
    u = d / length.clamp_min(torch.finfo(dtype).tiny).unsqueeze(-1)  # [B, 2]

    def along_lat(p: Tensor) -> tuple[Tensor, Tensor]:
        r = p - start.view(B, *([1] * (p.dim() - 2)), 2)
        uu = u.view(B, *([1] * (p.dim() - 2)), 2)
        s = (r * uu).sum(-1)
        n = uu[..., 0] * r[..., 1] - uu[..., 1] * r[..., 0]
        return s, n

    s, n = along_lat(xy)  # [B, T]
    s_obs, n_obs = along_lat(obstacle[:, :2])  # [B]
    valid = _full_mask(s, mask)
    pair_valid = valid[:, 1:] & valid[:, :-1]
    so = s_obs.unsqueeze(-1)
    cross = pair_valid & (s[:, :-1] < so) & (s[:, 1:] >= so)  # [B, T-1]
    found = cross.any(dim=-1) & (length > 0)
    k = cross.to(torch.int8).argmax(dim=-1, keepdim=True)  # first crossing pair index

    s0, s1 = s.gather(1, k).squeeze(1), s.gather(1, k + 1).squeeze(1)
    n0, n1 = n.gather(1, k).squeeze(1), n.gather(1, k + 1).squeeze(1)
    frac = ((s_obs - s0) / (s1 - s0).clamp_min(torch.finfo(dtype).tiny)).clamp(0.0, 1.0)
    n_cross = n0 + frac * (n1 - n0)
    lateral = n_cross - n_obs if relative_to == "obstacle" else n_cross
    side = torch.sign(lateral).to(torch.int64)
    return torch.where(found, side, zero)


# --------------------------------------------------------------------------------------------
# control smoothness, repeatability
# --------------------------------------------------------------------------------------------
def control_smoothness(actions: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean absolute action change per control step.

    ``mean_t mean_k |a[t, k] - a[t-1, k]|`` over consecutive step pairs that are both valid,
    averaged over the ``A`` action components.

    Args:
        actions: ``[B, T, A]`` actions in their normalised units ([-1, 1], so a result in
            [0, 2] per step; ``A = 4`` tracks L1 L2 R1 R2).
        mask: ``[B, T]`` bool valid steps; ``None`` = all.

    Returns:
        ``[B]`` mean ``|Δa|`` per step (action units); ``NaN`` with fewer than 2 valid steps.
    """
    da = (actions[:, 1:, :] - actions[:, :-1, :]).abs().mean(dim=-1)  # [B, T-1]
    if mask is None:
        pair = None
    else:
        m = mask.to(device=actions.device, dtype=torch.bool)
        pair = m[:, 1:] & m[:, :-1]
    return masked_mean(da, pair, dim=-1)


def trajectory_spread(xy: Tensor, mask: Tensor | None = None) -> dict[str, Tensor]:
    """Spread of ``K`` repeated trajectories of one layout (repeatability, SPEC.md §6, Fig. 12).

    Args:
        xy: ``[K, T, 2]`` true positions (m) of the ``K`` runs, aligned by control step.
        mask: ``[K, T]`` bool valid steps; ``None`` = all. Each run's valid steps are read in
            order as its polyline (a prefix mask, i.e. runs of different lengths, is the
            intended case).

    Returns:
        dict of 0-d tensors, all in m:

        * ``step_spread``: mean over the steps where *all* runs are valid of the largest
          pairwise distance between the runs' positions at that step (``NaN`` if no such step);
        * ``max_step_spread``: the largest of those per-step values;
        * ``hausdorff``: largest symmetric Hausdorff distance between any two runs' polylines
          (each run's valid vertices measured against the other run's segments; ``NaN`` if a
          run has no valid step). ``0`` for ``K == 1``.
    """
    K, T = xy.shape[:2]
    dtype = xy.dtype if xy.dtype.is_floating_point else torch.get_default_dtype()
    xy = xy.to(dtype)
    m = _full_mask(xy[..., 0], mask)
    nan = torch.tensor(float("nan"), dtype=dtype, device=xy.device)

    diff = xy.unsqueeze(0) - xy.unsqueeze(1)  # [K, K, T, 2]
    pd = torch.hypot(diff[..., 0], diff[..., 1]).amax(dim=(0, 1))  # [T]
    all_valid = m.all(dim=0)
    step_spread = masked_mean(pd, all_valid, dim=-1)
    max_step_spread = _masked_max(pd, all_valid, dim=-1)

    polys = [xy[k][m[k]] for k in range(K)]
    if any(p.shape[0] == 0 for p in polys):
        hausdorff = nan
    else:
        hausdorff = torch.zeros((), dtype=dtype, device=xy.device)
        for i in range(K):
            for j in range(i + 1, K):
                h_ij = polyline_distance(polys[i], polys[j]).amax()
                h_ji = polyline_distance(polys[j], polys[i]).amax()
                hausdorff = torch.maximum(hausdorff, torch.maximum(h_ij, h_ji))
    return {
        "step_spread": step_spread,
        "max_step_spread": max_step_spread,
        "hausdorff": hausdorff,
    }


# --------------------------------------------------------------------------------------------
# reference paths
# --------------------------------------------------------------------------------------------
def straight_path(
    length: float = 100.0,
    spacing: float = 10.0,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Waypoints (m) of the straight test path along +x from the origin.

    Returns:
        ``[P, 2]``: ``(0, 0), (spacing, 0), ..., (length, 0)``; the first row is the start, the
        robot's targets are rows ``1:`` (see :func:`deepsea_rl.scenarios.path_waypoints`).
    """
    return path_waypoints(
        "straight", length, spacing, include_start=True, dtype=dtype, device=device
    )


def s_path(
    amplitude: float = TEST_PATHS["s_path"].amplitude,
    wavelength: float = TEST_PATHS["s_path"].wavelength,
    length: float = 100.0,
    spacing: float = 10.0,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Waypoints (m) of the S test path ``y = amplitude * sin(2 pi x / wavelength)``.

    Sampled every ``spacing`` m in ``x`` from 0 to ``length`` (SPEC.md §6: A = 10 m,
    lambda = 100 m, 100 m long: one full S, min radius 25 m).

    Returns:
        ``[P, 2]`` ``(x, y)``; row 0 is the start ``(0, 0)``, the targets are rows ``1:``.
    """
    return path_waypoints(
        "s_path",
        length,
        spacing,
        amplitude,
        wavelength,
        include_start=True,
        dtype=dtype,
        device=device,
    )


def s_tight(
    length: float = 100.0,
    spacing: float = 10.0,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Waypoints (m) of the tight S path ``y = 10 sin(2 pi x / 50)`` (SPEC.md §6, beyond the
    paper: min radius 6.3 m). Same layout as :func:`s_path`: row 0 is the start ``(0, 0)``."""
    return path_waypoints(
        "s_tight", length, spacing, include_start=True, dtype=dtype, device=device
    )


#: dense_reference kind aliases -> TEST_PATHS name.
_REFERENCE_KINDS = {
    "straight": "straight",
    "s": "s_path",
    "s_path": "s_path",
    "s-path": "s_path",
    "s_tight": "s_tight",
    "s-tight": "s_tight",
}


def dense_reference(
    kind: Literal["straight", "s", "s_path", "s_tight"],
    spacing: float = 0.1,
    *,
    length: float = 100.0,
    amplitude: float | None = None,
    wavelength: float | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Finely sampled reference curve (m) to measure deviation against (not the 10 m chords).

    Args:
        kind: ``"straight"`` (the x axis from 0 to ``length``), ``"s_path"`` (the S curve, also
            accepted as ``"s"`` / ``"s-path"``, any case) or ``"s_tight"`` (the tight S curve,
            also ``"s-tight"``).
        spacing: sampling step in x (m). The chord error of an S curve is at most
            ``A (2 pi / lambda)^2 spacing^2 / 8``: at the default 0.1 m, 5e-5 m for ``s_path`` and
            2e-4 m for ``s_tight``.
        length: path length in x (m).
        amplitude, wavelength: curve parameters (m); ``None`` takes the ``kind``'s values from
            :data:`deepsea_rl.scenarios.TEST_PATHS`.

    Returns:
        ``[P, 2]`` polyline vertices. (For the straight path the 10 m waypoints are already
        exact, and :func:`straight_path` is the cheaper reference: cost grows with ``P``.)

    Raises:
        ValueError: ``kind`` is not one of the names above.
    """
    name = _REFERENCE_KINDS.get(kind.lower()) if isinstance(kind, str) else None
    if name is None:
        raise ValueError(f"unknown reference path {kind!r}; choose from {list(_REFERENCE_KINDS)}")
    return path_waypoints(
        name,
        length,
        spacing,
        amplitude,
        wavelength,
        include_start=True,
        dtype=dtype,
        device=device,
    )
