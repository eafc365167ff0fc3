"""Evaluation outputs: ``metrics.json``, per-trial CSVs and ``report.md`` (SPEC §6 tables).

``report.md`` is rendered from the ``metrics.json`` dict alone (:func:`render_report`), so a report
can be rebuilt from a finished run. Tables follow the paper's Tables 5-7 with the paper's values
(:data:`PAPER_TABLE5`, :data:`PAPER_TABLE6`, :data:`PAPER_TABLE7`) beside this run's.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "PAPER_TABLE5",
    "PAPER_TABLE6",
    "PAPER_TABLE7",
    "nested_get",
    "PAPER_DIRECTIONS_DEG",
    "jsonable",
    "write_json",
    "write_trials_csv",
    "render_report",
    "markdown_table",
]

#: Table 5 (n = 1): training environment -> straight dev (m), straight speed (m/s), S dev, S speed,
#: obstacle completion rate (fraction), strategy.
PAPER_TABLE5: dict[str, dict[str, Any]] = {
    "ROE": {
        "straight_dev": 0.169,
        "straight_speed": 0.826,
        "s_dev": 0.432,
        "s_speed": 0.806,
        "completion": 0.0,
        "strategy": "unilateral",
    },
    "DTE": {
        "straight_dev": 0.409,
        "straight_speed": 0.802,
        "s_dev": 0.604,
        "s_speed": 0.794,
        "completion": 0.854,
        "strategy": "bilateral",
    },
    "OPE": {
        "straight_dev": 0.685,
        "straight_speed": 0.810,
        "s_dev": 0.734,
        "s_speed": 0.803,
        "completion": 0.066,
        "strategy": "unilateral",
    },
}

#: Table 6 (DTE): n -> straight dev (m), straight speed (m/s), S dev (m), S speed (m/s).
PAPER_TABLE6: dict[int, dict[str, float]] = {
    1: {"straight_dev": 0.413, "straight_speed": 0.803, "s_dev": 0.603, "s_speed": 0.793},
    2: {"straight_dev": 0.149, "straight_speed": 0.806, "s_dev": 0.200, "s_speed": 0.801},
    3: {"straight_dev": 0.148, "straight_speed": 0.814, "s_dev": 0.223, "s_speed": 0.815},
    4: {"straight_dev": 0.144, "straight_speed": 0.820, "s_dev": 0.179, "s_speed": 0.819},
    5: {"straight_dev": 0.128, "straight_speed": 0.822, "s_dev": 0.195, "s_speed": 0.814},
    6: {"straight_dev": 0.150, "straight_speed": 0.826, "s_dev": 0.282, "s_speed": 0.823},
}

PAPER_DIRECTIONS_DEG = (-135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0, 180.0)

#: Table 7 (DTE): n -> completion rate per direction (fractions, PAPER_DIRECTIONS_DEG order)
#: and the paper's average.
PAPER_TABLE7: dict[int, dict[str, Any]] = {
    1: {
        "per_direction": [0.720, 0.714, 0.758, 0.718, 0.746, 0.700, 0.744, 0.710],
        "average": 0.7263,
    },
    2: {
        "per_direction": [0.774, 0.772, 0.784, 0.742, 0.782, 0.778, 0.800, 0.796],
        "average": 0.7785,
    },
    3: {
        "per_direction": [0.946, 0.950, 0.944, 0.934, 0.944, 0.934, 0.928, 0.928],
        "average": 0.9385,
    },
    4: {
        "per_direction": [1.000, 0.992, 0.996, 0.996, 0.996, 0.992, 0.988, 0.996],
        "average": 0.9945,
    },
    5: {
        "per_direction": [1.000, 0.998, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000],
        "average": 0.9998,
    },
    6: {
        "per_direction": [0.960, 0.960, 0.966, 0.976, 0.974, 0.970, 0.972, 0.966],
        "average": 0.9680,
    },
}


# --------------------------------------------------------------------------------------------
# JSON / CSV
# --------------------------------------------------------------------------------------------
def jsonable(obj: Any) -> Any:
    """Plain JSON-able copy: numpy/torch scalars -> Python, NaN/inf -> None, tuples -> lists."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", 1) == 0:
        obj = obj.item()
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def write_json(path: str | Path, data: Mapping[str, Any]) -> Path:
    """Write ``data`` as indented strict JSON (no NaN)."""
    path = Path(path)
    path.write_text(json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n")
    return path


def write_trials_csv(path: str | Path, trials: Mapping[str, np.ndarray]) -> Path:
    """One row per trial, one column per ``trials`` key (floats with 6 significant digits)."""
    path = Path(path)
    keys = list(trials)
    n = len(next(iter(trials.values()))) if keys else 0
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(keys)
        for i in range(n):
            row = []
            for k in keys:
                v = trials[k][i]
                if isinstance(v, (float, np.floating)):
                    row.append("" if not math.isfinite(v) else f"{float(v):.6g}")
                elif isinstance(v, (bool, np.bool_)):
                    row.append(int(v))
                else:
                    row.append(v.item() if hasattr(v, "item") else v)
            writer.writerow(row)
    return path


# --------------------------------------------------------------------------------------------
# markdown
# --------------------------------------------------------------------------------------------
def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(str(h) for h in header) + " |"]
    lines.append("|" + "|".join("---" for _ in header) + "|")
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _num(v: Any, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _pct(v: Any, digits: int = 1) -> str:
    return "–" if v is None else f"{100 * v:.{digits}f} %"


def _ci(ci: Any) -> str:
    if not ci or ci[0] is None or ci[1] is None:
        return ""
    return f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def nested_get(d: Mapping[str, Any] | None, *path: str) -> Any:
    """``d[path[0]][path[1]]...``, or None where a key is missing or a level is no mapping."""
    for key in path:
        if not isinstance(d, Mapping) or key not in d:
            return None
        d = d[key]
    return d


def _strategy(m: Mapping[str, Any] | None) -> str:
    ps = nested_get(m, "pass_side")
    if not ps:
        return "–"
    ref = ps["success"] if (ps["success"]["left"] + ps["success"]["right"]) else ps["all"]
    if ref["left_share"] is None:
        return ps["strategy"]
    return f"{ps['strategy']} (L {_pct(ref['left_share'], 0)} / R {_pct(ref['right_share'], 0)})"


def _policy_label(meta: Mapping[str, Any]) -> str:
    info = meta.get("policy") or {}
    label = str(info.get("name", "policy"))
    nstep = meta.get("nstep")
    if info.get("kind") == "checkpoint":
        label = "checkpoint" + (f" (n = {nstep})" if nstep is not None else "")
    return f"**this run: {label}**"


def _table5(metrics: Mapping[str, Any], label: str) -> str:
    st, sp, ob = metrics.get("straight"), metrics.get("s_path"), metrics.get("obstacles")
    rows = [
        [
            label,
            _num(nested_get(st, "deviation")),
            _num(nested_get(st, "average_speed")),
            _num(nested_get(sp, "deviation")),
            _num(nested_get(sp, "average_speed")),
            _pct(nested_get(ob, "completion_rate")) + _ci(nested_get(ob, "completion_ci95")),
            _strategy(ob),
        ]
    ]
    for env, p in PAPER_TABLE5.items():
        rows.append(
            [
                f"paper, trained in {env} (n = 1)",
                _num(p["straight_dev"]),
                _num(p["straight_speed"]),
                _num(p["s_dev"]),
                _num(p["s_speed"]),
                _pct(p["completion"]),
                p["strategy"],
            ]
        )
    header = [
        "controller",
        "straight dev. (m)",
        "straight speed (m/s)",
        "S dev. (m)",
        "S speed (m/s)",
        "obstacle completion [95 % CI]",
        "strategy (first obstacle)",
    ]
    return markdown_table(header, rows)


def _table6(metrics: Mapping[str, Any], label: str) -> str:
    st, sp = metrics.get("straight"), metrics.get("s_path")
    rows = [
        [
            label,
            _num(nested_get(st, "deviation")),
            _num(nested_get(st, "average_speed")),
            _num(nested_get(sp, "deviation")),
            _num(nested_get(sp, "average_speed")),
            _pct(nested_get(st, "completion_rate")),
            _pct(nested_get(sp, "completion_rate")),
        ]
    ]
    for n, p in PAPER_TABLE6.items():
        rows.append(
            [
                f"paper DTE, n = {n}",
                _num(p["straight_dev"]),
                _num(p["straight_speed"]),
                _num(p["s_dev"]),
                _num(p["s_speed"]),
                "–",
                "–",
            ]
        )
    header = [
        "controller",
        "straight dev. (m)",
        "straight speed (m/s)",
        "S dev. (m)",
        "S speed (m/s)",
        "straight completion",
        "S completion",
    ]
    return markdown_table(header, rows)


def _tight(metrics: Mapping[str, Any], label: str) -> str:
    """The tight S path (``s_tight``, beyond the paper: no paper values to compare with)."""
    m = metrics.get("s_tight")
    rows = [
        [
            label,
            _pct(nested_get(m, "completion_rate")) + _ci(nested_get(m, "completion_ci95")),
            _pct(nested_get(m, "timeout_rate")),
            _num(nested_get(m, "deviation")),
            _num(nested_get(m, "max_deviation")),
            _num(nested_get(m, "average_speed")),
            _num(nested_get(m, "time_to_goal_s"), 1),
        ]
    ]
    header = [
        "controller",
        "completion [95 % CI]",
        "timeout",
        "dev. (m)",
        "max dev. (m)",
        "speed (m/s)",
        "time to goal (s)",
    ]
    return markdown_table(header, rows)


def _table7(metrics: Mapping[str, Any], label: str) -> str:
    md = metrics.get("multidir") or {}
    dirs = md.get("directions_deg") or list(PAPER_DIRECTIONS_DEG)
    per = nested_get(md, "completion_rate", "per_direction") or {}
    rows = [
        [label]
        + [_pct(per.get(f"{d:g}")) for d in dirs]
        + [_pct(nested_get(md, "completion_rate", "average"), 2)]
    ]
    if [float(d) for d in dirs] == list(PAPER_DIRECTIONS_DEG):
        for n, p in PAPER_TABLE7.items():
            rows.append(
                [f"paper DTE, n = {n}"]
                + [_pct(v) for v in p["per_direction"]]
                + [_pct(p["average"], 2)]
            )
    header = ["controller"] + [f"{d:g}°" for d in dirs] + ["average"]
    return markdown_table(header, rows)


def _beyond(metrics: Mapping[str, Any]) -> str:
    rows = []
    for name in ("straight", "s_path", "s_tight", "obstacles", "multidir", "repeat"):
        m = metrics.get(name)
        if not m:
            continue
        comp = m.get("completion_rate")
        coll = m.get("collision_rate")
        tout = m.get("timeout_rate")
        if isinstance(comp, Mapping):
            comp, coll, tout = comp["average"], coll["average"], tout["average"]
        rows.append(
            [
                name,
                m.get("n_trials"),
                _pct(comp) + _ci(m.get("completion_ci95")),
                _pct(coll),
                _pct(tout),
                _num(m.get("time_to_goal_s"), 1),
                _num(m.get("average_speed")),
                _num(m.get("min_clearance"), 2) + " / " + _num(m.get("min_clearance_worst"), 2)
                if "min_clearance" in m
                else "–",
                _pct(m.get("safety_violation_rate")) if "safety_violation_rate" in m else "–",
                _pct(m.get("slip_penalty_share"), 2),
                _num(m.get("control_smoothness")),
                _num(m.get("rms_deviation")) + " / " + _num(m.get("max_deviation"))
                if "rms_deviation" in m
                else "–",
                _num(m.get("wall_time_s"), 1),
            ]
        )
    header = [
        "protocol",
        "trials",
        "completion [95 % CI]",
        "collision",
        "timeout",
        "time to goal (s)",
        "speed (m/s)",
        "min clearance mean / worst (m)",
        "entered R_eff + D_safe",
        "slip-penalty share",
        "smoothness mean abs(Δa)",
        "RMS / max dev. (m)",
        "wall (s)",
    ]
    return markdown_table(header, rows)


def _repeat(metrics: Mapping[str, Any]) -> str:
    m = metrics.get("repeat")
    if not m:
        return ""
    rows = [
        [
            m.get("n_runs"),
            _num(m.get("step_spread"), 2),
            _num(m.get("max_step_spread"), 2),
            _num(m.get("hausdorff"), 2),
            ", ".join(m.get("outcomes", [])),
        ]
    ]
    header = ["runs", "mean step spread (m)", "max step spread (m)", "Hausdorff (m)", "outcomes"]
    return markdown_table(header, rows)


def _meta_lines(meta: Mapping[str, Any]) -> list[str]:
    """The report's header bullets: policy, training run, test set, overrides, protocols."""
    info = meta.get("policy") or {}
    out = [
        f"- policy: `{info.get('name')}` ({info.get('kind')})"
        + (f", file `{info['path']}`" if info.get("path") else "")
    ]
    if info.get("privileged_keys"):
        out.append(f"- privileged inputs read by the policy: {info['privileged_keys']}")
    if meta.get("nstep") is not None:
        out.append(f"- training n-step: {meta['nstep']}, training seed: {meta.get('train_seed')}")
    out.append(
        f"- test seed: {meta.get('seed')}, trials per protocol (per direction for "
        f"multidir): {meta.get('trials')}"
    )
    if meta.get("env_overrides"):
        out.append(f"- env overrides: `{json.dumps(meta['env_overrides'])}`")
    out.append(
        f"- protocols: {', '.join(meta.get('protocols', []))}; total wall time "
        f"{_num(meta.get('wall_time_s'), 1)} s on {meta.get('device', 'cpu')}"
    )
    return out


def _table5_section(metrics: Mapping[str, Any], label: str) -> list[str]:
    """Table 5 layout with the note on deviation and pass-side strategy."""
    return [
        "## Path following and obstacle avoidance (Table 5 layout)",
        "",
        _table5(metrics, label),
        "",
        "S = `s_path`, y = 10 sin(2π x / 100) m (one full S, min radius 25 m). "
        "Deviation = mean distance from the true position to the reference (straight line "
        "/ dense S curve) over a trial's control steps, averaged over all trials (failed ones "
        "included; `deviation_success` in metrics.json averages completed trials only). "
        "Strategy: the side on which the first (blocking) obstacle was passed, over completed "
        f"trials; *unilateral* when one side has at least "
        f"{100 * _strategy_threshold(metrics):.0f} % of the passes.",
        "",
    ]


def _paper_sections(metrics: Mapping[str, Any], label: str) -> list[str]:
    """The sections in the paper's layouts (Tables 5-7, and the tight S path), those that the
    run's protocols fill."""
    have = set(metrics) - {"meta"}
    out: list[str] = []
    if have & {"straight", "s_path", "obstacles"}:
        out += _table5_section(metrics, label)
    if have & {"straight", "s_path"}:
        out += [
            "## Path following vs multi-step setting (Table 6 layout)",
            "",
            _table6(metrics, label),
            "",
        ]
    if "s_tight" in have:
        out += [
            "## Tight S path (beyond the paper)",
            "",
            "`s_tight`: y = 10 sin(2π x / 50) m, min radius 6.3 m. No controller can hold 0.8 m/s "
            "on it under this model (the classical baseline averages ~0.65 m/s); it tests slowing "
            "down for sharp turns. The paper has no values for it.",
            "",
            _tight(metrics, label),
            "",
        ]
    if "multidir" in have:
        md = metrics["multidir"]
        out += [
            "## Multi-directional obstacle avoidance (Table 7 layout)",
            "",
            f"{md.get('trials_per_direction')} OPE-style layouts per direction.",
            "",
            _table7(metrics, label),
            "",
        ]
    return out


def render_report(metrics: Mapping[str, Any], figures: Sequence[str] = ()) -> str:
    """``report.md`` text from a ``metrics.json`` dict and figure paths relative to the report."""
    meta = metrics.get("meta", {})
    out = ["# Evaluation report", "", *_meta_lines(meta), ""]
    out += _targets(metrics)
    out += _paper_sections(metrics, _policy_label(meta))
    out += ["## Beyond the paper", "", _beyond(metrics), ""]
    out.append(
        "Min clearance: robot centre to the nearest obstacle surface (collision at R_eff = "
        "3.355 m, safety zone R_eff + D_safe = 6.355 m). Slip-penalty share: fraction of steps "
        "with r_slip = −1 (max slip > 0.5). Smoothness: mean |a_t − a_(t−1)| over tracks."
    )
    out.append("")
    spacing = _spacing(metrics)
    if spacing:
        out += ["## Collisions by obstacle spacing", "", spacing, ""]
    if "repeat" in metrics:
        out += ["## Repeatability (Fig. 12)", "", _repeat(metrics), ""]
    if figures:
        out += ["## Figures", ""]
        out += [f"![{Path(f).stem}]({f})" for f in figures]
        out.append("")
    return "\n".join(out)


def _targets(metrics: Mapping[str, Any]) -> list[str]:
    """The acceptance-target section (``evaluation.targets``), or nothing when a protocol of
    the targets was not run."""
    from deepsea_rl.evaluation.targets import TARGET_PROTOCOLS, target_rows

    if not all(isinstance(metrics.get(p), Mapping) for p in TARGET_PROTOCOLS):
        return []
    rows = target_rows(metrics)
    table = [
        [r["label"], "–" if r["value"] is None else f"{r['value']:.3f}", r["target"],
         "yes" if r["met"] else "**no**"]
        for r in rows
    ]  # fmt: skip
    met = sum(r["met"] for r in rows)
    return [
        "## Acceptance targets",
        "",
        f"**{met} of {len(rows)} met** (the project's bar, `deepsea_rl/evaluation/targets.py`: "
        "at least the classical baseline on every row and the paper's DTE row beaten; defined "
        "on the test set, seed 0, 500 trials).",
        "",
        markdown_table(["row", "value", "target", "met"], table),
        "",
    ]


def _spacing(metrics: Mapping[str, Any]) -> str:
    """Collision rate by the neighbour gap of the obstacle of closest approach (or "")."""
    rows = []
    for name in ("obstacles", "multidir"):
        by = nested_get(metrics, name, "collision_by_spacing")
        if not by:
            continue
        for cls, c in by.items():
            lo, hi = c["gap_m"]
            gap = f"< {hi:g}" if lo is None else f">= {lo:g}" if hi is None else f"{lo:g}–{hi:g}"
            rows.append(
                [
                    name,
                    f"{cls} ({gap})",
                    c["n_trials"],
                    c["n_collision"],
                    _pct(c["collision_rate"]),
                    _pct(c["collision_share"], 0),
                ]
            )
    if not rows:
        return ""
    header = ["protocol", "neighbour gap (m)", "trials", "collisions", "rate", "share"]
    note = (
        "The gap is between the obstacle the robot came closest to (for a collision, the one "
        "hit) and its nearest neighbour (surface to surface). The observation shows only the "
        "nearest obstacle, so below ~2 R_eff + 6 m a second one is close but unseen."
    )
    return markdown_table(header, rows) + "\n\n" + note


def _strategy_threshold(metrics: Mapping[str, Any]) -> float:
    return float(nested_get(metrics, "obstacles", "pass_side", "unilateral_threshold") or 0.9)
