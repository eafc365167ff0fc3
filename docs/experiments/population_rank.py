"""Which member a population keeps: the validation score against the ranking suite, post hoc.

    python docs/experiments/population_rank.py <test eval dir> [...] \
        --suite docs/experiments/population_rank/suite_1000003 [--suite <dir> ...]

Each test directory is one finished training run's small files as committed under
``docs/experiments/`` (``metrics.json`` of ``evaluate.py checkpoint=<run> trials=500 seed=0``,
``training_summary.json`` with the ``best_score`` of its ``best.pt``). A suite directory holds,
per run, ``seed_<training seed>.json``: the ``metrics.json`` of the same ``best.pt`` on the
ranking suite (what ``deepsea_rl.population.rank_member`` runs),

    python evaluate.py checkpoint=<run>/checkpoints/best.pt \
        protocol=straight,s_path,s_tight,obstacles,multidir trials=500 seed=1000003 \
        save_rollouts=false figures=false

Prints per run its score and targets met (of the nine of ``deepsea_rl.evaluation.targets``) on
the test set and on each suite; the Spearman correlation of each ranking with the test
targets; and, for the pairs (s, s + 1000) present and for every 2-subset of the runs (not
independent: each run is in several), the mean test targets of the member each rule keeps:
``validation`` (highest score, ties to member 0) and ``suite`` (most suite targets, ties to the
score). With several suites, ``merged`` ranks by the targets met by the suites' mean values.
``--sizes 1 2 3 4`` also tables every k-subset for each population size k (the share of
populations whose kept member meets all nine). ``--cross <test eval dir> [...] --cross-suite
<dir> [...]`` tables the mixed populations of two settings: every pair of one run of the
positional directories and one run of the ``--cross`` directories (ranked on their own suite
directories, the same suites in the same order).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

from scipy import stats

from deepsea_rl.evaluation.targets import TARGETS, targets_met


def _load(test_dir: Path, suites: list[Path]) -> dict:
    metrics = json.loads((test_dir / "metrics.json").read_text())
    seed = metrics["meta"]["train_seed"]
    summary = json.loads((test_dir / "training_summary.json").read_text())
    suite = [json.loads((s / f"seed_{seed}.json").read_text()) for s in suites]
    mean = [sum(t.read(m) for m in suite) / len(suite) for t in TARGETS]
    return {
        "seed": seed,
        "dir": f"{test_dir.parent.name}/{test_dir.name}",
        "score": float(summary["best_score"]),
        "test": targets_met(metrics),
        "suite": [targets_met(m) for m in suite],
        "merged": sum(t.met(v) for t, v in zip(TARGETS, mean, strict=True)),
    }


def _rules(n_suites: int) -> dict:
    rules = {"validation": lambda r: (r["score"],)}
    for i in range(n_suites):
        rules[f"suite {i + 1}"] = lambda r, i=i: (r["suite"][i], r["score"])
    if n_suites > 1:
        rules["merged"] = lambda r: (r["merged"], r["score"])
    return rules


def _kept(pairs: list[tuple[dict, dict]], key) -> tuple[float, int]:
    kept = [max(pair, key=key)["test"] for pair in pairs]  # ties: the first (member 0)
    return sum(kept) / len(kept), sum(k == len(TARGETS) for k in kept)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--suite", action="append", type=Path, required=True)
    ap.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=[],
        help="also table every k-subset of the runs for these population sizes k",
    )
    ap.add_argument(
        "--cross",
        nargs="+",
        type=Path,
        default=[],
        help="runs of a second setting: also table every (positional run, cross run) pair",
    )
    ap.add_argument(
        "--cross-suite",
        action="append",
        type=Path,
        default=[],
        help="the suite directories of the --cross runs (as many as --suite, same order)",
    )
    args = ap.parse_args()
    if args.cross and len(args.cross_suite) != len(args.suite):
        ap.error(
            f"--cross needs one --cross-suite per --suite ({len(args.suite)}), "
            f"got {len(args.cross_suite)}"
        )
    if any(k < 1 or k > len(args.dirs) for k in args.sizes):
        ap.error(f"--sizes must lie in 1..{len(args.dirs)} (the number of runs), got {args.sizes}")
    runs = [_load(d, args.suite) for d in args.dirs]
    rules = _rules(len(args.suite))
    names = " | ".join(f"suite {i + 1}" for i in range(len(args.suite)))
    print(f"| training seed | run | score | test targets | {names} |")
    print("|---" * (4 + len(args.suite)) + "|")
    for r in runs:
        suite = " | ".join(str(s) for s in r["suite"])
        print(f"| {r['seed']} | {r['dir']} | {r['score']:.4f} | {r['test']} | {suite} |")
    print()
    test = [r["test"] for r in runs]
    for name, key in rules.items():
        rho, p = stats.spearmanr([key(r)[0] for r in runs], test)
        print(f"Spearman({name}, test targets) = {rho:.2f} (p = {p:.2g}, {len(runs)} runs)")
    by_seed = {r["seed"]: r for r in runs}
    pairs = [(r, by_seed[r["seed"] + 1000]) for r in runs if r["seed"] + 1000 in by_seed]
    pool = list(itertools.combinations(runs, 2))
    cross_runs = [_load(d, args.cross_suite) for d in args.cross]
    cross = [(a, b) for a in runs for b in cross_runs]
    print()
    print("| pairs | n | one run | better member | " + " | ".join(rules) + " |")
    print("|---" * (4 + len(rules)) + "|")
    groups = (("(s, s + 1000)", pairs), ("every 2-subset", pool), ("one of each setting", cross))
    for label, group in groups:
        if not group:
            continue
        # one run: member 0 of a training seed's pair; the mean of both runs otherwise
        one = (
            (lambda a, b: a["test"])
            if group is pairs
            else (lambda a, b: (a["test"] + b["test"]) / 2)
        )
        single = sum(one(a, b) for a, b in group) / len(group)
        oracle = sum(max(a["test"], b["test"]) for a, b in group) / len(group)
        cells = []
        for key in rules.values():
            mean, nine = _kept(group, key)
            cells.append(f"{mean:.2f} ({nine} all nine)")
        print(
            f"| {label} | {len(group)} | {single:.2f} | {oracle:.2f} | " + " | ".join(cells) + " |"
        )
    print()
    for a, b in pairs:
        picks = ", ".join(f"{n}: {max((a, b), key=k)['seed']}" for n, k in rules.items())
        print(f"- pair ({a['seed']}, {b['seed']}): test targets {a['test']} / {b['test']}; {picks}")
    if args.sizes:
        _by_size(runs, args.sizes, rules)


def _by_size(runs: list[dict], sizes: list[int], rules: dict) -> None:
    """Population size k: the mean test targets each rule keeps over every k-subset of the
    runs, and the share of subsets whose kept member meets all nine."""
    print()
    print("| learners k | k-subsets | best member | " + " | ".join(rules) + " |")
    print("|---" * (3 + len(rules)) + "|")
    for k in sizes:
        group = list(itertools.combinations(runs, k))
        best = [max(r["test"] for r in sub) for sub in group]
        cells = [_share(best)]
        for key in rules.values():
            cells.append(_share([max(sub, key=key)["test"] for sub in group]))
        print(f"| {k} | {len(group)} | " + " | ".join(cells) + " |")


def _share(kept: list[int]) -> str:
    nine = sum(k == len(TARGETS) for k in kept)
    return f"{sum(kept) / len(kept):.2f} ({100 * nine / len(kept):.0f} % all nine)"


if __name__ == "__main__":
    main()
