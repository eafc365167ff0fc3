"""The most two cores give this machine: two independent TD3 updaters against one, same run.

    python bench/two_core_ceiling.py                        # 128x128, batch 512, 20 s windows
    python bench/two_core_ceiling.py --hidden 256 256 --pairs 5 --json /tmp/ceiling.json

Issue 9 asks for >= 1.7x one core's training frames/s on two cores. The TD3 update is ~98 % of
a training run, so this times the plain-torch TD3 update of ``bench/update_speed.py`` (twin
LayerNorm critics and an actor, the default's sizes) in separate processes, each on one
intra-op thread, in three modes per round:

- ``one``: one process alone;
- ``two``: two processes at once, started at the same instant, each timing the same window;
  they share nothing, so their summed updates/s is the ceiling of *any* two-core mode of one
  learner (threads, data-parallel processes, an asynchronous collector) on this machine;
- ``threads``: one process on two intra-op threads (``OMP_WAIT_POLICY=ACTIVE``), what
  ``algo.num_threads=2`` does.

The modes alternate within each round (so machine drift hits them alike) and the script
prints per round and as medians: ``two`` / ``one`` (the ceiling) and ``threads`` / ``one``.
Run it on an otherwise idle machine; not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def worker(args: argparse.Namespace) -> None:
    """Warm up, wait for ``--start-at`` (epoch s), then count updates for ``--seconds``."""
    import torch

    sys.path.insert(0, str(HERE))
    from update_speed import PlainTD3, random_batch

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    td3 = PlainTD3(args.hidden, layer_norm=True)
    batch = random_batch(args.batch)
    for i in range(args.warmup):
        td3.update(batch, update_actor=i % 2 == 1)
    delay = args.start_at - time.time()
    if delay > 0:
        time.sleep(delay)
    late = max(0.0, -delay)  # s this worker started after the shared instant
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < args.seconds:
        td3.update(batch, update_actor=n % 2 == 1)
        n += 1
    print(
        json.dumps({"updates": n, "seconds": elapsed, "updates_per_s": n / elapsed, "late_s": late})
    )


def _launch(args: argparse.Namespace, threads: int, start_at: float) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), OMP_WAIT_POLICY="ACTIVE")
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        "--threads",
        str(threads),
        "--hidden",
        *map(str, args.hidden),
        "--batch",
        str(args.batch),
        "--seconds",
        str(args.seconds),
        "--warmup",
        str(args.warmup),
        "--start-at",
        repr(start_at),
    ]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)


def _run(args: argparse.Namespace, processes: int, threads: int) -> list[float]:
    """Updates/s of each of ``processes`` workers timed over the same window."""
    start_at = time.time() + args.startup
    procs = [_launch(args, threads, start_at) for _ in range(processes)]
    rates = []
    for p in procs:
        out, _ = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"a worker failed (exit {p.returncode}); run it alone to see why")
        res = json.loads(out.strip().splitlines()[-1])
        if res["late_s"] > 0.5:
            print(
                f"warning: a worker started {res['late_s']:.1f} s after the shared start, so the "
                f"windows overlap only partly; raise --startup (now {args.startup:g} s)",
                file=sys.stderr,
            )
        rates.append(res["updates_per_s"])
    return rates


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hidden", type=int, nargs="+", default=[128, 128])
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--seconds", type=float, default=20.0, help="timed window per worker")
    p.add_argument("--warmup", type=int, default=200, help="untimed updates first")
    p.add_argument("--pairs", type=int, default=3, help="rounds of one / two / threads")
    p.add_argument("--startup", type=float, default=8.0, help="s allowed for import + warm-up")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--start-at", type=float, default=0.0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(args)
        return
    if args.seconds <= 0 or args.pairs < 1 or args.batch < 1:
        p.error(
            f"need --seconds > 0, --pairs >= 1, --batch >= 1 (got {args.seconds}, "
            f"{args.pairs}, {args.batch})"
        )
    rounds = []
    print(
        f"TD3 update (plain torch), hidden {args.hidden}, batch {args.batch}, "
        f"{args.seconds:g} s windows, {args.pairs} rounds",
        flush=True,
    )
    for r in range(args.pairs):
        one = _run(args, 1, 1)[0]
        two = _run(args, 2, 1)
        threads = _run(args, 1, 2)[0]
        row = {
            "one": one,
            "two": two,
            "threads": threads,
            "two_over_one": sum(two) / one,
            "threads_over_one": threads / one,
        }
        rounds.append(row)
        print(
            f"round {r + 1}: one {one:.1f} upd/s | two {two[0]:.1f} + {two[1]:.1f} = "
            f"{sum(two):.1f} ({row['two_over_one']:.2f}x) | two threads {threads:.1f} "
            f"({row['threads_over_one']:.2f}x)",
            flush=True,
        )
    med = {k: statistics.median(r[k] for r in rounds) for k in ("two_over_one", "threads_over_one")}
    print(
        f"median: two independent processes / one = {med['two_over_one']:.2f}x "
        f"(the ceiling of any two-core mode here); two threads / one = "
        f"{med['threads_over_one']:.2f}x"
    )
    if args.json:
        info = {
            "args": {k: v for k, v in vars(args).items() if k not in ("worker", "start_at")},
            "cpu": os.cpu_count(),
            "rounds": rounds,
            "median": med,
        }
        args.json.write_text(json.dumps(info, indent=2, default=str))


if __name__ == "__main__":
    main()
