"""Figures of the evaluation (matplotlib ``Figure`` objects saved as PNG; no pyplot state).

Every function takes a *rollout TensorDict* as saved under ``rollouts/<protocol>/`` (see
:meth:`deepsea_rl.evaluation.ProtocolResult.as_tensordict` and
:func:`deepsea_rl.evaluation.load_rollout`): ``{"steps": [B, T], "layout": [B], "trial": [B]}``,
so the notebook and the CLI draw the same figures. Lengths in m, angles in rad.

- :func:`plot_obstacle_trials`: representative obstacle-avoidance trials, robot footprint
  (L x W = 6 x 3 m) at a few poses, obstacles with the collision (R_O + R_eff) and safety
  (R_O + R_eff + D_safe) circles;
- :func:`plot_repeat`: the repeated runs of one layout (Fig. 12);
- :func:`plot_path_following`: trajectories vs the reference (Fig. 6 / 11);
- :func:`plot_multidir_fan`, :func:`plot_multidir_completion`: Fig. 13/14 and Table 7;
- :func:`read_scalar_logs`, :func:`plot_training_curves`: training curves (Fig. 5 / 9 / 10) from
  a run's CSV scalar logs.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import torch
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from deepsea_rl.config import RobotParams
from deepsea_rl.evaluation.metrics import OUTCOMES, classify_outcome, polyline_distance
from deepsea_rl.evaluation.protocols import reference_path
from deepsea_rl.evaluation.report import PAPER_DIRECTIONS_DEG, PAPER_TABLE7
from deepsea_rl.evaluation.settings import PATH_PROTOCOLS
from deepsea_rl.population import chosen_member_dir

__all__ = [
    "draw_footprint",
    "draw_obstacles",
    "plot_obstacle_trials",
    "plot_repeat",
    "plot_path_following",
    "plot_multidir_fan",
    "plot_multidir_completion",
    "read_scalar_logs",
    "plot_training_curves",
]

OUTCOME_COLORS = {
    "success": "tab:green",
    "collision": "tab:red",
    "timeout": "tab:orange",
    "unfinished": "tab:gray",
}


# --------------------------------------------------------------------------------------------
# primitives
# --------------------------------------------------------------------------------------------
def draw_footprint(
    ax: Any, x: float, y: float, heading: float, robot: RobotParams | None = None, **kw: Any
) -> None:
    """Robot body rectangle (length x width, centred on the pose, rotated by ``heading``)."""
    robot = robot or RobotParams()
    hl, hw = robot.length / 2, robot.width / 2
    c, s = math.cos(heading), math.sin(heading)
    corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
    pts = [(x + c * a - s * b, y + s * a + c * b) for a, b in corners]
    kw = {"fill": False, "lw": 0.8, **kw}
    ax.add_patch(Polygon(pts, closed=True, **kw))


def draw_obstacles(
    ax: Any,
    obstacles: np.ndarray,
    mask: np.ndarray | None = None,
    robot: RobotParams | None = None,
    color: str = "0.45",
    alpha: float = 0.6,
    label: bool = True,
) -> None:
    """Obstacle discs, their collision circle (+R_eff, dotted) and safety circle (+R_eff+D_safe)."""
    robot = robot or RobotParams()
    first = True
    for i, (ox, oy, r) in enumerate(np.asarray(obstacles).reshape(-1, 3)):
        if mask is not None and not bool(np.asarray(mask).reshape(-1)[i]):
            continue
        lab = label and first
        ax.add_patch(
            Circle((ox, oy), r, color=color, alpha=alpha, lw=0, label="obstacle" if lab else None)
        )
        ax.add_patch(
            Circle(
                (ox, oy),
                r + robot.effective_radius,
                fill=False,
                ls=":",
                lw=0.8,
                color=color,
                label="collision (R_O + R_eff)" if lab else None,
            )
        )
        ax.add_patch(
            Circle(
                (ox, oy),
                r + robot.effective_radius + robot.safety_distance,
                fill=False,
                ls="--",
                lw=0.8,
                color=color,
                label="safety (R_O + R_eff + D_safe)" if lab else None,
            )
        )
        first = False


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def _trial_xy(rt: Any, i: int) -> tuple[np.ndarray, np.ndarray]:
    """``(xy [T_i + 1, 2], heading [T_i + 1])`` of trial ``i``: start pose then valid steps."""
    steps = rt["steps"]
    valid = _np(steps["valid"][i]).astype(bool)
    pose = _np(steps["pose"][i])[valid]
    start = _np(rt["layout"]["start"][i])
    xy = np.vstack([start[None, :2], pose[:, :2]])
    heading = np.concatenate([[start[2]], pose[:, 2]])
    return xy, heading


def _outcome(rt: Any, i: int) -> str:
    """Outcome name of trial ``i`` (:func:`~deepsea_rl.evaluation.metrics.classify_outcome`)."""
    trial = rt["trial"]
    flags = (torch.as_tensor(_np(trial[k][i])) for k in ("success", "collision", "timeout"))
    return OUTCOMES[int(classify_outcome(*flags))]


def _plot_trial(
    ax: Any,
    rt: Any,
    i: int,
    color: str,
    footprints: int = 5,
    robot: RobotParams | None = None,
    label: str | None = None,
    lw: float = 1.4,
) -> None:
    xy, heading = _trial_xy(rt, i)
    ax.plot(xy[:, 0], xy[:, 1], color=color, lw=lw, label=label)
    if footprints > 0 and len(xy) > 1:
        idx = np.unique(np.linspace(0, len(xy) - 1, footprints + 1).round().astype(int))
        for k in idx:
            draw_footprint(ax, xy[k, 0], xy[k, 1], heading[k], robot, color=color)


def _goal(rt: Any, i: int) -> np.ndarray:
    lay = rt["layout"]
    n = int(_np(lay["num_waypoints"][i]))
    return _np(lay["waypoints"][i])[max(n - 1, 0)]


def _subplots(rows: int = 1, cols: int = 1, **kw: Any) -> tuple[Figure, np.ndarray]:
    """A pyplot-free figure (works under any backend, inside notebooks too) and its axes grid."""
    fig = Figure(figsize=kw.pop("figsize", None))
    axes = fig.subplots(rows, cols, squeeze=False, **kw)
    return fig, axes


def _cmap(name: str, n: int) -> np.ndarray:
    return matplotlib.colormaps[name](np.linspace(0.0, 0.85 if name == "viridis" else 1.0, n))


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    return path


# --------------------------------------------------------------------------------------------
# obstacle protocols
# --------------------------------------------------------------------------------------------
def representative_trials(rt: Any, k: int = 6) -> list[int]:
    """Up to ``k`` diverse trials: a left and a right successful pass, a collision, a timeout,
    then further successes (then anything)."""
    trial = rt["trial"]
    n = int(rt.batch_size[0])
    outcome = [_outcome(rt, i) for i in range(n)]
    side = _np(trial["pass_side"]) if "pass_side" in trial.keys() else np.zeros(n)
    picks: list[int] = []

    def take(pred: Any) -> None:
        for i in range(n):
            if i not in picks and pred(i):
                picks.append(i)
                return

    take(lambda i: outcome[i] == "success" and side[i] > 0)
    take(lambda i: outcome[i] == "success" and side[i] < 0)
    take(lambda i: outcome[i] == "collision")
    take(lambda i: outcome[i] == "timeout")
    for want in ("success", None):
        for i in range(n):
            if len(picks) >= k:
                break
            if i not in picks and (want is None or outcome[i] == want):
                picks.append(i)
    return sorted(picks[:k])


def plot_obstacle_trials(
    rt: Any,
    path: str | Path,
    k: int = 6,
    robot: RobotParams | None = None,
    title: str = "Obstacle avoidance (OPE test layouts)",
) -> Path:
    """Grid of representative trials, each over its own obstacle layout."""
    picks = representative_trials(rt, k)
    cols = min(3, max(1, len(picks)))
    rows = math.ceil(len(picks) / cols)
    fig, axes = _subplots(rows, cols, figsize=(4.6 * cols, 4.4 * rows))
    lay = rt["layout"]
    for ax, i in zip(axes.flat, picks, strict=False):
        draw_obstacles(ax, _np(lay["obstacles"][i]), _np(lay["obstacle_mask"][i]), robot)
        oc = _outcome(rt, i)
        _plot_trial(ax, rt, i, OUTCOME_COLORS[oc], robot=robot, label="trajectory")
        start, goal = _np(lay["start"][i]), _goal(rt, i)
        ax.plot(*start[:2], "ks", ms=5, label="start")
        ax.plot(*goal, "k*", ms=10, label="target")
        ax.set_title(f"trial {i}: {oc}", fontsize=9)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(picks) :]:
        ax.axis("off")
    if picks:
        axes.flat[0].legend(fontsize=6, loc="best")
    fig.suptitle(title)
    return _save(fig, path)


def plot_repeat(rt: Any, path: str | Path, robot: RobotParams | None = None) -> Path:
    """The repeated runs of one layout, overlaid (Fig. 12)."""
    fig, axes = _subplots(figsize=(6.5, 6))
    ax = axes[0, 0]
    lay = rt["layout"]
    draw_obstacles(ax, _np(lay["obstacles"][0]), _np(lay["obstacle_mask"][0]), robot)
    colors = _cmap("viridis", int(rt.batch_size[0]))
    for i in range(int(rt.batch_size[0])):
        _plot_trial(
            ax, rt, i, colors[i], footprints=4, robot=robot, label=f"run {i + 1}: {_outcome(rt, i)}"
        )
    ax.plot(*_np(lay["start"][0])[:2], "ks", ms=5)
    ax.plot(*_goal(rt, 0), "k*", ms=10, label="target")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Repeatability: one layout, fresh noise per run")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return _save(fig, path)


def plot_multidir_fan(rt: Any, path: str | Path, robot: RobotParams | None = None) -> Path:
    """One representative trial per target direction (first success, else first trial)."""
    trial = rt["trial"]
    dirs = _np(trial["direction_deg"])
    uniq = list(dict.fromkeys(dirs.tolist()))
    colors = _cmap("tab10", 10)
    fig, axes = _subplots(figsize=(8, 8))
    ax = axes[0, 0]
    lay = rt["layout"]
    for j, d in enumerate(uniq):
        idx = np.flatnonzero(dirs == d)
        ok = [i for i in idx if _outcome(rt, int(i)) == "success"]
        i = int(ok[0] if ok else idx[0])
        col = colors[j % 10]
        draw_obstacles(
            ax,
            _np(lay["obstacles"][i]),
            _np(lay["obstacle_mask"][i]),
            robot,
            color=col,
            alpha=0.25,
            label=False,
        )
        rate = float(np.mean([_outcome(rt, int(k)) == "success" for k in idx]))
        _plot_trial(ax, rt, i, col, footprints=0, robot=robot, label=f"{d:g}°: {100 * rate:.1f} %")
        xy, heading = _trial_xy(rt, i)
        draw_footprint(
            ax, xy[-1, 0], xy[-1, 1], heading[-1], robot, color=col, fill=True, alpha=0.8
        )
        ax.plot(*_goal(rt, i), "x", color=col, ms=8)
    ax.plot(0, 0, "ks", ms=6)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.grid(alpha=0.3)
    ax.legend(
        title="direction: completion", fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0)
    )
    ax.set_title("Multi-directional test: representative trials (filled block = end pose)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return _save(fig, path)


def plot_multidir_completion(
    summary: Mapping[str, Any], path: str | Path, paper_n: Sequence[int] = (1, 5)
) -> Path:
    """Completion rate per direction (bars, Wilson 95 % CI) with the paper's Table 7 rows."""
    dirs = summary["directions_deg"]
    keys = [f"{d:g}" for d in dirs]
    rates = np.array([summary["completion_rate"]["per_direction"][k] or 0.0 for k in keys])
    ci = summary.get("completion_ci95_per_direction", {})
    bounds = np.array([ci.get(k) or [r, r] for k, r in zip(keys, rates, strict=True)], dtype=float)
    bounds = np.where(np.isfinite(bounds), bounds, rates[:, None])
    yerr = np.clip(np.stack([rates - bounds[:, 0], bounds[:, 1] - rates]), 0.0, None)
    fig, axes = _subplots(figsize=(8, 4))
    ax = axes[0, 0]
    x = np.arange(len(dirs))
    ax.bar(
        x,
        100 * rates,
        yerr=100 * yerr,
        capsize=3,
        color="tab:blue",
        alpha=0.7,
        label="this run",
    )
    if [float(d) for d in dirs] == list(PAPER_DIRECTIONS_DEG):
        for n, style in zip(paper_n, ("k--", "k:", "k-."), strict=False):
            ax.plot(
                x,
                100 * np.array(PAPER_TABLE7[n]["per_direction"]),
                style,
                marker="o",
                ms=3,
                label=f"paper n = {n}",
            )
    ax.set_xticks(x, [f"{d:g}°" for d in dirs])
    ax.set_ylim(0, 105)
    ax.set_ylabel("completion rate (%)")
    ax.set_title(f"Multi-directional completion (average {100 * rates.mean():.1f} %)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


# --------------------------------------------------------------------------------------------
# path following
# --------------------------------------------------------------------------------------------
def plot_path_following(
    rts: Mapping[str, Any], path: str | Path, n_show: int = 20, robot: RobotParams | None = None
) -> Path:
    """Per path protocol (straight, s_path, s_tight): reference curve, ``n_show`` trajectories,
    the median-deviation trial highlighted with footprints; below, the lateral error along x of
    the shown trials."""
    names = [n for n in PATH_PROTOCOLS if n in rts]
    fig, axes = _subplots(
        2, len(names), figsize=(7 * len(names), 7), gridspec_kw={"height_ratios": [2, 1]}
    )
    for col, name in enumerate(names):
        rt = rts[name]
        ax, ax2 = axes[0, col], axes[1, col]
        ref = _np(reference_path(name))
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
        wp = _np(rt["layout"]["waypoints"][0])
        ax.plot(wp[:, 0], wp[:, 1], "k.", ms=5, label="waypoints (10 m)")
        dev = _np(rt["trial"]["deviation"])
        n = len(dev)
        order = np.argsort(np.where(np.isfinite(dev), dev, np.inf))
        median = int(order[(np.isfinite(dev).sum() - 1) // 2]) if np.isfinite(dev).any() else 0
        for i in range(min(n, n_show)):
            xy, _ = _trial_xy(rt, i)
            oc = _outcome(rt, i)
            ax.plot(xy[:, 0], xy[:, 1], color=OUTCOME_COLORS[oc], lw=0.6, alpha=0.5)
            ax2.plot(xy[:, 0], _lateral_error(xy, ref), color=OUTCOME_COLORS[oc], lw=0.6, alpha=0.5)
        _plot_trial(
            ax,
            rt,
            median,
            "tab:blue",
            footprints=6,
            robot=robot,
            label=f"median trial {median} ({dev[median]:.3f} m)",
        )
        ax.set_title(f"{name}: {min(n, n_show)} of {n} trials (green = completed)")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax2.set_xlabel("x (m)")
        ax2.set_ylabel("distance to reference (m)")
        ax2.grid(alpha=0.3)
    return _save(fig, path)


def _lateral_error(xy: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Distance (m) from each point to the polyline ``ref`` (numpy in, numpy out)."""
    return polyline_distance(torch.as_tensor(xy), torch.as_tensor(ref)).numpy()


# --------------------------------------------------------------------------------------------
# training curves
# --------------------------------------------------------------------------------------------
def read_scalar_logs(run_dir: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar series under ``run_dir`` -> ``{name: (steps, values)}``, sorted by step.

    Reads torchrl ``CSVLogger`` files (``<exp>/scalars/<name>.csv``, lines ``step,value``, no
    header; ``name`` may contain ``/``) and, more loosely, any other CSV with a header whose
    columns are numbers (each column becomes ``<file stem>/<column>`` against the first column
    or the row index). Unparsable lines, non-finite values and empty files are skipped;
    duplicate steps (a resumed run) keep the last value. A population's run directory
    (``train.population``, ``population.json``) reads its kept member's ``members/<i>/``.
    """
    run_dir = Path(run_dir)
    run_dir = chosen_member_dir(run_dir) or run_dir  # not both members' curves mixed
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if not run_dir.exists():
        return out
    for f in sorted(run_dir.rglob("*.csv")):
        parts = f.relative_to(run_dir).parts
        if "rollouts" in parts:
            continue
        if "scalars" in parts:
            k = parts.index("scalars")
            name = "/".join(parts[k + 1 :])[: -len(".csv")]
            series = _read_step_value(f)
            if series is not None:
                out[name] = series
        else:
            out.update(_read_table(f))
    return out


def _read_step_value(f: Path) -> tuple[np.ndarray, np.ndarray] | None:
    data: dict[float, float] = {}
    try:
        lines = f.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in lines:
        cells = line.strip().split(",")
        if len(cells) < 2:
            continue
        try:
            step, value = float(cells[0]), float(cells[-1])
        except ValueError:
            continue
        if math.isfinite(step) and math.isfinite(value):
            data[step] = value
    if not data:
        return None
    steps = np.array(sorted(data))
    return steps, np.array([data[s] for s in steps])


def _read_table(f: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    try:
        with f.open(newline="", errors="replace") as fh:
            rows = list(csv.reader(fh))
    except OSError:
        return {}
    if len(rows) < 2:
        return {}
    header = [h.strip() for h in rows[0]]
    cols: dict[str, list[float]] = {h: [] for h in header}
    for row in rows[1:]:
        if len(row) != len(header):
            continue
        for h, cell in zip(header, row, strict=True):
            try:
                cols[h].append(float(cell))
            except ValueError:
                cols[h].append(float("nan"))
    numeric = [h for h in header if cols[h] and np.isfinite(cols[h]).any()]
    if not numeric:
        return {}
    x_name = next(
        (
            h
            for h in numeric
            if h.lower() in ("step", "episode", "episodes", "frames", "env_steps", "iteration")
        ),
        None,
    )
    x = np.array(cols[x_name]) if x_name else np.arange(len(rows) - 1, dtype=float)
    out = {}
    for h in numeric:
        if h == x_name:
            continue
        y = np.array(cols[h])
        ok = np.isfinite(y) & np.isfinite(x)
        if ok.any():
            out[f"{f.stem}/{h}"] = (x[ok], y[ok])
    return out


def _rolling(y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Trailing rolling mean and std over ``window`` points (shorter at the start)."""
    c1 = np.concatenate([[0.0], np.cumsum(y)])
    c2 = np.concatenate([[0.0], np.cumsum(y * y)])
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(0, idx - window)
    cnt = idx - lo
    mean = (c1[idx] - c1[lo]) / cnt
    var = np.maximum((c2[idx] - c2[lo]) / cnt - mean**2, 0.0)
    return mean, np.sqrt(var)


def _find(logs: Mapping[str, Any], patterns: Sequence[str]) -> str | None:
    for pat in patterns:
        for name in logs:
            if name == pat or name.endswith("/" + pat) or name.split("/")[-1] == pat:
                return name
    for pat in patterns:
        for name in logs:
            if pat in name:
                return name
    return None


def plot_training_curves(
    run_dir: str | Path | Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    window: int = 100,
) -> Path | None:
    """Return (``window``-point mean with a ±1 std envelope) and success rate vs step.

    ``run_dir`` is a training run directory (or the dict of :func:`read_scalar_logs`). Returns
    ``None`` (no figure) when no return or success series is found.
    """
    logs = run_dir if isinstance(run_dir, Mapping) else read_scalar_logs(run_dir)
    ret = _find(logs, ["train/episode_return", "episode_return", "return", "reward"])
    succ = _find(logs, ["train/success_rate", "success_rate", "success"])
    if ret is None and succ is None:
        return None
    panels = [p for p in (ret, succ) if p is not None]
    fig, axes = _subplots(1, len(panels), figsize=(6.5 * len(panels), 4))
    for ax, name in zip(axes.flat, panels, strict=True):
        x, y = logs[name]
        if name == succ and "rate" in name.split("/")[-1]:
            ax.plot(x, 100 * y if y.max() <= 1.0 else y, color="tab:green", label=name)
            ax.set_ylabel("success rate (%)")
        else:
            mean, std = _rolling(y, window)
            scale = 100 if name == succ and y.max() <= 1.0 else 1
            ax.plot(x, scale * y, color="0.7", lw=0.5, label=f"{name} (raw)")
            ax.plot(x, scale * mean, color="tab:blue", label=f"{window}-point mean")
            ax.fill_between(
                x,
                scale * (mean - std),
                scale * (mean + std),
                color="tab:blue",
                alpha=0.2,
                label="±1 std envelope",
            )
            ax.set_ylabel("success (%)" if name == succ else "episode return")
        ax.set_xlabel("step (as logged)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Training curves")
    return _save(fig, path)
