"""Evaluation wall time with glibc's default ``malloc`` vs ``allocator.reuse_freed_memory``.

    python bench/malloc_reuse.py --checkpoint /path/to/best.pt   # 8 x 500 multidir, 6 pairs
    python bench/malloc_reuse.py --trials 100 --pairs 3            # quick look (fresh actor)
    python bench/malloc_reuse.py --protocol obstacles --json /tmp/malloc.json

The allocator setting is process-wide, so each run is its own process (``--child``): one
``run_protocol(protocol, policy, EvalSettings(trials=N, seed=S))`` call on one torch thread,
with ``DEEPSEA_RL_MALLOC_TUNING=0`` (``default``: glibc as it comes) or with
:func:`~deepsea_rl.allocator.reuse_freed_memory` (``reuse``: what ``train.py`` and
``evaluate.py`` do). The two alternate in pairs, the order flipping each pair, so machine load
hits both alike. Per run it reports the protocol's seconds (process start-up excluded), the
minor page faults during the protocol (``getrusage``) and the peak RSS; per pair the ratio
default / reuse; and whether the per-trial columns and every per-step record of the trials' own
steps (``valid``) hash the same in every run (they must: the arithmetic is unchanged). Not a test.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODES = ("default", "reuse")


def _digest(result) -> str:  # noqa: ANN001 - a ProtocolResult
    """sha256 over the per-trial columns and the trials' own per-step records."""
    import numpy as np
    from eval_speed import _bits  # the byte view eval_speed's bit-identity check compares

    h = hashlib.sha256()
    for key in sorted(result.trials):
        col = np.asarray(result.trials[key])
        h.update(key.encode())
        h.update(col.tobytes() if col.dtype.kind in "biufc" else repr(col.tolist()).encode())
    valid = result.steps.get("valid")
    for key in sorted(result.steps.keys(include_nested=True, leaves_only=True), key=str):
        h.update(str(key).encode())
        h.update(_bits(result.steps.get(key)[valid]).numpy().tobytes())
    return h.hexdigest()


def child(args: argparse.Namespace) -> None:
    """One timed protocol run in this process, printed as one JSON line."""
    if args.child == "reuse":
        from deepsea_rl.allocator import reuse_freed_memory

        applied = reuse_freed_memory()
    else:
        applied = False
    import torch

    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT / "bench"))
    from eval_speed import network_policy

    from deepsea_rl.evaluation import EvalSettings, run_protocol
    from deepsea_rl.policies import load_policy, policy_info

    settings = EvalSettings(trials=args.trials, seed=args.seed)
    if args.checkpoint:  # the env observes as many obstacles as the actor was trained with
        k = policy_info(load_policy(Path(args.checkpoint))).get("observed_obstacles")
        if isinstance(k, int):
            settings.env = dataclasses.replace(settings.env, observed_obstacles=k)
    policy = network_policy(args.checkpoint)
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    start = time.perf_counter()
    result = run_protocol(args.protocol, policy, settings)
    seconds = time.perf_counter() - start
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    line = {
        "mode": args.child,
        "applied": applied,
        "seconds": seconds,
        "minor_faults": faults,
        "peak_rss_mb": rss_mb,
        "digest": _digest(result),
    }
    print(json.dumps(line))


def _run_child(mode: str, args: argparse.Namespace) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode]
    cmd += ["--protocol", args.protocol, "--trials", str(args.trials), "--seed", str(args.seed)]
    if args.checkpoint:
        cmd += ["--checkpoint", args.checkpoint]
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env = dict(os.environ, PYTHONPATH=path)
    env["DEEPSEA_RL_MALLOC_TUNING"] = "1" if mode == "reuse" else "0"
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"{mode} run failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--protocol", default="multidir")
    p.add_argument("--trials", type=int, default=500, help="trials (per direction for multidir)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", default=None, help="network actor file (default: fresh)")
    p.add_argument("--pairs", type=int, default=6, help="default/reuse pairs")
    p.add_argument("--json", default=None, help="write the runs and the summary here")
    p.add_argument("--child", choices=MODES, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args)
        return
    if args.pairs < 1:
        raise SystemExit(f"--pairs must be >= 1, got {args.pairs}")
    runs: list[dict] = []
    ratios = []
    for i in range(args.pairs):
        order = MODES if i % 2 == 0 else MODES[::-1]
        pair = {mode: _run_child(mode, args) for mode in order}
        runs += [pair[m] for m in order]
        ratio = pair["default"]["seconds"] / pair["reuse"]["seconds"]
        ratios.append(ratio)
        print(
            f"pair {i + 1}: default {pair['default']['seconds']:.2f} s "
            f"({pair['default']['minor_faults']} faults), reuse {pair['reuse']['seconds']:.2f} s "
            f"({pair['reuse']['minor_faults']} faults): default / reuse {ratio:.3f}",
            flush=True,
        )
    by_mode = {m: [r for r in runs if r["mode"] == m] for m in MODES}
    same = len({r["digest"] for r in runs}) == 1
    summary = {
        "protocol": args.protocol,
        "trials": args.trials,
        "checkpoint": args.checkpoint,
        "pairs": args.pairs,
        "ratio_median": statistics.median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "bit_identical": same,
        "applied": all(r["applied"] for r in by_mode["reuse"]),
        "load_average_end": os.getloadavg(),
        **{
            f"{m}_{k}": statistics.median(r[k] for r in by_mode[m])
            for m in MODES
            for k in ("seconds", "minor_faults", "peak_rss_mb")
        },
    }
    print(
        f"median: default {summary['default_seconds']:.2f} s, "
        f"reuse {summary['reuse_seconds']:.2f} s;"
        f" default / reuse {summary['ratio_median']:.3f} [{summary['ratio_min']:.3f}, "
        f"{summary['ratio_max']:.3f}]; faults {summary['default_minor_faults']:.0f} -> "
        f"{summary['reuse_minor_faults']:.0f}; peak RSS {summary['default_peak_rss_mb']:.0f} -> "
        f"{summary['reuse_peak_rss_mb']:.0f} MB; results bit-identical: {same}"
    )
    if not summary["applied"]:
        print("note: mallopt was not applied (not glibc?): both modes ran the default allocator")
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": summary, "runs": runs}, indent=2))


if __name__ == "__main__":
    main()
