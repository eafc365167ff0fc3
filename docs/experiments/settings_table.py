"""One column per setting: each target's mean over seeds, the per-seed values, the seeds meeting it.

    cd docs/experiments
    python settings_table.py "n = 4=nstep_4/seed_24,nstep_4/seed_3" \
        "n = 5=deploy_balanced_default/seed_24,deploy_balanced_default/seed_3"

Each argument is ``LABEL=DIR[,DIR...]`` (split at the last ``=``): the ``evaluate.py``
output directories (``metrics.json``, test set seed 0, 500 trials) of one setting, one per
training seed, in the same seed order for every setting. Prints the Markdown table of the
n-step section of docs/experiments.md: a cell is ``mean (seed 1 / seed 2 / ...), k of n``, the
last row the targets met per seed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from seeds_table import ROWS, fmt, targets_met, value


def column(dirs: list[Path]) -> list[str]:
    """The cells of one setting, one per row of :data:`ROWS`, then the targets-met cell."""
    metrics = [json.loads((d / "metrics.json").read_text()) for d in dirs]
    cells = []
    for _label, proto, key, kind, (op, target) in ROWS:
        vals = [value(m, proto, key) for m in metrics]
        met = sum((v >= target) if op == ">=" else (v <= target) for v in vals)
        per_seed = " / ".join(fmt(v, kind).removesuffix(" %") for v in vals)
        mean = sum(vals) / len(vals)
        cells.append(f"{fmt(mean, kind)} ({per_seed}), {met} of {len(vals)}")
    counts = [targets_met(m) for m in metrics]
    cells.append(f"**{sum(counts) / len(counts):.2f}** ({' / '.join(str(c) for c in counts)})")
    return cells


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("settings", nargs="+", help="LABEL=DIR[,DIR...]")
    args = p.parse_args()
    labels, columns = [], []
    for arg in args.settings:
        label, sep, dirs = arg.rpartition("=")
        if not sep or not label or not dirs:
            raise SystemExit(f"expected LABEL=DIR[,DIR...], got {arg!r}")
        paths = [Path(d) for d in dirs.split(",")]
        missing = [str(d) for d in paths if not (d / "metrics.json").is_file()]
        if missing:
            raise SystemExit(f"no metrics.json in {', '.join(missing)}")
        labels.append(label)
        columns.append(column(paths))
    print("| protocol (target) | " + " | ".join(labels) + " |")
    print("|---" * (len(labels) + 1) + "|")
    names = []
    for label, _, _, kind, (op, target) in ROWS:
        bound = f"{100 * target:g} %" if kind == "pct" else f"{target:g}"
        names.append(f"{label} ({'≥' if op == '>=' else '≤'} {bound})")
    for i, name in enumerate([*names, "targets met (of 9)"]):
        print(f"| {name} | " + " | ".join(col[i] for col in columns) + " |")


if __name__ == "__main__":
    main()
