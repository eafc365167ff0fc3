"""Per-protocol mean and 95 % CI over training seeds, next to the issue's targets.

    python docs/experiments/seeds_table.py <eval dir> [<eval dir> ...] [--baseline <eval dir>]

Each directory is an ``evaluate.py`` output (``metrics.json``) of one training seed, all on the
same test set (``seed=0``, 500 trials). The CI is Student's t over seeds (n - 1 dof); with 3
seeds it is wide. ``--baseline`` adds a column for one reference evaluation (e.g. the
classical controller). ``--versus <eval dir> ...`` (one per seed, same order) prints instead a
paired table: the first set, the second set, their per-seed differences and whether the second
set is better on every seed. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy import stats

from deepsea_rl.evaluation.targets import TARGETS
from deepsea_rl.evaluation.targets import targets_met as targets_met  # re-exported for the scripts

#: (label, protocol, key, format, target) -- the nine targets of deepsea_rl.evaluation.targets.
ROWS = tuple(
    (
        t.label,
        t.protocol,
        t.key if len(t.key) > 1 else t.key[0],
        "f3" if "(m" in t.label else "pct",
        (t.op, t.value),
    )
    for t in TARGETS
)


def value(metrics: dict, protocol: str, key) -> float:
    node = metrics[protocol]
    for k in key if isinstance(key, tuple) else (key,):
        node = node[k]
    return float(node)


def fmt(x: float, kind: str) -> str:
    return f"{100 * x:.1f} %" if kind == "pct" else f"{x:.3f}"


def paired(other: list[dict], base: list[dict]) -> None:
    """Print ``base`` vs ``other`` per seed, their differences and "better on every seed"."""
    print("| protocol | first (per seed) | second (per seed) | paired difference | second better |")
    print("|---" * 5 + "|")
    for label, proto, key, kind, (op, _) in ROWS:
        a = np.array([value(m, proto, key) for m in base])
        b = np.array([value(m, proto, key) for m in other])
        step = 100.0 if kind == "pct" else 1.0
        diff = " / ".join(f"{step * d:+.1f}" if kind == "pct" else f"{d:+.3f}" for d in b - a)
        better = (b > a) if op == ">=" else (b < a)  # the target's direction is "better"
        worse = (b < a) if op == ">=" else (b > a)
        if better.all():
            verdict = "on every seed"
        elif worse.all():
            verdict = "no: worse on every seed"
        elif not (better | worse).any():
            verdict = "equal"
        else:
            verdict = f"on {int(better.sum())} of {len(a)} seeds"
        print(
            f"| {label} | {' / '.join(fmt(v, kind) for v in a)} | "
            f"{' / '.join(fmt(v, kind) for v in b)} | {diff} | {verdict} |"
        )
    ta, tb = [targets_met(m) for m in base], [targets_met(m) for m in other]
    print(
        f"| targets met (of {len(ROWS)}) | {' / '.join(map(str, ta))} (mean {np.mean(ta):.2f}) | "
        f"{' / '.join(map(str, tb))} (mean {np.mean(tb):.2f}) | "
        f"{' / '.join(f'{b - a:+d}' for a, b in zip(ta, tb, strict=True))} | |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--baseline", type=Path, default=None)
    ap.add_argument("--versus", nargs="+", type=Path, default=None)
    args = ap.parse_args()
    runs = [json.loads((d / "metrics.json").read_text()) for d in args.dirs]
    if args.versus:
        if len(args.versus) != len(runs):
            raise SystemExit(
                f"--versus needs {len(runs)} dirs (one per seed), got {len(args.versus)}"
            )
        paired([json.loads((d / "metrics.json").read_text()) for d in args.versus], runs)
        return
    base = json.loads((args.baseline / "metrics.json").read_text()) if args.baseline else None
    head = "| protocol | per seed | mean [95 % CI] | target | every seed meets it |"
    head += " baseline |" if base else ""
    print(head)
    print("|---" * (6 if base else 5) + "|")
    for label, proto, key, kind, (op, target) in ROWS:
        vals = np.array([value(m, proto, key) for m in runs])
        mean = vals.mean()
        if len(vals) > 1:
            half = stats.t.ppf(0.975, len(vals) - 1) * vals.std(ddof=1) / math.sqrt(len(vals))
        else:
            half = float("nan")
        ok = np.all(vals >= target) if op == ">=" else np.all(vals <= target)
        per = ", ".join(fmt(v, kind) for v in vals)
        ci = f"{fmt(mean, kind)} [{fmt(mean - half, kind)}, {fmt(mean + half, kind)}]"
        row = f"| {label} | {per} | {ci} | {op} {fmt(target, kind)} | {'yes' if ok else 'no'} |"
        if base:
            row += f" {fmt(value(base, proto, key), kind)} |"
        print(row)
    met = [targets_met(m) for m in runs]
    per = ", ".join(map(str, met))
    row = f"| targets met (of {len(ROWS)}) | {per} | mean {np.mean(met):.2f} | | |"
    print(row + (f" {targets_met(base)} |" if base else ""))


if __name__ == "__main__":
    main()
