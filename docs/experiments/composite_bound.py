"""Could two members split the work? An upper bound for a per-regime composite of a pair.

    python docs/experiments/composite_bound.py <test eval dir> [...]

Each directory is one training run's small files as committed under ``docs/experiments/``
(``metrics.json`` of ``evaluate.py checkpoint=<run> trials=500 seed=0``). Runs whose training
seeds are ``s`` and ``s + 1000`` form the pairs of a two-learner population.

The nine targets of :mod:`deepsea_rl.evaluation.targets` split into the **obstacle rows**
(obstacles completion, collisions, multidir) and the **path rows** (the six others). A
composite deployment that drives with one member while an obstacle is detected and with the
other off obstacles can meet all nine only if one member meets every obstacle row and one
meets every path row. This prints, per pair, which member meets which group, whether such a
composite *could* meet all nine and whether a single member already does. It is a bound from
the test set (nothing is run): a composite is worth building only on pairs where it could
meet all nine and no single member does. ``--all-pairs`` counts every 2-subset of the runs.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

from deepsea_rl.evaluation.targets import TARGETS

OBSTACLE_PROTOCOLS = ("obstacles", "multidir")
HEADER = (
    "| pair | member s: obstacle / path rows | member s + 1000 | composite could | a member does |"
)


def groups_met(metrics: dict) -> tuple[bool, bool]:
    """``(every obstacle row met, every path row met)`` of one ``metrics.json``."""
    obstacle = [t.met(t.read(metrics)) for t in TARGETS if t.protocol in OBSTACLE_PROTOCOLS]
    path = [t.met(t.read(metrics)) for t in TARGETS if t.protocol not in OBSTACLE_PROTOCOLS]
    return all(obstacle), all(path)


def pair_outcome(a: tuple[bool, bool], b: tuple[bool, bool]) -> tuple[bool, bool]:
    """``(a composite could meet all nine, a member already does)`` for two runs' groups."""
    (oa, pa), (ob, pb) = a, b
    return (oa or ob) and (pa or pb), (oa and pa) or (ob and pb)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument(
        "--all-pairs", action="store_true", help="also count every 2-subset of the runs"
    )
    args = ap.parse_args()
    runs = {}
    for d in args.dirs:
        metrics = json.loads((d / "metrics.json").read_text())
        runs[int(metrics["meta"]["train_seed"])] = groups_met(metrics)
    pairs = sorted(s for s in runs if s + 1000 in runs)
    if not pairs:
        raise SystemExit("no pair of training seeds (s, s + 1000) among the directories")
    print(HEADER)
    print("|---|---|---|---|---|")
    gain = 0
    for s in pairs:
        (oa, pa), (ob, pb) = runs[s], runs[s + 1000]
        could, single = pair_outcome(runs[s], runs[s + 1000])
        gain += could and not single
        yn = lambda v: "yes" if v else "no"  # noqa: E731
        print(f"| {s} | {yn(oa)} / {yn(pa)} | {yn(ob)} / {yn(pb)} | {yn(could)} | {yn(single)} |")
    print(f"\n{gain} of {len(pairs)} pairs: a composite could meet all nine, no member does")
    if args.all_pairs:
        every = [pair_outcome(a, b) for a, b in itertools.combinations(runs.values(), 2)]
        could = sum(c for c, _ in every)
        single = sum(m for _, m in every)
        print(
            f"every 2-subset of the {len(runs)} runs ({len(every)}): a member meets all nine in "
            f"{single} ({single / len(every):.0%}), a composite could in {could} "
            f"({could / len(every):.0%})"
        )


if __name__ == "__main__":
    main()
