"""Per-trial rows and protocol summaries (the JSON aggregates of ``metrics.json``).

:func:`trial_metrics` turns a rollout (``[B, T]`` step records) and its layouts into per-trial
columns; :func:`summarise` and :func:`repeat_summary` aggregate them per protocol. The metric
definitions themselves live in :mod:`deepsea_rl.evaluation.metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from deepsea_rl.env import EVENTS
from deepsea_rl.evaluation import metrics as M
from deepsea_rl.evaluation.settings import PATH_PROTOCOLS, EvalSettings
from deepsea_rl.scenarios import Layout

__all__ = [
    "UNILATERAL_SHARE",
    "TIGHT_GAP_MARGIN",
    "trial_metrics",
    "spacing_summary",
    "summarise",
    "repeat_summary",
]

#: Share of passes on one side above which the obstacle strategy is called unilateral.
UNILATERAL_SHARE = 0.9


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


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
    centre to obstacle surface; collision at ``<= R_eff``), ``neighbour_gap`` (m, surface gap
    from the obstacle of closest approach to its nearest neighbour, ``inf`` without one) and
    ``pass_side`` (+1 left / -1 right / 0 not passed, of obstacle 0). With a ``reference``
    polyline: ``deviation``, ``rms_deviation``, ``max_deviation`` (m).
    """
    mask = steps.get("valid")
    xy = steps.get("pose")[..., :2]
    ev = {k: (steps.get(("events", k)).squeeze(-1) & mask).any(dim=1) for k in EVENTS}
    code = M.classify_outcome(ev["goal"], ev["collision"], ev["timeout"])
    cc_success, cc_collision, cc_timeout = code == 0, code == 1, code == 2
    n_steps = mask.sum(dim=1)
    outcome = np.asarray(M.OUTCOMES)[_np(code)]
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
        per_obstacle = M.clearance_per_obstacle(xy, obstacles, omask, mask)
        out["min_clearance"] = _np(per_obstacle.amin(dim=1))
        out["neighbour_gap"] = _np(M.neighbour_gap(per_obstacle, obstacles, omask))
        side = M.pass_side(xy, start[:, :2], goal, obstacles[:, 0], mask)
        out["pass_side"] = _np(torch.where(omask[:, 0], side, 0))
    if reference is not None:
        ref = reference.to(device=xy.device, dtype=xy.dtype)
        out.update({k: _np(v) for k, v in M.deviation_metrics(xy, ref, mask).items()})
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


#: Extra width (m) beyond the robot's 2 R_eff below which a gap between two obstacles counts
#: as tight (docs/classical_baseline.md's failure classes).
TIGHT_GAP_MARGIN = 6.0


def spacing_summary(
    gap: np.ndarray, collision: np.ndarray, effective_radius: float
) -> dict[str, dict[str, Any]]:
    """Trials and collisions by the neighbour gap of the obstacle of closest approach.

    Classes (m): ``overlap`` gap < 0; ``closed`` 0 <= gap < 2 R_eff (the robot does not fit
    through); ``tight`` below 2 R_eff + :data:`TIGHT_GAP_MARGIN`; ``open`` wider, or no
    neighbour. Each: ``gap_m`` [low, high] (None = unbounded), ``n_trials``, ``n_collision``,
    ``collision_rate`` (None without trials), ``collision_share`` (of all collisions).
    """
    gap = np.asarray(gap, dtype=np.float64)
    hit = np.asarray(collision).astype(bool)
    width = 2.0 * effective_radius
    bounds = {
        "overlap": (None, 0.0),
        "closed": (0.0, width),
        "tight": (width, width + TIGHT_GAP_MARGIN),
        "open": (width + TIGHT_GAP_MARGIN, None),
    }
    total = int(hit.sum())
    out: dict[str, dict[str, Any]] = {}
    for name, (lo, hi) in bounds.items():
        sel = np.ones_like(hit) if lo is None else gap >= lo
        if hi is not None:
            sel = sel & (gap < hi)
        n, c = int(sel.sum()), int((sel & hit).sum())
        out[name] = {
            "gap_m": [lo, hi],
            "n_trials": n,
            "n_collision": c,
            "collision_rate": _f(c / n) if n else None,
            "collision_share": _f(c / total) if total else None,
        }
    return out


def summarise(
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
        out["collision_by_spacing"] = spacing_summary(
            trials["neighbour_gap"], trials["collision"], robot.effective_radius
        )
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


def repeat_summary(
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
