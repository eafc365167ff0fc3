"""Env frames per wall second of the default two learners (``train.population=auto``) vs one.

    python bench/population_throughput.py                       # 120 k frames per learner, 1 pair
    python bench/population_throughput.py --frames 60000 --pairs 2 --json /tmp/pop.json
    python bench/population_throughput.py --frames 2000 --override train.validate_every_frames=1000

Each pair runs ``python train.py env=dte algo.nstep=5 seed=S train.frames=F`` twice, in turn
(the order flips each pair):
with ``train.population=1`` (one learner, one core) and with ``train.population=2`` (what
``auto`` gives a single run on a 2-core machine: two learners, a process and a core each). Per
run it reports the process's wall seconds (start-up, env compile, validation and checkpoints
included) and the training loop's frames/s of every learner (``summary.json``); per pair the
ratio of env frames trained per wall second, two learners / one. A short untimed run first
fills the compile cache, so that no timed run pays a cold compile (without it the first run,
one learner, trained at 439 frames/s against its successors' 565-570). It also checks that
member 0 of the population is the one-learner run of the same seed: its ``final.pt`` actor
weights must equal the one-learner run's bit for bit (the learning per frame is unchanged; only
the second core gets a learner of its own). Run it on an otherwise idle machine. Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _run(size: int, frames: int, seed: int, run_dir: Path, extra: list[str]) -> dict:
    """One ``train.py`` process with ``train.population=size``; its wall time and rates."""
    cmd = [
        sys.executable, str(ROOT / "train.py"), "env=dte", "algo.nstep=5", f"seed={seed}",
        f"train.population={size}", f"train.frames={frames}", "train.progress=false",
        "train.export=false", *extra, f"hydra.run.dir={run_dir}",
    ]  # fmt: skip
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"train.py failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    learners = [run_dir] if size == 1 else [run_dir / "members" / str(i) for i in range(size)]
    summaries = [json.loads((d / "summary.json").read_text()) for d in learners]
    total = sum(int(s["frames"]) for s in summaries)
    return {
        "learners": size,
        "wall_s": wall,
        "frames": total,
        "frames_per_wall_s": total / wall,
        "loop_frames_per_s": [float(s["frames_per_s"]) for s in summaries],
        "final": str(learners[0] / "checkpoints" / "final.pt"),
    }


def _same_actor(a: str, b: str) -> bool:
    import torch

    from deepsea_rl.checkpoint import load_checkpoint

    wa, wb = load_checkpoint(Path(a))["actor"], load_checkpoint(Path(b))["actor"]
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120_000, help="env frames per learner")
    parser.add_argument("--pairs", type=int, default=1)
    parser.add_argument("--seed", type=int, default=24)
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--override", nargs="*", default=[], help="more train.py overrides")
    parser.add_argument(
        "--no-warmup", dest="warmup", action="store_false",
        help="skip the short untimed run that compiles the env step first",
    )  # fmt: skip
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPU cores; {args.frames} frames per learner, seed {args.seed}")
    rows, extra = [], list(args.override)
    with tempfile.TemporaryDirectory(prefix="pop_bench_") as tmp:
        if args.warmup:  # fills the inductor cache (env step, validation), so no timed run
            start = time.perf_counter()  # pays a cold compile the other does not
            warm = ["algo.env_compile_step=true", "train.validate_every_frames=2048",
                    "algo.warmup_frames=1024", *extra]  # fmt: skip
            _run(1, 4096, args.seed, Path(tmp) / "warmup", warm)
            print(f"warm-up (not timed against anything): {time.perf_counter() - start:.1f} s")
        for p in range(args.pairs):
            order = (1, 2) if p % 2 == 0 else (2, 1)
            runs = {}
            for size in order:
                runs[size] = _run(size, args.frames, args.seed, Path(tmp) / f"{p}_{size}", extra)
            ratio = runs[2]["frames_per_wall_s"] / runs[1]["frames_per_wall_s"]
            same = _same_actor(runs[1]["final"], runs[2]["final"])
            rows.append({"pair": p, "order": order, "runs": runs, "ratio": ratio, "same": same})
            for size in order:
                r = runs[size]
                print(
                    f"pair {p}, {size} learner(s): {r['wall_s']:.1f} s wall, "
                    f"{r['frames_per_wall_s']:.0f} frames/wall s; loop frames/s "
                    + ", ".join(f"{v:.0f}" for v in r["loop_frames_per_s"])
                )
            print(f"pair {p}: two learners / one = {ratio:.3f}x frames per wall second; "
                  f"member 0 == the one-learner run: {same}")  # fmt: skip
    ratios = [r["ratio"] for r in rows]
    print(f"median ratio {statistics.median(ratios):.3f} over {len(ratios)} pair(s); "
          f"member 0 bit-identical in all: {all(r['same'] for r in rows)}")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"cpu_count": os.cpu_count(), "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
