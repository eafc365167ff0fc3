"""What ``train.population=2`` keeps, from evaluated runs of both members' seeds.

    python docs/experiments/population_posthoc.py --pairs <dir0>:<dir1> [<dir0>:<dir1> ...]
    python docs/experiments/population_posthoc.py --pool <dir> [<dir> ...]

Each directory is one finished training run's small files as committed under
``docs/experiments/`` (``metrics.json`` of ``evaluate.py checkpoint=<run> trials=500 seed=0`` and
``training_summary.json`` of the run, whose ``best_score`` is the validation score of its
``best.pt``). A member is exactly the plain run of its seed (``tests/test_population.py``), so
the population of training seed ``s`` is the pair (run ``s``, run ``s + 1000``) and keeps the
one with the higher ``best_score`` (ties: member 0), as ``deepsea_rl.population`` does.

``--pairs`` prints one row per training seed: both members' scores and targets met (of the
nine of issue 8, ``seeds_table.py``) and the kept one's. ``--pool`` takes every ``--size``-subset
(default 2) of the given runs as if it were a population (not independent: each run is in
several subsets) and reports the mean targets met of the kept member against a single run.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

from seeds_table import targets_met


def _run(path: str) -> dict:
    d = Path(path)
    summary = json.loads((d / "training_summary.json").read_text())
    metrics = json.loads((d / "metrics.json").read_text())
    return {"dir": d.name, "score": float(summary["best_score"]), "met": targets_met(metrics)}


def _keep(*runs: dict) -> dict:
    """The kept member: the highest score, ties to the earlier run (the lower member index)."""
    return max(runs, key=lambda r: r["score"])


def pairs(specs: list[str]) -> None:
    print("| population | member 0: score, targets | member 1: score, targets | kept | targets |")
    print("|---|---|---|---|---|")
    kept, singles = [], []
    for spec in specs:
        d0, d1 = spec.split(":")
        a, b = _run(d0), _run(d1)
        k = _keep(a, b)
        kept.append(k["met"])
        singles.append(a["met"])
        print(
            f"| {a['dir']} + {b['dir']} | {a['score']:.4f}, {a['met']} | {b['score']:.4f}, "
            f"{b['met']} | {k['dir']} | **{k['met']}** |"
        )
    n = len(kept)
    print(
        f"\nkept: mean {sum(kept) / n:.2f} targets, all nine on {sum(m == 9 for m in kept)} of {n};"
        f" member 0 alone: mean {sum(singles) / n:.2f}, all nine on "
        f"{sum(m == 9 for m in singles)} of {n}"
    )


def pool(dirs: list[str], size: int = 2) -> None:
    runs = [_run(d) for d in dirs]
    if not 2 <= size <= len(runs):
        raise SystemExit(f"--size must be between 2 and the {len(runs)} runs, got {size}")
    subsets = list(itertools.combinations(runs, size))
    kept = [_keep(*sub)["met"] for sub in subsets]
    single = [r["met"] for r in runs]
    print(
        f"{len(runs)} runs, {len(subsets)} populations of {size}: kept member mean "
        f"{sum(kept) / len(kept):.2f} targets (all nine in {sum(m == 9 for m in kept)} of "
        f"{len(kept)}; fewer than 7 in {sum(m < 7 for m in kept)}); a single run "
        f"{sum(single) / len(single):.2f} (all nine on {sum(m == 9 for m in single)} of "
        f"{len(single)}; fewer than 7 on {sum(m < 7 for m in single)})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", nargs="+", default=[], help="member0_dir:member1_dir per seed")
    ap.add_argument("--pool", nargs="+", default=[], help="runs to combine in every way")
    ap.add_argument("--size", type=int, default=2, help="members per population for --pool")
    args = ap.parse_args()
    if args.pairs:
        pairs(args.pairs)
    if args.pool:
        pool(args.pool, args.size)
    if not (args.pairs or args.pool):
        ap.error("give --pairs and/or --pool")


if __name__ == "__main__":
    main()
