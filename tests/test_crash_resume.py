"""kill -9 of a real `python train.py`, then `resume=<run dir>`: what a crash costs (slow).

The run checkpoints every ``INTERVAL`` env frames (``train.checkpoint_every_frames``); it is
SIGKILLed at a random moment after its first periodic checkpoint, or while a checkpoint is being
written, or its ``last.pt`` is truncated afterwards (a non-atomic copy). The resumed run must
start from the newest complete checkpoint (``last.pt``, else ``last.prev.pt``, saying so), lose
at most one interval of frames, and finish with counters that add up.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tiny import subprocess_env

from deepsea_rl.checkpoint import load_training_checkpoint

ROOT = Path(__file__).resolve().parent.parent
FPB = 32  # frames per collector batch: num_envs 4 x steps_per_batch 8
WARMUP = 96
UPF = 0.25  # algo.updates_per_frame (conf default)
INTERVAL = 8 * FPB  # train.checkpoint_every_frames
COMMON = [
    "algo.num_envs=4",
    "algo.steps_per_batch=8",
    f"algo.warmup_frames={WARMUP}",
    f"algo.updates_per_frame={UPF}",
    "algo.actor_hidden=[8,8]",
    "algo.critic_hidden=[8,8]",
    "algo.batch_size=32",
    "algo.buffer_size=100000",  # a ~15 MB checkpoint: writes last long enough to be hit
    "algo.num_threads=1",
    "env.max_steps=40",
    "train.population=1",  # the killed process is the run itself
    f"train.log_every_frames={FPB}",  # every batch: the log shows how far the killed run got
    f"train.checkpoint_every_frames={INTERVAL}",
    "train.checkpoint_every_minutes=null",
    "train.max_minutes=null",
    "train.progress=false",
    "train.export=false",
    "++train.validate_every_frames=null",
]


def _wait_for(predicate, timeout: float, proc: subprocess.Popen, poll: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(poll)
    return False


def _logged_frames(run: Path) -> int:
    """Largest train/frames step in the killed run's CSV log (a torn last line is skipped)."""
    best = 0
    for path in run.rglob("scalars/train/frames.csv"):
        for line in path.read_text().splitlines():
            try:
                best = max(best, int(float(line.split(",")[0])))
            except ValueError:
                pass
    return best


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["random", "during_write", "truncated_last"])
def test_sigkill_then_resume_loses_at_most_one_interval(tmp_path, moment):
    """SIGKILL after the first periodic checkpoint; resume=<run dir> finishes, counters add up."""
    rng = random.Random(int.from_bytes(os.urandom(4), "little"))
    run, resumed = tmp_path / "run", tmp_path / "resumed"
    ck = run / "checkpoints"
    log = (tmp_path / "killed.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *COMMON, "train.frames=100000000"]
        + [f"hydra.run.dir={run}"],
        cwd=tmp_path,
        env=subprocess_env(),
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        # truncated_last needs a previous complete checkpoint to fall back to: the second one
        first = ck / ("last.prev.pt" if moment == "truncated_last" else "last.pt")
        seen = _wait_for(first.is_file, 240, proc, 0.05)
        assert seen, f"no periodic checkpoint: {(tmp_path / 'killed.log').read_text()[-3000:]}"
        if moment == "during_write":  # a temp file exists only while last.pt is being written
            hit = _wait_for(lambda: any(ck.glob(".last.pt.tmp*")), 60, proc, 0.001)
        else:
            delay = rng.uniform(0.0, 3.0)
            print(f"kill {delay:.3f} s after the first checkpoint")
            time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    assert proc.returncode == -signal.SIGKILL, (tmp_path / "killed.log").read_text()[-3000:]
    if moment == "during_write":
        print(f"temp file seen: {hit}, left by the kill: {list(ck.glob('.last.pt.tmp*'))}")
    reached = _logged_frames(run)
    # a kill between save_checkpoint's two renames leaves only last.prev.pt (documented
    # fallback, with a warning); the random and during_write moments can land there
    between_renames = not (ck / "last.pt").exists() and (ck / "last.prev.pt").is_file()
    if between_renames:
        print("the kill fell between the two renames: only last.prev.pt is left")
    fallback = moment == "truncated_last" or between_renames
    if moment == "truncated_last" and not between_renames:  # e.g. a copy stopped half way
        blob = (ck / "last.pt").read_bytes()
        (ck / "last.pt").write_bytes(blob[: len(blob) // 2])
    expected_file = ck / ("last.prev.pt" if fallback else "last.pt")
    with pytest.warns(UserWarning) if fallback else _no_warning():
        used, data = load_training_checkpoint(run)
    assert used == expected_file
    start = data["training"]["counters"]["frames"]
    assert start >= INTERVAL and start % INTERVAL == 0
    lost = reached - start
    bound = 2 * INTERVAL if fallback else INTERVAL
    print(f"{moment}: killed at >= {reached} frames, resumes at {start}: lost {lost}")
    assert 0 <= lost <= bound

    target = start + 2 * INTERVAL + FPB
    done = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *COMMON, f"train.frames={target}"]
        + [f"resume={run}", f"hydra.run.dir={resumed}"],
        cwd=tmp_path,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    if fallback:
        assert "resuming from the previous complete checkpoint" in done.stderr
        assert "last.prev.pt" in done.stderr
    summary = json.loads((resumed / "summary.json").read_text())
    assert summary["resumed_from"] == str(used)
    assert summary["stop_reason"] == "frames" and not summary["interrupted"]
    # counters add up: whole batches, one update per 1/UPF frames after the warm-up, every
    # completed episode in the table, the final checkpoint agreeing with the summary
    assert summary["frames"] == target == summary["batches"] * FPB
    assert summary["updates"] + summary["update_debt"] == pytest.approx(UPF * (target - WARMUP))
    assert summary["episodes"] >= data["training"]["counters"]["episodes"]
    table = TensorDict.load_memmap(resumed / "episodes")
    assert table.batch_size[0] == summary["episodes"]
    assert int(table["end_frame"].max()) <= target
    final = torch.load(resumed / "checkpoints" / "final.pt", weights_only=True)
    counters = final["training"]["counters"]
    for key in ("frames", "updates", "episodes", "batches"):
        assert counters[key] == summary[key], key


class _no_warning:
    """Context manager: fail on any UserWarning inside."""

    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("error", UserWarning)

    def __exit__(self, *exc):
        self._cm.__exit__(*exc)
        return False
