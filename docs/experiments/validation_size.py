"""How well two validation sets predict the test obstacle rows, on the same snapshots.

    python docs/experiments/validation_size.py <study dir A> <study dir B>

Each study dir is an ``--out`` of ``selection_study.py`` (per run: ``validation_rows.csv`` and
evaluated snapshots ``<frames>_<actor>/metrics.json``). For every snapshot that both dirs
validated and that has an evaluation in either, it prints the Pearson r of validation
(ROE + OPE mean success, mean collision) against the test ``obstacles`` completion and
collision rates and the ``multidir`` average completion.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np


def _rows(study: Path) -> dict[tuple[str, str, int], dict]:
    out = {}
    for f in study.glob("*/validation_rows.csv"):
        for r in csv.DictReader(f.open()):
            out[(r["run"], r["actor"], int(r["frames"]))] = r
    return out


def _test(studies: list[Path], run: str, actor: str, frames: int) -> dict | None:
    for s in studies:
        p = s / run / f"{frames:010d}_{actor}" / "metrics.json"
        if p.exists():
            return json.loads(p.read_text())
    return None


def main() -> None:
    studies = [Path(a) for a in sys.argv[1:3]]
    a, b = (_rows(s) for s in studies)
    keys = sorted(set(a) & set(b))
    tests = {k: _test(studies, *k) for k in keys}
    keys = [k for k in keys if tests[k] is not None]
    print(f"{len(keys)} snapshots validated by both sets and evaluated (500 trials, seed 0)")
    test = {
        "obstacles completion": [tests[k]["obstacles"]["completion_rate"] for k in keys],
        "obstacles collisions": [tests[k]["obstacles"]["collision_rate"] for k in keys],
        "multidir average": [tests[k]["multidir"]["completion_rate"]["average"] for k in keys],
    }
    for name, rows in zip((s.name for s in studies), (a, b), strict=True):
        succ = [0.5 * (float(rows[k]["roe/success"]) + float(rows[k]["ope/success"])) for k in keys]
        coll = [
            0.5 * (float(rows[k]["roe/collision"]) + float(rows[k]["ope/collision"])) for k in keys
        ]
        r1 = np.corrcoef(succ, test["obstacles completion"])[0, 1]
        r2 = np.corrcoef(coll, test["obstacles collisions"])[0, 1]
        r3 = np.corrcoef(succ, test["multidir average"])[0, 1]
        err = np.abs(np.array(succ) - np.array(test["obstacles completion"])).mean()
        print(
            f"{name}: r(success, obstacles completion) = {r1:.3f}, r(collision, obstacles "
            f"collisions) = {r2:.3f}, r(success, multidir) = {r3:.3f}, mean |success - "
            f"obstacles completion| = {100 * err:.2f} points"
        )


if __name__ == "__main__":
    main()
