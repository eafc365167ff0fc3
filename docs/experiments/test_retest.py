"""How much of a run's test result is its 500 trials: the test set against the ranking suite.

    python docs/experiments/test_retest.py <test eval dir> [...] \
        --suite docs/experiments/population_rank/suite_1000003 [--exclude-seed 10]

Each run was evaluated twice on independent draws of the same protocols: the test set
(``evaluate.py checkpoint=<run> trials=500 seed=0``, ``metrics.json`` in the run's directory)
and the ranking suite (``seed=1000003``, ``<suite dir>/seed_<training seed>.json``). Per target
row of ``deepsea_rl.evaluation.targets`` it prints how many runs meet the target on each draw,
on how many runs the two draws agree, the mean of each draw, and a split of the test value's
spread over runs into the draw noise (``sd(test - suite) / sqrt(2)``, the spread of one
draw around the run's own value if the two draws are alike) and the spread between the runs'
own values (``sqrt(var(test) - noise²)``). ``--exclude-seed`` leaves runs out of the spread
(e.g. one that never learned, whose 0 % would dominate every variance).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

from deepsea_rl.evaluation.targets import TARGETS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--suite", type=Path, required=True)
    ap.add_argument("--exclude-seed", type=int, nargs="*", default=[])
    args = ap.parse_args()
    runs = []
    for d in args.dirs:
        test = json.loads((d / "metrics.json").read_text())
        seed = test["meta"]["train_seed"]
        path = args.suite / f"seed_{seed}.json"
        if not path.is_file():
            ap.error(f"no suite result for training seed {seed} of {d}: {path} is missing")
        runs.append((seed, test, json.loads(path.read_text())))
    kept = [r for r in runs if r[0] not in args.exclude_seed]
    if len(kept) < 3:
        ap.error(f"need at least 3 runs for the spreads, got {len(kept)}")
    n = len(runs)
    print(
        f"{n} runs (spreads over {len(kept)}; left out: {sorted(set(args.exclude_seed))})\n\n"
        "| row (target) | test meets | suite meets | draws agree | mean test | mean suite "
        "| sd test | sd draw noise | sd between runs |\n|---|---|---|---|---|---|---|---|---|"
    )
    for t in TARGETS:
        a = [t.read(m) for _, m, _ in runs]
        b = [t.read(s) for _, _, s in runs]
        ka = [t.read(m) for _, m, _ in kept]
        kb = [t.read(s) for _, _, s in kept]
        noise2 = statistics.pvariance([x - y for x, y in zip(ka, kb, strict=True)]) / 2
        total2 = statistics.pvariance(ka)
        between = math.sqrt(max(total2 - noise2, 0.0))
        met_a = sum(t.met(x) for x in a)
        met_b = sum(t.met(y) for y in b)
        agree = sum(t.met(x) == t.met(y) for x, y in zip(a, b, strict=True))
        print(
            f"| {t.label} ({t.op} {t.value:g}) | {met_a} of {n} | {met_b} of {n} | {agree} of {n} "
            f"| {statistics.mean(ka):.4f} | {statistics.mean(kb):.4f} | {math.sqrt(total2):.4f} "
            f"| {math.sqrt(noise2):.4f} | {between:.4f} |"
        )


if __name__ == "__main__":
    main()
