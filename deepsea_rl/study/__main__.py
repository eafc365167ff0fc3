"""``python -m deepsea_rl.study {aggregate,evaluate,status} ...`` (see :mod:`deepsea_rl.study`).

Examples::

    python -m deepsea_rl.study aggregate multirun/paper --out results/paper
    python -m deepsea_rl.study aggregate multirun/a multirun/b --claims my_claims.yaml \\
        --group-by env,algo.nstep --reps 5000
    python -m deepsea_rl.study evaluate multirun/paper --trials 500      # jobs lacking metrics
    python -m deepsea_rl.study status multirun/paper

Exit status 2 on bad input (no jobs, no evaluated job, a malformed claims file).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

# Idle OpenMP threads sleep instead of spinning (shared CPUs; set before torch loads).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _aggregate(args: argparse.Namespace) -> int:
    from deepsea_rl.study.aggregate import StudyError, aggregate

    try:
        study = aggregate(
            args.dirs,
            out=args.out,
            claims=args.claims,
            group_by=args.group_by.split(",") if args.group_by else None,
            x_key=args.x_key,
            reps=args.reps,
            seed=args.seed,
            figures=not args.no_figures,
            name=args.name,
        )
    except StudyError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(open(study["paths"]["md"]).read())
    print(f"outputs: {os.path.dirname(study['paths']['md'])}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from deepsea_rl.study.jobs import JobStatus, evaluate_job, find_jobs, job_status, write_status

    jobs = find_jobs(args.dirs)
    if not jobs:
        print(f"error: no train.py job directories below {args.dirs}", file=sys.stderr)
        return 2
    opts = {
        "trials": args.trials,
        "protocol": args.protocol,
        "checkpoint": args.checkpoint,
        "seed": args.test_seed,
        "figures": not args.no_figures,
        "save_rollouts": args.save_rollouts,
        "progress": args.progress,
    }
    failed = 0
    for d in jobs:
        status, reason = job_status(d)
        if status == JobStatus.OK and not args.force:
            print(f"{d.name}: already evaluated (--force to redo)")
            continue
        if status not in (JobStatus.OK, JobStatus.NOT_EVALUATED):
            print(f"{d.name}: skipped ({status}: {reason})", file=sys.stderr)
            continue
        try:
            metrics = evaluate_job(d, opts)
        except (ValueError, FileNotFoundError) as err:
            write_status(d, "eval_failed", f"{type(err).__name__}: {err}")
            print(f"{d.name}: evaluation failed: {err}", file=sys.stderr)
            failed += 1
            continue
        write_status(d, "evaluated", "", trials=metrics["meta"].get("trials"))
        print(f"{d.name}: evaluated in {metrics['meta'].get('wall_time_s', 0):.0f} s")
    return 1 if failed else 0


def _status(args: argparse.Namespace) -> int:
    from deepsea_rl.study.jobs import find_jobs, job_status

    jobs = find_jobs(args.dirs)
    for d in jobs:
        status, reason = job_status(d)
        print(f"{status:14s} {d}" + (f"  ({reason})" if reason else ""))
    return 0 if jobs else 2


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m deepsea_rl.study`` (aggregate, evaluate, status)."""
    parser = argparse.ArgumentParser(
        prog="python -m deepsea_rl.study", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("aggregate", help="sweep dirs -> study.md, study.json, figures")
    a.add_argument("dirs", nargs="+", help="multirun (sweep) directories or job directories")
    a.add_argument("--out", default=None, help="output dir (default: <first dir>/study)")
    a.add_argument("--claims", default=None, help="claims YAML (default conf/study/claims.yaml)")
    a.add_argument("--group-by", default=None, help="comma list of keys (default: swept keys)")
    a.add_argument("--x-key", default="algo.nstep", help="x axis of metric-vs-n figures")
    a.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    a.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    a.add_argument("--name", default=None, help="study name (default: the out dir's name)")
    a.add_argument("--no-figures", action="store_true")
    a.add_argument("--quiet", action="store_true", help="do not print study.md")
    a.set_defaults(func=_aggregate)
    e = sub.add_parser("evaluate", help="evaluate finished jobs that have no metrics.json")
    e.add_argument("dirs", nargs="+")
    e.add_argument("--trials", type=int, default=500)
    e.add_argument("--protocol", default="all")
    e.add_argument(
        "--checkpoint",
        default="best",
        help="best (best.pt, final.pt without it: as the sweep's +study=evaluate and evaluate.py "
        "on a run dir) | final | last | path in job",
    )
    e.add_argument("--test-seed", type=int, default=0)
    e.add_argument("--no-figures", action="store_true")
    e.add_argument("--save-rollouts", action="store_true")
    e.add_argument("--progress", action="store_true")
    e.add_argument("--force", action="store_true", help="re-evaluate evaluated jobs")
    e.set_defaults(func=_evaluate)
    s = sub.add_parser("status", help="list the jobs and their status")
    s.add_argument("dirs", nargs="+")
    s.set_defaults(func=_status)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
