"""Test protocols of SPEC §6 (and a few measures beyond the paper) on one policy.

Each protocol draws a fixed test set of layouts from a generator seeded with ``seed`` and runs
all its trials as **one** batch of :class:`~deepsea_rl.env.MiningEnv` with ``fixed_layout`` (env
``i`` plays layout row ``i``; each env runs exactly one episode, steps after its end are masked
out). The policy acts deterministically (``ExplorationType.DETERMINISTIC``, no grad). Per step the
rollout records the true pose, speed, action, slip, obstacle distance, reward, reward terms and
events; :mod:`deepsea_rl.metrics` turns that into per-trial rows and protocol summaries.

=============  ==========================================================================
protocol       test set and what is measured
=============  ==========================================================================
``straight``   100 m straight path, waypoints every 10 m: deviation to the line (mean, RMS,
               max), average speed, completion, time to goal (Table 5/6)
``s_path``     S path ``y = 10 sin(2 pi x / 100)`` (one full S, min radius 25 m): the same,
               deviation to the dense curve
``s_tight``    tight S path ``y = 10 sin(2 pi x / 50)`` (min radius 6.3 m, beyond the paper:
               0.8 m/s is out of reach, it tests slowing down for sharp turns): the same
``obstacles``  OPE layouts (first obstacle on the direct line): completion, collision and
               timeout rates, side chosen to pass the first obstacle, min clearance (Table 5)
``multidir``   8 target bearings x ``trials`` OPE-style layouts: completion per direction and
               average (Table 7)
``repeat``     the first ``obstacles`` layout, ``repeat_runs`` runs with fresh noise: spread of
               the trajectories (Fig. 12)
=============  ==========================================================================

All protocols also report the slip-penalty share (fraction of steps with ``r_slip = -1``),
control smoothness (mean ``|Δa|``), min obstacle clearance and time to goal.

``seed`` fixes the test sets: protocol ``p`` draws its layouts from a generator seeded with a
stable hash of ``(seed, p)`` (so selecting a subset of protocols changes nothing) and seeds the
env noise from it too. Two policies evaluated with the same ``seed`` and ``trials`` therefore see
identical layouts *and* identical noise streams (the layouts depend on ``trials``: a batch of 500
is not a prefix-extension of a batch of 100).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from deepsea_rl import metrics as M
from deepsea_rl.config import EnvConfig
from deepsea_rl.env import EVENTS, REWARD_TERMS, MiningEnv, check_device
from deepsea_rl.scenarios import (
    LAYOUT_FIELDS,
    Layout,
    path_layouts,
    sample_directional_layouts,
    sample_layouts,
)

__all__ = [
    "PROTOCOLS",
    "PATH_PROTOCOLS",
    "DIRECTIONS_DEG",
    "EvaluationError",
    "EvalSettings",
    "ProtocolResult",
    "parse_protocols",
    "protocol_seed",
    "protocol_layouts",
    "rollout",
    "trial_metrics",
    "run_protocol",
    "evaluate",
    "load_rollout",
    "layout_from_td",
    "reference_path",
    "run_evaluation",
    "settings_from_mapping",
    "training_nstep",
]

PROTOCOLS = ("straight", "s_path", "s_tight", "obstacles", "multidir", "repeat")
#: Path-following protocols: each is a ``deepsea_rl.scenarios.TEST_PATHS`` entry of that name.
PATH_PROTOCOLS = ("straight", "s_path", "s_tight")
DIRECTIONS_DEG = (-135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0, 180.0)
#: Share of passes on one side above which the obstacle strategy is called unilateral.
UNILATERAL_SHARE = 0.9


class EvaluationError(ValueError):
    """Bad evaluation input (unknown protocol, trials < 1, ...); the message names the value."""


@dataclass
class EvalSettings:
    """What the protocols run on. ``env`` holds the SPEC defaults unless overridden."""

    trials: int = 500
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    device: str = "cpu"
    position_jitter: float = 1.0  # m, start jitter of path / multidir tests (SPEC §6 [R])
    heading_jitter_deg: float = 10.0  # deg
    steps_per_100m: int = 600  # path-following step budget per 100 m of path
    repeat_runs: int = 3
    directions_deg: tuple[float, ...] = DIRECTIONS_DEG
    max_batch: int = 4096  # envs per MiningEnv batch; bigger test sets run in chunks

    def __post_init__(self) -> None:
        for name in ("trials", "repeat_runs", "max_batch", "steps_per_100m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise EvaluationError(f"{name} must be an integer >= 1, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise EvaluationError(f"seed must be an integer, got {self.seed!r}")
        for name in ("position_jitter", "heading_jitter_deg"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise EvaluationError(f"{name} must be a finite number >= 0, got {value!r}")
        try:
            if isinstance(self.directions_deg, str):
                raise TypeError
            dirs = tuple(float(d) for d in self.directions_deg)
        except (TypeError, ValueError):
            raise EvaluationError(
                f"directions_deg must be a list of angles in degrees, got {self.directions_deg!r}"
            ) from None
        if not all(math.isfinite(d) for d in dirs):
            raise EvaluationError(f"directions_deg must be finite angles, got {list(dirs)}")
        self.directions_deg = dirs
        if not self.directions_deg:
            raise EvaluationError("directions_deg must name at least one direction")
        try:
            check_device(self.device)
        except ValueError as err:
            raise EvaluationError(str(err)) from None
        if not isinstance(self.env, EnvConfig):
            self.env = EnvConfig.from_dict(self.env)


@dataclass
class ProtocolResult:
    """One protocol's outcome.

    ``steps``: TensorDict ``[B, T]`` of per-step records (``valid`` marks the trial's steps);
    ``layout``: the :class:`Layout` ``[B]`` played; ``trials``: per-trial columns (numpy, ``[B]``);
    ``summary``: JSON-able metrics; ``wall_time_s``: rollout + metrics time.
    """

    name: str
    layout: Layout
    steps: TensorDict
    trials: dict[str, np.ndarray]
    summary: dict[str, Any]
    wall_time_s: float

    def as_tensordict(self) -> TensorDict:
        """``{"steps": [B, T], "layout": [B], "trial": [B]}`` (what ``rollouts/<name>/`` holds)."""
        b = self.layout.batch_size[0]
        trial = {}
        for key, col in self.trials.items():
            if col.dtype.kind in "biuf":
                trial[key] = torch.as_tensor(col)
        return TensorDict(
            {
                "steps": self.steps,
                "layout": self.layout.to_tensordict(),
                "trial": TensorDict(trial, batch_size=[b]),
            },
            batch_size=[b],
        )

    def save(self, directory: str | Path) -> Path:
        """Write :meth:`as_tensordict` as a memory-mapped TensorDict under ``directory``."""
        directory = Path(directory)
        directory.parent.mkdir(parents=True, exist_ok=True)
        self.as_tensordict().memmap_(prefix=str(directory))
        return directory


# --------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------
def parse_protocols(value: str | Iterable[str] | None) -> list[str]:
    """``"all"``/``None`` -> every protocol; ``"straight,s_path"`` or a list -> those, in order.

    An empty list or string names no protocol and raises :class:`EvaluationError`.
    """
    if value is None:
        return list(PROTOCOLS)
    if isinstance(value, str):
        items = [v.strip() for v in value.strip().strip("[]").split(",")]
    else:
        try:
            items = [str(v).strip() for v in value]
        except TypeError:
            raise EvaluationError(
                f"protocol must be a name, a list or 'all', got {value!r}"
            ) from None
    items = [v for v in items if v]
    if not items:
        raise EvaluationError(
            f"protocol {value!r} names no protocol; choose from {list(PROTOCOLS)} or 'all'"
        )
    if items == ["all"]:
        return list(PROTOCOLS)
    unknown = [v for v in items if v not in PROTOCOLS]
    if unknown:
        raise EvaluationError(
            f"unknown protocol(s) {unknown}; choose from {list(PROTOCOLS)} or 'all'"
        )
    return list(dict.fromkeys(items))


def protocol_seed(seed: int, name: str) -> int:
    """Stable 31-bit seed of protocol ``name`` under evaluation ``seed``."""
    digest = hashlib.sha256(f"deepsea_rl.evaluation:{int(seed)}:{name}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def _generator(seed: int, name: str) -> torch.Generator:
    return torch.Generator(device="cpu").manual_seed(protocol_seed(seed, name))


def protocol_layouts(name: str, settings: EvalSettings) -> Layout:
    """The fixed test set of protocol ``name`` (CPU; deterministic in ``seed`` and ``trials``)."""
    s, cfg = settings, settings.env
    if name in PATH_PROTOCOLS:
        return path_layouts(
            name,
            s.trials,
            _generator(s.seed, name),
            steps_per_100m=s.steps_per_100m,
            position_jitter=s.position_jitter,
            heading_jitter_deg=s.heading_jitter_deg,
        )
    if name == "obstacles":
        return sample_layouts(
            "ope", s.trials, _generator(s.seed, name), cfg.scenarios, cfg.robot, cfg.max_steps
        )
    if name == "multidir":
        dirs = torch.tensor(s.directions_deg, dtype=torch.float32)
        bearing = dirs.repeat_interleave(s.trials)
        return sample_directional_layouts(
            bearing,
            len(s.directions_deg) * s.trials,
            _generator(s.seed, name),
            cfg.scenarios,
            cfg.robot,
            cfg.max_steps,
            position_jitter=s.position_jitter,
            heading_jitter_deg=s.heading_jitter_deg,
        )
    if name == "repeat":
        first = protocol_layouts("obstacles", settings)[:1]
        return torch.cat([first] * s.repeat_runs)
    raise EvaluationError(f"unknown protocol {name!r}; choose from {list(PROTOCOLS)}")


# --------------------------------------------------------------------------------------------
# rollout
# --------------------------------------------------------------------------------------------
def _layout_td(layout: Layout) -> TensorDict:
    """Privileged view of the layout offered to policies under the ``"layout"`` key."""
    td = layout.to_tensordict()
    td.set("goal", layout.goal)
    return td


def _record_spec(n: int, t: int, device: torch.device) -> TensorDict:
    f32 = {"dtype": torch.float32, "device": device}
    b = {"dtype": torch.bool, "device": device}
    return TensorDict(
        {
            "valid": torch.zeros(n, t, **b),
            "action": torch.zeros(n, t, 4, **f32),
            "pose": torch.zeros(n, t, 3, **f32),
            "speed": torch.zeros(n, t, 1, **f32),
            "yaw_rate": torch.zeros(n, t, 1, **f32),
            "slip": torch.zeros(n, t, 4, **f32),
            "obstacle_distance": torch.zeros(n, t, 1, **f32),
            "target_distance": torch.zeros(n, t, 1, **f32),
            "waypoint_index": torch.zeros(n, t, 1, dtype=torch.int64, device=device),
            "reward": torch.zeros(n, t, 1, **f32),
            "done": torch.zeros(n, t, 1, **b),
            "reward_terms": TensorDict(
                {k: torch.zeros(n, t, 1, **f32) for k in REWARD_TERMS}, batch_size=[n, t]
            ),
            "events": TensorDict({k: torch.zeros(n, t, 1, **b) for k in EVENTS}, batch_size=[n, t]),
        },
        batch_size=[n, t],
        device=device,
    )


_RECORD_KEYS = (
    "pose",
    "speed",
    "yaw_rate",
    "slip",
    "obstacle_distance",
    "target_distance",
    "waypoint_index",
    "reward",
    "done",
)


def _policy_error(policy: nn.Module, problem: str) -> EvaluationError:
    name = getattr(policy, "policy_info", {}).get("name", type(policy).__name__)
    return EvaluationError(f"policy {name!r} {problem}")


def rollout(
    policy: nn.Module,
    layout: Layout,
    env_config: EnvConfig | None = None,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: Callable[[int, int], None] | None = None,
) -> TensorDict:
    """Run every layout row once, as one env batch, until all episodes are done.

    Args:
        policy: TensorDict module writing ``"action"``; called on the env's tensordict plus a
            ``"layout"`` sub-tensordict (privileged; see :mod:`deepsea_rl.policies`).
        layout: ``[B]`` layouts; env ``i`` plays row ``i``.
        env_config: env settings (SPEC defaults when ``None``); ``num_envs`` is set to ``B``.
        seed: env noise seed.
        progress: ``progress(step, n_alive)`` after each control step.

    Returns:
        TensorDict ``[B, T]`` (``T`` = steps until the last episode ended) with ``valid`` (the
        step belongs to the trial: up to and including its terminal step), ``action`` (as
        applied, clipped to [-1, 1]), the true ``pose``/``speed``/``yaw_rate``/``slip`` after the
        step, ``obstacle_distance``, ``target_distance``, ``waypoint_index``, ``reward``,
        ``done``, ``reward_terms`` and ``events``. Masked steps hold whatever the env produced.
    """
    cfg = env_config if env_config is not None else EnvConfig()
    n = int(layout.batch_size[0])
    cfg = dataclasses.replace(cfg, num_envs=n)
    env = MiningEnv(cfg, seed=seed, device=device, fixed_layout=layout)
    dev = env.device
    t_max = int(layout.max_steps.max())
    rec = _record_spec(n, t_max, dev)
    alive = torch.ones(n, dtype=torch.bool, device=dev)
    bind = getattr(policy, "bind_env", None) or getattr(policy, "bind", None)
    used = 0
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        layout_td = _layout_td(env.layout.clone())
        if callable(bind):
            bind(env)
        for t in range(t_max):
            td.set("layout", layout_td)
            try:
                out = policy(td)
            except Exception as exc:  # e.g. an export traced for one fixed batch size
                detail = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
                raise _policy_error(
                    policy, f"failed at step {t} on a batch of {n} ({type(exc).__name__}: {detail})"
                ) from exc
            td = out if isinstance(out, TensorDictBase) else td
            if "action" not in td.keys():
                raise _policy_error(policy, "wrote no 'action' key")
            action = td.get("action")
            if tuple(action.shape) != (n, 4):
                raise _policy_error(
                    policy, f"wrote an action of shape {tuple(action.shape)}, expected ({n}, 4)"
                )
            if not bool(torch.isfinite(action[alive]).all()):
                raise _policy_error(policy, f"produced a non-finite action at step {t}")
            action = torch.nan_to_num(action.float(), 0.0).clamp(-1.0, 1.0)
            td.set("action", action)
            td.exclude("layout", inplace=True)
            nxt = env.step(td).get("next")
            rec["valid"][:, t] = alive
            rec["action"][:, t] = action
            for key in _RECORD_KEYS:
                rec[key][:, t] = nxt.get(key)
            for key in REWARD_TERMS:
                rec["reward_terms", key][:, t] = nxt.get(("reward_terms", key))
            for key in EVENTS:
                rec["events", key][:, t] = nxt.get(("events", key))
            alive = alive & ~nxt.get("done").reshape(n)
            used = t + 1
            td = nxt
            n_alive = int(alive.sum())
            if progress is not None:
                progress(used, n_alive)
            if n_alive == 0:
                break
    return rec[:, :used].clone() if used < t_max else rec


def _chunked_rollout(
    policy: nn.Module,
    layout: Layout,
    settings: EvalSettings,
    seed: int,
    progress: Callable[[int, int], None] | None,
) -> TensorDict:
    """:func:`rollout` in chunks of at most ``settings.max_batch`` envs, padded to one ``T``."""
    n = int(layout.batch_size[0])
    if n <= settings.max_batch:
        return rollout(
            policy, layout, settings.env, seed=seed, device=settings.device, progress=progress
        )
    parts = []
    for i, lo in enumerate(range(0, n, settings.max_batch)):
        chunk = layout[lo : lo + settings.max_batch]
        parts.append(
            rollout(
                policy,
                chunk,
                settings.env,
                seed=seed + 7919 * (i + 1),
                device=settings.device,
                progress=progress,
            )
        )
    t = max(p.batch_size[1] for p in parts)

    def pad(td: TensorDict) -> TensorDict:
        extra = t - td.batch_size[1]
        if extra == 0:
            return td
        tail = td[:, -1:].expand(td.batch_size[0], extra).clone()
        tail["valid"] = torch.zeros_like(tail["valid"])
        return torch.cat([td, tail], dim=1)

    return torch.cat([pad(p) for p in parts], dim=0)


# --------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------
def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def _segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distance from points ``p [N, 1, 2]`` to segments ``a -> b [N, S, 2]`` -> ``[N, S]``."""
    ab = b - a
    ap = p - a
    t = ((ap * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
    d = ap - t.unsqueeze(-1) * ab
    return torch.hypot(d[..., 0], d[..., 1])


def pruned_polyline_distance(
    points: torch.Tensor, polyline: torch.Tensor, block: int = 25, keep: int = 4
) -> torch.Tensor:
    """Exactly :func:`deepsea_rl.metrics.polyline_distance` (shared ``[P, 2]`` polyline), faster
    for long polylines such as the dense S reference.

    Segments are grouped in blocks of ``block``; each block's bounding circle gives a lower bound
    of the distance to its segments. Only the ``keep`` blocks with the smallest bounds are searched;
    a point whose best distance exceeds the next block's bound falls back to the full search.
    """
    lead = points.shape[:-1]
    pts = points.reshape(-1, 2).to(polyline.dtype)
    n_seg = polyline.shape[0] - 1
    n_blk = math.ceil(n_seg / block) if n_seg > 0 else 0
    if n_blk <= keep or pts.shape[0] == 0:
        return M.polyline_distance(points, polyline)
    seg = torch.arange(n_blk * block, device=pts.device).clamp(max=n_seg - 1).view(n_blk, block)
    a, b = polyline[:-1][seg], polyline[1:][seg]  # [n_blk, block, 2]
    verts = torch.cat((a, b), dim=1)
    centre = 0.5 * (verts.amin(dim=1) + verts.amax(dim=1))  # [n_blk, 2]
    radius = (verts - centre[:, None]).norm(dim=-1).amax(dim=1)  # [n_blk]
    out = torch.empty(pts.shape[0], dtype=pts.dtype, device=pts.device)
    chunk = max(1, (1 << 21) // (keep * block))
    for lo in range(0, pts.shape[0], chunk):
        p = pts[lo : lo + chunk]
        bound = ((p[:, None] - centre[None]).norm(dim=-1) - radius[None]).clamp_min(0.0)
        order = bound.argsort(dim=1)
        cand = order[:, :keep]  # [c, keep]
        d = _segment_distance(p[:, None], a[cand].flatten(1, 2), b[cand].flatten(1, 2)).amin(dim=1)
        next_bound = bound.gather(1, order[:, keep : keep + 1]).squeeze(1)
        bad = d > next_bound
        if bool(bad.any()):
            d[bad] = M.polyline_distance(p[bad], polyline)
        out[lo : lo + chunk] = d
    return out.reshape(lead)


def trial_metrics(
    steps: TensorDictBase,
    layout: Layout,
    reference: torch.Tensor | None = None,
    control_dt: float = 0.5,
) -> dict[str, np.ndarray]:
    """Per-trial columns (numpy ``[B]``) from a rollout and its layout.

    Always: ``outcome`` (str: success/collision/timeout/unfinished), ``success``, ``collision``,
    ``timeout`` (bool), ``steps``, ``time_s``, ``time_to_goal_s`` (NaN unless success),
    ``average_speed`` (m/s), ``return``, ``slip_penalty_share``, ``control_smoothness``,
    ``final_goal_distance`` (m), start pose and goal. With obstacles: ``min_clearance`` (m, robot
    centre to obstacle surface; collision at ``<= R_eff``) and ``pass_side`` (+1 left / -1 right
    / 0 not passed, of obstacle 0). With a ``reference`` polyline: ``deviation``,
    ``rms_deviation``, ``max_deviation`` (m).
    """
    mask = steps.get("valid")
    xy = steps.get("pose")[..., :2]
    ev = {k: (steps.get(("events", k)).squeeze(-1) & mask).any(dim=1) for k in EVENTS}
    cc_collision = ev["collision"]
    cc_timeout = ev["timeout"] & ~cc_collision
    cc_success = ev["goal"] & ~cc_collision & ~cc_timeout
    n_steps = mask.sum(dim=1)
    outcome = np.where(
        _np(cc_collision),
        "collision",
        np.where(_np(cc_timeout), "timeout", np.where(_np(cc_success), "success", "unfinished")),
    )
    time_s = n_steps.double() * control_dt
    goal = layout.goal.to(xy.device)
    last = (n_steps - 1).clamp(min=0)
    last_xy = xy[torch.arange(xy.shape[0], device=xy.device), last]
    start = layout.start.to(xy.device)
    reward = steps.get("reward").squeeze(-1)
    slip_pen = (steps.get(("reward_terms", "r_slip")).squeeze(-1) < 0).double()
    out: dict[str, np.ndarray] = {
        "outcome": outcome,
        "success": _np(cc_success),
        "collision": _np(cc_collision),
        "timeout": _np(cc_timeout),
        "steps": _np(n_steps),
        "time_s": _np(time_s),
        "time_to_goal_s": _np(torch.where(cc_success, time_s, torch.nan)),
        "average_speed": _np(M.average_speed(steps.get("speed"), mask)),
        "return": _np(torch.where(mask, reward, 0.0).sum(dim=1)),
        "slip_penalty_share": _np(M.masked_mean(slip_pen, mask, dim=-1)),
        "control_smoothness": _np(M.control_smoothness(steps.get("action"), mask)),
        "final_goal_distance": _np((last_xy - goal).norm(dim=-1)),
        "start_x": _np(start[:, 0]),
        "start_y": _np(start[:, 1]),
        "start_heading_deg": _np(torch.rad2deg(start[:, 2])),
        "goal_x": _np(goal[:, 0]),
        "goal_y": _np(goal[:, 1]),
    }
    obstacles = layout.obstacles.to(xy.device)
    if obstacles.shape[1] > 0:
        omask = layout.obstacle_mask.to(xy.device)
        out["min_clearance"] = _np(M.min_clearance(xy, obstacles, omask, mask))
        side = M.pass_side(xy, start[:, :2], goal, obstacles[:, 0], mask)
        out["pass_side"] = _np(torch.where(omask[:, 0], side, 0))
    if reference is not None:
        ref = reference.to(device=xy.device, dtype=xy.dtype)
        dist = pruned_polyline_distance(xy, ref)
        out["deviation"] = _np(M.masked_mean(dist, mask, dim=-1))
        out["rms_deviation"] = _np(M.masked_mean(dist * dist, mask, dim=-1).sqrt())
        worst = torch.where(mask, dist, -torch.inf).amax(dim=-1)
        out["max_deviation"] = _np(torch.where(mask.any(dim=-1), worst, torch.nan))
    return out


def _f(x: Any) -> float | None:
    """JSON-safe float (NaN/inf -> None)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _mean(col: np.ndarray, where: np.ndarray | None = None) -> float | None:
    col = np.asarray(col, dtype=np.float64)
    if where is not None:
        col = col[where]
    col = col[np.isfinite(col)]
    return _f(col.mean()) if col.size else None


def _std(col: np.ndarray) -> float | None:
    col = np.asarray(col, dtype=np.float64)
    col = col[np.isfinite(col)]
    return _f(col.std(ddof=1)) if col.size > 1 else None


def _outcomes(trials: Mapping[str, np.ndarray]) -> dict[str, Any]:
    cc = M.completion_counts(
        torch.as_tensor(trials["success"]),
        torch.as_tensor(trials["collision"]),
        torch.as_tensor(trials["timeout"]),
    )
    return {
        "n_trials": cc["n_trials"],
        "n_success": cc["n_success"],
        "n_collision": cc["n_collision"],
        "n_timeout": cc["n_timeout"],
        "completion_rate": _f(cc["success_rate"]),
        "completion_ci95": [_f(cc["success_ci_low"]), _f(cc["success_ci_high"])],
        "collision_rate": _f(cc["collision_rate"]),
        "timeout_rate": _f(cc["timeout_rate"]),
    }


def _common(trials: Mapping[str, np.ndarray]) -> dict[str, Any]:
    ok = trials["success"].astype(bool)
    out = {
        "average_speed": _mean(trials["average_speed"]),
        "average_speed_std": _std(trials["average_speed"]),
        "time_to_goal_s": _mean(trials["time_to_goal_s"], ok),
        "slip_penalty_share": _mean(trials["slip_penalty_share"]),
        "control_smoothness": _mean(trials["control_smoothness"]),
        "mean_return": _mean(trials["return"]),
    }
    if "min_clearance" in trials:
        clear = np.asarray(trials["min_clearance"], dtype=np.float64)
        finite = clear[np.isfinite(clear)]
        out["min_clearance"] = _mean(clear)
        out["min_clearance_success"] = _mean(clear, ok)
        out["min_clearance_worst"] = _f(finite.min()) if finite.size else None
    return out


def _side_summary(side: np.ndarray, success: np.ndarray) -> dict[str, Any]:
    def shares(s: np.ndarray) -> dict[str, Any]:
        left, right = int((s > 0).sum()), int((s < 0).sum())
        passed = left + right
        return {
            "left": left,
            "right": right,
            "not_passed": int((s == 0).sum()),
            "left_share": _f(left / passed) if passed else None,
            "right_share": _f(right / passed) if passed else None,
        }

    all_, succ = shares(side), shares(side[success.astype(bool)])
    ref = succ if (succ["left"] + succ["right"]) > 0 else all_
    if ref["left_share"] is None:
        strategy = "none"
    elif max(ref["left_share"], ref["right_share"]) >= UNILATERAL_SHARE:
        strategy = "unilateral-" + ("left" if ref["left_share"] >= ref["right_share"] else "right")
    else:
        strategy = "bilateral"
    return {
        "all": all_,
        "success": succ,
        "strategy": strategy,
        "unilateral_threshold": UNILATERAL_SHARE,
    }


def _summarise(
    name: str, trials: Mapping[str, np.ndarray], settings: EvalSettings
) -> dict[str, Any]:
    out = _outcomes(trials)
    out.update(_common(trials))
    robot = settings.env.robot
    if name in PATH_PROTOCOLS:
        ok = trials["success"].astype(bool)
        out.update(
            {
                "deviation": _mean(trials["deviation"]),
                "deviation_std": _std(trials["deviation"]),
                "deviation_success": _mean(trials["deviation"], ok),
                "rms_deviation": _mean(trials["rms_deviation"]),
                "max_deviation": _mean(trials["max_deviation"]),
                "max_deviation_worst": _f(np.nanmax(trials["max_deviation"])),
            }
        )
    if name in ("obstacles", "multidir"):
        clear = np.asarray(trials["min_clearance"], dtype=np.float64)
        safety = robot.effective_radius + robot.safety_distance
        out["safety_violation_rate"] = _f(np.mean(clear < safety))
        out["safety_radius_m"] = safety
        out["collision_radius_m"] = robot.effective_radius
        out["pass_side"] = _side_summary(trials["pass_side"], trials["success"])
    if name == "multidir":
        dirs = trials["direction_deg"]
        per: dict[str, dict[str, Any]] = {}
        for d in settings.directions_deg:
            sel = dirs == d
            per[_dir_key(d)] = _outcomes({k: v[sel] for k, v in trials.items()})
        keys = list(per)
        for metric in ("completion_rate", "collision_rate", "timeout_rate"):
            vals = {k: per[k][metric] for k in keys}
            finite = [v for v in vals.values() if v is not None]
            out[metric] = {
                "per_direction": vals,
                "average": _f(np.mean(finite)) if finite else None,
            }
        out["completion_ci95_per_direction"] = {k: per[k]["completion_ci95"] for k in keys}
        out["directions_deg"] = list(settings.directions_deg)
        out["trials_per_direction"] = settings.trials
    return out


def _dir_key(d: float) -> str:
    return f"{d:g}"


def _repeat_summary(
    steps: TensorDictBase, trials: Mapping[str, np.ndarray], settings: EvalSettings
) -> dict[str, Any]:
    spread = M.trajectory_spread(steps.get("pose")[..., :2], steps.get("valid"))
    out = _outcomes(trials)
    out.update(_common(trials))
    out.update({k: _f(v) for k, v in spread.items()})
    out["n_runs"] = settings.repeat_runs
    out["layout"] = "row 0 of the obstacles test set"
    out["outcomes"] = [str(o) for o in trials["outcome"]]
    return out


def reference_path(name: str) -> torch.Tensor:
    """Reference polyline (m) of a path protocol (the dense S curves, not the 10 m chords)."""
    if name == "straight":
        return M.straight_path()
    if name in PATH_PROTOCOLS:
        return M.dense_reference(name)
    raise EvaluationError(
        f"protocol {name!r} has no reference path; choose from {list(PATH_PROTOCOLS)}"
    )


def run_protocol(
    name: str,
    policy: nn.Module,
    settings: EvalSettings | None = None,
    progress_factory: Callable[[str, int, int], Callable[[int, int], None]] | None = None,
) -> ProtocolResult:
    """Run protocol ``name`` on ``policy``; see the module docstring.

    ``progress_factory(name, n_envs, max_steps)`` may return a ``progress(step, n_alive)``
    callback for the rollout.
    """
    settings = settings or EvalSettings()
    if name not in PROTOCOLS:
        raise EvaluationError(f"unknown protocol {name!r}; choose from {list(PROTOCOLS)}")
    t0 = time.perf_counter()
    layout = protocol_layouts(name, settings)
    env_seed = protocol_seed(settings.seed, name) ^ 0x5EED
    progress = None
    if progress_factory is not None:
        progress = progress_factory(name, int(layout.batch_size[0]), int(layout.max_steps.max()))
    steps = _chunked_rollout(policy, layout.to(settings.device), settings, env_seed, progress)
    steps = steps.to("cpu")
    reference = reference_path(name) if name in PATH_PROTOCOLS else None
    trials = trial_metrics(steps, layout, reference, settings.env.robot.control_dt)
    if name == "multidir":
        trials = {
            "direction_deg": np.repeat(np.asarray(settings.directions_deg), settings.trials),
            **trials,
        }
    trials = {"trial": np.arange(layout.batch_size[0]), **trials}
    if name == "repeat":
        summary = _repeat_summary(steps, trials, settings)
    else:
        summary = _summarise(name, trials, settings)
    summary["steps_rolled_out"] = int(steps.batch_size[1])
    wall = time.perf_counter() - t0
    summary["wall_time_s"] = round(wall, 3)
    return ProtocolResult(name, layout, steps, trials, summary, wall)


def evaluate(
    policy: nn.Module,
    protocols: str | Iterable[str] | None = None,
    settings: EvalSettings | None = None,
    progress_factory: Callable[[str, int, int], Callable[[int, int], None]] | None = None,
) -> dict[str, ProtocolResult]:
    """Run several protocols (default: all) -> ``{name: ProtocolResult}`` in the given order."""
    settings = settings or EvalSettings()
    return {
        name: run_protocol(name, policy, settings, progress_factory)
        for name in parse_protocols(protocols)
    }


# --------------------------------------------------------------------------------------------
# saved rollouts
# --------------------------------------------------------------------------------------------
def load_rollout(directory: str | Path) -> TensorDict:
    """Load ``rollouts/<protocol>/`` (memory-mapped): ``{"steps", "layout", "trial"}``."""
    directory = Path(directory)
    if not (directory / "meta.json").is_file():
        raise EvaluationError(f"{str(directory)!r} is not a saved rollout TensorDict")
    return TensorDict.load_memmap(str(directory))


def layout_from_td(td: TensorDictBase) -> Layout:
    """Rebuild a :class:`Layout` from its saved TensorDict (``load_rollout(...)["layout"]``)."""
    return Layout(**{k: td.get(k).clone() for k in LAYOUT_FIELDS}, batch_size=td.batch_size)


def settings_from_mapping(cfg: Mapping[str, Any]) -> EvalSettings:
    """:class:`EvalSettings` from the evaluate.yaml keys ``trials seed env test``."""
    from deepsea_rl.hydra_config import env_config_from_hydra

    env_section = cfg.get("env") or {}
    try:
        env = env_config_from_hydra({"env": dict(env_section)})
    except ValueError as err:
        raise EvaluationError(str(err)) from None
    test = dict(cfg.get("test") or {})
    known = {f.name for f in dataclasses.fields(EvalSettings)} - {"trials", "seed", "env", "device"}
    unknown = sorted(set(test) - known)
    if unknown:
        raise EvaluationError(f"unknown test option(s) {unknown}; known: {sorted(known)}")
    if isinstance(test.get("directions_deg"), list):
        test["directions_deg"] = tuple(test["directions_deg"])
    trials = cfg.get("trials", 500)
    seed = cfg.get("seed", 0)
    if isinstance(trials, str) and trials.strip().lstrip("-").isdigit():
        trials = int(trials)
    return EvalSettings(
        trials=trials, seed=seed, env=env, device=str(cfg.get("device", "cpu")), **test
    )


# --------------------------------------------------------------------------------------------
# the whole run: policy -> protocols -> metrics.json, CSVs, rollouts, figures, report.md
# --------------------------------------------------------------------------------------------
def _find_key(obj: Any, names: Sequence[str], depth: int = 0) -> Any:
    """First value under any of ``names`` in a nested mapping (shallowest match wins)."""
    if not isinstance(obj, Mapping) or depth > 4:
        return None
    for name in names:
        if name in obj and not isinstance(obj[name], Mapping):
            return obj[name]
    for value in obj.values():
        found = _find_key(value, names, depth + 1)
        if found is not None:
            return found
    return None


def training_nstep(config: Any) -> int | None:
    """The n of the n-step update in a training config (``algo.nstep`` and spellings)."""
    value = _find_key(config, ("nstep", "n_step", "n_steps", "multi_step", "multistep"))
    try:
        return int(value) if value is not None and not isinstance(value, bool) else None
    except (TypeError, ValueError):
        return None


def _training_seed(config: Any) -> int | None:
    if isinstance(config, Mapping) and isinstance(config.get("seed"), int):
        return config["seed"]
    value = _find_key(config, ("seed",))
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _guess_run_dir(policy_path: str | None) -> Path | None:
    """The training run directory above a checkpoint: one with ``.hydra`` or CSV scalar logs."""
    if not policy_path:
        return None
    p = Path(policy_path).resolve()
    for parent in list(p.parents)[:3]:
        if (
            (parent / ".hydra").is_dir()
            or any(parent.glob("*/scalars"))
            or any(parent.glob("*/*/scalars"))
        ):
            return parent
    return None


def _policy_spec(cfg: Mapping[str, Any]) -> Any:
    checkpoint = cfg.get("checkpoint")
    policy = cfg.get("policy")
    name = policy.get("name") if isinstance(policy, Mapping) else policy
    if checkpoint not in (None, ""):
        if name not in (None, "checkpoint"):
            raise EvaluationError(
                f"checkpoint={checkpoint!r} given together with policy={name!r}; choose one"
            )
        return {
            **(dict(policy) if isinstance(policy, Mapping) else {}),
            "name": "checkpoint",
            "path": str(checkpoint),
        }
    if name in (None, "checkpoint"):
        path = policy.get("path") if isinstance(policy, Mapping) else None
        if path in (None, ""):
            raise EvaluationError(
                "no policy to evaluate: pass checkpoint=PATH, or policy=straight / policy=classical"
            )
    return policy


def _tqdm_factory(enabled: bool, names: Sequence[str]) -> Callable | None:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    order = {n: i + 1 for i, n in enumerate(names)}
    bars: list[Any] = []

    def factory(name: str, n_envs: int, max_steps: int) -> Callable[[int, int], None]:
        for bar in bars:
            bar.close()
        bar = tqdm(
            total=max_steps,
            desc=f"[{order.get(name, '?')}/{len(names)}] {name}",
            unit="step",
            leave=True,
            dynamic_ncols=True,
        )
        bars.append(bar)

        def progress(step: int, n_alive: int) -> None:
            bar.set_postfix_str(f"running {n_alive}/{n_envs}", refresh=False)
            bar.update(step - bar.n)
            if n_alive == 0:
                bar.close()

        return progress

    return factory


def run_evaluation(
    cfg: Mapping[str, Any],
    out_dir: str | Path,
    *,
    policy: nn.Module | None = None,
) -> dict[str, Any]:
    """What ``evaluate.py`` does, from its config keys; returns the ``metrics.json`` dict.

    ``cfg`` keys (``conf/evaluate.yaml``): ``checkpoint`` / ``policy``, ``protocol``, ``trials``,
    ``seed``, ``device``, ``threads``, ``env`` (EnvConfig overrides), ``test`` (EvalSettings
    fields), ``save_rollouts``, ``figures``, ``run_dir``, ``progress``. Writes into ``out_dir``:
    ``metrics.json``, ``report.md``, ``trials_<protocol>.csv``, ``rollouts/<protocol>/``
    (memory-mapped TensorDicts) and ``figures/*.png``.

    Raises:
        EvaluationError, PolicyError, CheckpointError (all ``ValueError``): bad input, named.
    """
    from deepsea_rl import plotting, report
    from deepsea_rl.policies import load_policy, policy_info

    t0 = time.perf_counter()
    names = parse_protocols(cfg.get("protocol"))
    settings = settings_from_mapping(cfg)
    threads = cfg.get("threads")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int)):
        raise EvaluationError(f"threads must be null or an integer >= 1, got {threads!r}")
    if threads is not None and threads < 1:
        raise EvaluationError(f"threads must be null or an integer >= 1, got {threads!r}")
    for key in ("save_rollouts", "figures", "progress"):
        if not isinstance(cfg.get(key, False), bool):
            raise EvaluationError(f"{key} must be true or false, got {cfg[key]!r}")
    if threads:
        torch.set_num_threads(int(threads))
    if policy is None:
        policy = load_policy(_policy_spec(cfg), env_config=settings.env)
    policy = policy.to(settings.device)
    info = policy_info(policy)
    if cfg.get("progress") and info.get("path"):  # which file a run directory resolved to
        frames = f", {info['frames']} env frames" if "frames" in info else ""
        print(f"policy: {info['path']}{frames}", file=sys.stderr)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    results = evaluate(policy, names, settings, _tqdm_factory(bool(cfg.get("progress")), names))

    config = info.get("config")
    run_dir = cfg.get("run_dir") or _guess_run_dir(info.get("path"))
    meta = {
        "policy": info,
        "nstep": training_nstep(config),
        "train_seed": _training_seed(config),
        "seed": settings.seed,
        "trials": settings.trials,
        "protocols": names,
        "device": settings.device,
        "threads": torch.get_num_threads(),
        "env_overrides": cfg.get("env") or {},
        "env_config": settings.env.to_dict(),
        "test": {
            k: getattr(settings, k)
            for k in (
                "position_jitter",
                "heading_jitter_deg",
                "steps_per_100m",
                "repeat_runs",
                "directions_deg",
                "max_batch",
            )
        },
        "run_dir": str(run_dir) if run_dir else None,
        "out_dir": str(out.resolve()),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "versions": {"torch": torch.__version__},
    }
    metrics: dict[str, Any] = {"meta": meta}
    for name, res in results.items():
        metrics[name] = res.summary
        report.write_trials_csv(out / f"trials_{name}.csv", res.trials)
    if cfg.get("save_rollouts", True):
        for name, res in results.items():
            res.save(out / "rollouts" / name)

    figures: list[str] = []
    errors: dict[str, str] = {}
    if cfg.get("figures", True):
        fig_dir = out / "figures"
        rts = {name: res.as_tensordict() for name, res in results.items()}
        robot = settings.env.robot
        jobs: list[tuple[str, Callable[[], Any]]] = []
        if "obstacles" in rts:
            jobs.append(
                (
                    "obstacles_trials.png",
                    lambda: plotting.plot_obstacle_trials(
                        rts["obstacles"], fig_dir / "obstacles_trials.png", robot=robot
                    ),
                )
            )
        if any(p in rts for p in PATH_PROTOCOLS):
            jobs.append(
                (
                    "path_following.png",
                    lambda: plotting.plot_path_following(
                        rts, fig_dir / "path_following.png", robot=robot
                    ),
                )
            )
        if "multidir" in rts:
            jobs.append(
                (
                    "multidir_fan.png",
                    lambda: plotting.plot_multidir_fan(
                        rts["multidir"], fig_dir / "multidir_fan.png", robot=robot
                    ),
                )
            )
            jobs.append(
                (
                    "multidir_completion.png",
                    lambda: plotting.plot_multidir_completion(
                        metrics["multidir"], fig_dir / "multidir_completion.png"
                    ),
                )
            )
        if "repeat" in rts:
            jobs.append(
                (
                    "repeat.png",
                    lambda: plotting.plot_repeat(
                        rts["repeat"], fig_dir / "repeat.png", robot=robot
                    ),
                )
            )
        if run_dir:
            jobs.append(
                (
                    "training_curves.png",
                    lambda: plotting.plot_training_curves(run_dir, fig_dir / "training_curves.png"),
                )
            )
        for fname, job in jobs:
            try:
                if job() is not None:
                    figures.append(f"figures/{fname}")
            except Exception as exc:  # a figure must not cost the metrics
                errors[fname] = f"{type(exc).__name__}: {exc}"
    meta["figures"] = figures
    if errors:
        meta["figure_errors"] = errors
    meta["wall_time_s"] = round(time.perf_counter() - t0, 3)
    report.write_json(out / "metrics.json", metrics)
    (out / "report.md").write_text(report.render_report(report.jsonable(metrics), figures))
    return report.jsonable(metrics)
