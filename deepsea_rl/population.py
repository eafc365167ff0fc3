"""Independent learners side by side, the one meeting the most targets kept (``train.population``).

``python train.py env=dte algo.nstep=5`` (``train.population=auto``, the default:
:func:`resolve_size` makes it 2 for a single run on a machine with two cores) or
``train.population=2`` trains two complete, independent runs at once, one process each
(``train.population_jobs`` at a time, default all of them), and keeps the member whose
``best.pt`` meets the most acceptance targets (:mod:`deepsea_rl.evaluation.targets`) on a
**ranking suite**: ``evaluate.py``'s protocols on a held-out seed
(``train.population_rank_seed``, default 1000003; the test set is seed 0), ties broken by the
validation score (:mod:`deepsea_rl.validation`). ``train.population_rank=validation`` keeps
the highest validation score instead (the earlier rule). Member ``i`` is
exactly the run ``python train.py seed=<seed + 1000 i> train.population=1 ...`` with the same
other settings: member 0 is the plain run of ``seed``, and the stride keeps the members of
seeds 0 … 999 apart, so a sweep over ``seed`` never trains one member twice.

The run directory then holds::

    members/<i>/                 a complete run directory per member (its own logs, checkpoints)
    members/<i>/train.log        the member's stdout and stderr
    members/<i>/ranking/         evaluate.py's outputs of the ranking suite on its best.pt
    checkpoints/best.pt          copy of the chosen member's best.pt (what evaluate.py takes)
    checkpoints/final.pt         copy of the chosen member's final.pt
    actor_exported.pt2           copy of the chosen member's export (if it wrote one)
    population.json              every member's seed, score, frames and outcome; the choice
    summary.json                 the chosen member's summary plus the population block

Why (docs/experiments.md, "Two learners, the better validated one kept" and "Ranking the
members on a held-out suite"): the default run's test results vary more between seeds than
between most settings tried, and a second learner costs only the core that a one-learner run
leaves idle. The validation score ranks runs by targets met with Spearman 0.46 over 17 runs;
the ranking suite (25-53 s per member) with 0.84. Three learners of 600 k frames each
(docs/experiments.md, "Three learners of 600 k frames", 9 runs) were no better than two of
800 k: a 600 k learner meets fewer targets (6.56 against 7.63 per run).

``python train.py resume=<run dir> <same overrides>`` resumes every member in its own
``members/<i>/`` (``auto`` takes the directory's member count) and chooses again.
:func:`select_member` redoes the choice from the members' ``summary.json``
(``python -m deepsea_rl.population select <run dir> [--rule=validation]`` from the shell).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Member ``i`` trains with ``seed + SEED_STRIDE * i``.
SEED_STRIDE = 1000
#: Files of the chosen member copied into the population's run directory.
CHOSEN_FILES = ("checkpoints/best.pt", "checkpoints/final.pt", "actor_exported.pt2")
MEMBERS_DIR = "members"
MEMBER_CONFIG = "member_config.json"
RECORD = "population.json"


#: ``train.population=auto``: this many learners for a single run on a machine with the cores.
AUTO = "auto"
AUTO_SIZE = 2

#: ``train.population_rank``: most targets met on the ranking suite, or the validation score.
RANK_RULES = ("targets", "validation")
#: ``members/<i>/RANK_DIR``: the ranking suite's evaluate.py outputs and ``ranking.json``.
RANK_DIR = "ranking"
#: The test set's evaluation seed, which the ranking suite must not use.
TEST_SEED = 0


class PopulationError(RuntimeError):
    """A population run cannot go on (a member failed, nothing validated, a bad directory)."""


def member_seed(seed: int, index: int) -> int:
    """Member ``index``'s training seed in the population of ``seed``: ``seed + 1000 index``."""
    return int(seed) + SEED_STRIDE * index


def member_seeds(seed: int, size: int) -> list[int]:
    """The training seeds of a population of ``size`` for ``seed``."""
    return [member_seed(seed, i) for i in range(size)]


def resume_members(resume: str | Path | None) -> int:
    """How many ``members/<i>/`` run directories ``resume`` holds (0: not a population's).

    Counts ``members/0``, ``members/1``, … up to the first missing index.
    """
    if not resume:
        return 0
    members = Path(str(resume)) / MEMBERS_DIR
    count = 0
    while (members / str(count)).is_dir():
        count += 1
    return count


def resolve_size(plain: Mapping[str, Any], *, single_run: bool) -> tuple[int, str]:
    """``train.population`` as a number of learners, and why (one line for the log).

    An integer is returned as it is. ``auto`` (the default) gives, in this order:

    - with ``resume=<dir>``: the member count of a population's run directory, else 1 (a plain
      run resumes as one);
    - 1 when this is not a single run: a job of a multirun sweep (``-m``: one learner per job,
      so a sweep compares the runs of its seeds and a parallel launcher keeps one process per
      job) or :func:`deepsea_rl.training.train` called from Python, not from ``train.py``;
    - 1 with validation off (nothing to choose by), with ``algo.device`` not ``cpu``, or with
      fewer CPU cores than :data:`AUTO_SIZE` × ``algo.num_threads`` (``0``/``null``: all cores);
    - else :data:`AUTO_SIZE` (2): two learners, one core each, the better ranked one kept.
    """
    size = plain["train"].get("population", AUTO)
    if size != AUTO:
        return size, f"train.population={size}"
    resume = plain.get("resume")
    if resume:
        count = resume_members(resume)
        if count:
            return count, f"train.population=auto: {count}, the members of resume={resume}"
        return 1, "train.population=auto: 1, resume= is a single run's"
    if not single_run:
        return 1, "train.population=auto: 1 (a sweep job, or train() called from Python)"
    algo = plain.get("algo") or {}
    if not plain["train"].get("validate_every_frames"):
        return 1, "train.population=auto: 1 (validation off: nothing to choose by)"
    if str(algo.get("device", "cpu")) != "cpu":
        return 1, f"train.population=auto: 1 (algo.device={algo.get('device')})"
    threads = algo.get("num_threads") or 0
    cores = os.cpu_count() or 1
    if not threads or cores < AUTO_SIZE * threads:
        return 1, (
            f"train.population=auto: 1 ({cores} CPU cores, algo.num_threads={threads or 'all'})"
        )
    return AUTO_SIZE, (
        f"train.population=auto: {AUTO_SIZE} learners on {cores} CPU cores, the better "
        "ranked one kept (train.population=1: one learner)"
    )


def member_config(plain: Mapping[str, Any], index: int) -> dict[str, Any]:
    """Member ``index``'s config: the population's with its seed, population 1, no bar.

    With ``resume=<population run dir>`` the member resumes from ``members/<index>``.
    """
    cfg = json.loads(json.dumps(plain))
    cfg["seed"] = member_seed(plain["seed"], index)
    if plain.get("resume"):
        cfg["resume"] = str(Path(str(plain["resume"])) / MEMBERS_DIR / str(index))
    cfg["train"]["population"] = 1
    cfg["train"]["population_jobs"] = None
    cfg["train"]["progress"] = False
    return cfg


@dataclass
class _Member:
    index: int
    seed: int
    run_dir: Path
    process: subprocess.Popen | None = None
    returncode: int | None = None


def _check(plain: Mapping[str, Any], size: int, jobs: int | None) -> int:
    """The number of members run at once; raises ValueError for settings a population refuses.

    ``size`` and ``jobs`` are the validated ``train.population`` / ``train.population_jobs``.
    """
    resume = plain.get("resume")
    if resume:
        found = resume_members(resume)  # members/0 .. members/<found - 1>
        if found < size:
            raise ValueError(
                f"train.population={size} resumes a population run directory, but "
                f"resume={resume!r} has no {MEMBERS_DIR}/{found}/ (a single run resumes "
                "with train.population=1)"
            )
    every = plain["train"].get("validate_every_frames")
    if not every:
        raise ValueError(
            f"train.population={size} keeps the member with the best validation score, but "
            f"train.validate_every_frames is {every!r} (off); set it (default 100000)"
        )
    if isinstance(plain.get("seed"), bool) or not isinstance(plain.get("seed"), int):
        raise ValueError(f"seed must be an integer, got {plain.get('seed')!r}")
    return min(size, jobs if jobs is not None else size)


def _start(member: _Member, cfg: Mapping[str, Any]) -> None:
    member.run_dir.mkdir(parents=True, exist_ok=True)
    (member.run_dir / MEMBER_CONFIG).write_text(json.dumps(cfg, indent=2))
    env = dict(os.environ)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as train.py sets it
    # the child imports this package from where the parent did (also without pip install)
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH")) if p
    )
    mode = "a" if cfg.get("resume") else "w"  # a resumed member's log goes on
    log = open(member.run_dir / "train.log", mode)  # noqa: SIM115 (the child holds it)
    member.process = subprocess.Popen(
        [sys.executable, "-m", "deepsea_rl.population", "member", str(member.run_dir)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        # its own session: a Ctrl-C in the terminal reaches the parent only, which passes one
        # SIGINT on (a second one would make the member give up without its checkpoint)
        start_new_session=True,
    )
    log.close()  # the child holds its own descriptor


def _frames_done(member: _Member) -> int:
    """The member's latest logged env-frame count (CSV logger; 0 if none yet)."""
    best = 0
    for f in member.run_dir.glob("logs/**/scalars/train/frames.csv"):
        try:
            last = f.read_text().strip().splitlines()[-1]
            best = max(best, int(float(last.split(",")[1])))
        except (OSError, IndexError, ValueError):
            continue
    return best


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _run_members(
    members: list[_Member],
    configs: list[dict[str, Any]],
    jobs: int,
    progress: bool,
    total_frames: int | None,
) -> tuple[int | None, int | None]:
    """Run the members, ``jobs`` at a time.

    Returns ``(signal number if interrupted, index of the first member that failed)``.
    """
    stop: dict[str, Any] = {"signal": None, "failed": None}

    def _interrupt_all() -> None:
        for m in members:
            if m.process is not None and m.returncode is None:
                m.process.send_signal(signal.SIGINT)  # each member checkpoints and exits

    def _forward(signum: int, _frame: Any) -> None:
        stop["signal"] = signum
        _interrupt_all()

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, _forward)
        except ValueError:  # not the main thread
            pass
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=total_frames * len(members) if total_frames else None,
            unit="frame",
            dynamic_ncols=True,
            mininterval=2.0,
            desc=f"population of {len(members)}, {jobs} at a time",
        )
    waiting = list(members)
    shown = -math.inf  # when the bar was last redrawn
    try:
        while True:
            running = [m for m in members if m.process is not None and m.returncode is None]
            while waiting and len(running) < jobs and stop["signal"] is None:
                m = waiting.pop(0)
                _start(m, configs[m.index])
                running.append(m)
            for m in running:
                rc = m.process.poll()  # type: ignore[union-attr]
                if rc is not None:
                    m.returncode = rc
                    if rc != 0 and stop["signal"] is None and stop["failed"] is None:
                        stop["failed"] = m.index  # no point in finishing the others: stop them
                        waiting.clear()
                        _interrupt_all()
            if bar is not None and time.perf_counter() - shown >= 5.0:
                shown = time.perf_counter()
                bar.n = sum(_frames_done(m) for m in members)
                bar.set_postfix_str(
                    f"finished {sum(m.returncode is not None for m in members)}/{len(members)}"
                )
                bar.refresh()
            if all(m.returncode is not None for m in members if m.process is not None) and (
                not waiting or stop["signal"] is not None
            ):
                return stop["signal"], stop["failed"]
            time.sleep(1.0)
    except BaseException:  # the parent is going down: no member may outlive it
        _interrupt_all()
        _reap(members, grace_s=30.0)
        raise
    finally:
        if bar is not None:
            bar.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _reap(members: list[_Member], grace_s: float) -> None:
    """Wait up to ``grace_s`` for interrupted members to checkpoint and exit, then kill them."""
    deadline = time.perf_counter() + grace_s
    for m in members:
        if m.process is None or m.returncode is not None:
            continue
        try:
            m.returncode = m.process.wait(timeout=max(0.0, deadline - time.perf_counter()))
        except subprocess.TimeoutExpired:
            m.process.kill()
            m.returncode = m.process.wait()


def _member_summary(run_dir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def rank_member(member_dir: str | Path, *, trials: int, seed: int) -> dict[str, Any]:
    """The ranking suite on one member's ``best.pt``; returns its ``ranking.json`` record.

    Runs ``evaluate.py``'s target protocols (``targets.TARGET_PROTOCOLS``, ``trials`` each,
    evaluation ``seed``; env and test geometry as ``evaluate.py`` has them by default) and
    writes ``metrics.json``, ``report.md`` and ``ranking.json`` (targets met, the nine rows,
    the checkpoint's SHA-256) into ``<member_dir>/ranking/``. A record for the
    same file, seed and trials is reused, so choosing again costs nothing.
    """
    from deepsea_rl.evaluation import run_evaluation
    from deepsea_rl.evaluation.targets import TARGET_PROTOCOLS, target_rows, targets_met
    from deepsea_rl.study.jobs import evaluation_config

    check_rank_settings("targets", trials, seed)
    member_dir = Path(member_dir)
    best = member_dir / "checkpoints" / "best.pt"
    if not best.is_file():
        raise PopulationError(f"member {str(member_dir)!r} has no checkpoints/best.pt to rank")
    out = member_dir / RANK_DIR
    digest = _sha256(best)
    try:
        cached = json.loads((out / "ranking.json").read_text())
        if (cached["checkpoint_sha256"], cached["seed"], cached["trials"]) == (
            digest,
            seed,
            trials,
        ):
            return cached
    except (OSError, ValueError, KeyError, TypeError):
        pass
    options = {
        "protocol": ",".join(TARGET_PROTOCOLS),
        "trials": trials,
        "seed": seed,
        "figures": False,
        "save_rollouts": False,
        "progress": False,
    }
    t0 = time.perf_counter()
    cfg = evaluation_config(best, options)
    cfg["run_dir"] = str(member_dir)
    metrics = run_evaluation(cfg, out)
    record = {
        "targets_met": targets_met(metrics),
        "rows": target_rows(metrics),
        "seed": seed,
        "trials": trials,
        "checkpoint": str(best),
        "checkpoint_sha256": digest,
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    (out / "ranking.json").write_text(json.dumps(record, indent=2))
    return record


def check_rank_settings(rule: Any, trials: Any, seed: Any) -> None:
    """``train.population_rank`` / ``_trials`` / ``_seed``; raises ValueError naming the value."""
    if rule not in RANK_RULES:
        raise ValueError(f"train.population_rank must be one of {list(RANK_RULES)}, got {rule!r}")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"train.population_rank_trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"train.population_rank_seed must be an integer >= 0, got {seed!r}")
    if seed == TEST_SEED:
        raise ValueError(
            f"train.population_rank_seed={seed} is evaluate.py's test set (seed {TEST_SEED}): "
            "ranking on it would choose the member by its test result; use another seed"
        )


def _saved_member_config(member_dir: Path) -> dict[str, Any]:
    """A member's ``member_config.json``, or ``{}`` when it is missing or unreadable."""
    try:
        cfg = json.loads((member_dir / MEMBER_CONFIG).read_text())
    except (OSError, ValueError):
        return {}
    return cfg if isinstance(cfg, dict) else {}


def _rank_settings(member_dirs: list[Path]) -> tuple[str, int, int]:
    """The ranking settings saved in member 0's config (the defaults for older runs)."""
    from deepsea_rl.train_config import TrainConfig

    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    train = _saved_member_config(member_dirs[0]).get("train")
    if not isinstance(train, dict):
        train = {}
    keys = ("population_rank", "population_rank_trials", "population_rank_seed")
    rule, trials, seed = (train.get(k, defaults[k]) for k in keys)
    return rule, trials, seed


def select_member(
    run_dir: str | Path,
    *,
    rule: str | None = None,
    trials: int | None = None,
    seed: int | None = None,
) -> dict[str, Any]:
    """Choose a member and copy its files up; returns the record (``population.json``).

    ``rule`` ``targets`` (the default): the most targets met by the member's ``best.pt`` on the
    ranking suite (:func:`rank_member`, ``trials`` per protocol at evaluation ``seed``), ties to
    the higher validation ``best_score``, then the lower index. ``validation``: the highest
    ``best_score``, ties to the lower index. Unset arguments come from the members' saved
    config (``train.population_rank*``). Reads ``<run_dir>/members/<i>/summary.json``; writes
    ``population.json`` and copies :data:`CHOSEN_FILES` into ``run_dir``. Raises
    :class:`PopulationError` when there are no members or none has a validation score.
    """
    run_dir = Path(run_dir)
    member_dirs = sorted(
        (p for p in (run_dir / MEMBERS_DIR).glob("*") if p.is_dir() and p.name.isdigit()),
        key=lambda p: int(p.name),
    )
    if not member_dirs:
        raise PopulationError(f"{str(run_dir)!r} has no {MEMBERS_DIR}/<i>/ run directories")
    saved = _rank_settings(member_dirs)
    rule = saved[0] if rule is None else rule
    trials = saved[1] if trials is None else trials
    seed = saved[2] if seed is None else seed
    check_rank_settings(rule, trials, seed)
    rows = []
    for d in member_dirs:
        s = _member_summary(d) or {}
        cfg = _saved_member_config(d)
        rows.append(
            {
                "index": int(d.name),
                "seed": cfg.get("seed"),
                "run_dir": str(d),
                "best_score": s.get("best_score"),
                "best_frames": s.get("best_frames"),
                "frames": s.get("frames"),
                "stop_reason": s.get("stop_reason"),
                "train_seconds": s.get("train_seconds"),
            }
        )
    scored = [r for r in rows if isinstance(r["best_score"], (int, float))]
    if not scored:
        raise PopulationError(
            f"no member of {str(run_dir)!r} has a validation score (summary.json best_score); "
            "did they run long enough to validate once (train.validate_every_frames)?"
        )
    if rule == "targets":
        for r in scored:
            ranking = rank_member(r["run_dir"], trials=trials, seed=seed)
            r["rank_targets_met"] = ranking["targets_met"]
            r["rank_rows"] = {row["label"]: row["value"] for row in ranking["rows"]}
            r["rank_wall_s"] = ranking["wall_s"]
        chosen = max(scored, key=lambda r: (r["rank_targets_met"], r["best_score"], -r["index"]))
        how = (
            f"most targets met (deepsea_rl.evaluation.targets) by each member's best.pt on the "
            f"ranking suite: evaluate.py's protocols at seed {seed}, {trials} trials; "
            "ties: higher best_score, then lower index"
        )
    else:
        chosen = max(scored, key=lambda r: (r["best_score"], -r["index"]))
        how = "highest best_score (validation score of each member's best.pt); ties: lower index"
    src = Path(chosen["run_dir"])
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    copied = []
    for name in CHOSEN_FILES:
        if (src / name).is_file():
            shutil.copyfile(src / name, run_dir / name)
            copied.append(name)
    record = {
        "chosen": chosen["index"],
        "chosen_seed": chosen["seed"],
        "chosen_run_dir": chosen["run_dir"],
        "rule": how,
        "rank": {"rule": rule, "trials": trials, "seed": seed},
        "copied": copied,
        "members": rows,
    }
    (run_dir / RECORD).write_text(json.dumps(record, indent=2))
    return record


def chosen_member_dir(run_dir: str | Path) -> Path | None:
    """The chosen member's run directory if ``run_dir`` is a population's, else ``None``."""
    try:
        record = json.loads((Path(run_dir) / RECORD).read_text())
        return Path(record["chosen_run_dir"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def train_population(cfg: Any, run_dir: str | Path | None = None) -> dict[str, Any]:
    """Train ``train.population`` members side by side and keep the best ranked one.

    Returns the chosen member's summary with ``run_dir``/``checkpoint``/``best_checkpoint``
    pointing at the copies in ``run_dir`` and a ``population`` block (:func:`select_member`'s
    record). Raises ``ValueError`` for bad settings and :class:`PopulationError` when a member
    fails (its log's tail in the message; the other members are stopped, their ``last.pt``
    kept).
    """
    from deepsea_rl.training import _plain_cfg, _run_dir, validate_config

    plain = _plain_cfg(cfg)
    _, train_cfg = validate_config(plain)  # bad values raise before anything starts
    size, _why = resolve_size(plain, single_run=True)
    jobs = _check(plain, size, train_cfg.population_jobs)
    out = _run_dir(run_dir)
    if plain.get("resume"):  # the members go on in the population's own directories
        out = Path(str(plain["resume"]))
    out.mkdir(parents=True, exist_ok=True)
    seeds = member_seeds(plain["seed"], size)
    members = [_Member(i, s, out / MEMBERS_DIR / str(i)) for i, s in enumerate(seeds)]
    configs = [member_config(plain, i) for i in range(size)]
    print(
        f"population of {size} (seeds {seeds}), {jobs} at a time, in {out / MEMBERS_DIR}",
        flush=True,
    )
    start = time.perf_counter()
    sig, failed = _run_members(
        members, configs, jobs, bool(plain["train"].get("progress")), plain["train"].get("frames")
    )
    if failed is not None:
        m = members[failed]
        raise PopulationError(
            f"population member {m.index} (seed {m.seed}) exited with code {m.returncode}; "
            f"its log {m.run_dir / 'train.log'} ends:\n{_tail(m.run_dir / 'train.log')}"
        )
    if sig is not None:
        return {
            "interrupted": True,
            "stop_reason": signal.Signals(sig).name,
            "signal": sig,
            "checkpoint": str(out / MEMBERS_DIR),
            "run_dir": str(out),
        }
    rank = (
        train_cfg.population_rank,
        train_cfg.population_rank_trials,
        train_cfg.population_rank_seed,
    )
    if rank[0] == "targets":
        print(
            f"population: ranking the members' best.pt on evaluate.py's protocols (seed "
            f"{rank[2]}, {rank[1]} trials; under a minute each at 500 trials)",
            flush=True,
        )
    record = select_member(out, rule=rank[0], trials=rank[1], seed=rank[2])
    summary = dict(_member_summary(Path(record["chosen_run_dir"])) or {})
    summary.update(
        run_dir=str(out),
        checkpoint=str(out / "checkpoints" / "final.pt"),
        best_checkpoint=str(out / "checkpoints" / "best.pt"),
        population=record,
        population_seconds=time.perf_counter() - start,
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    kept = f"population: kept member {record['chosen']} (seed {record['chosen_seed']})"
    print(f"{kept}; {_scores(record)}")
    short = [m for m in record.get("members", []) if m.get("stop_reason") == "max_minutes"]
    if short:
        which = ", ".join(f"{m['index']} ({m['frames']} frames)" for m in short)
        print(
            f"population: member {which} stopped at train.max_minutes before train.frames; "
            f"`python train.py resume={out} <same overrides>` finishes them and chooses again",
            file=sys.stderr,
        )
    return summary


def _scores(record: Mapping[str, Any]) -> str:
    """Each member's ranking figures, for the log line."""
    parts = []
    for r in record["members"]:
        met = r.get("rank_targets_met")
        ranked = f"{met} of 9 targets on the ranking suite, " if met is not None else ""
        parts.append(f"seed {r['seed']}: {ranked}validation score {r['best_score']}")
    return "; ".join(parts)


def _member_main(run_dir: str) -> int:
    """Child process: one member's training run from its ``member_config.json``."""
    from deepsea_rl.allocator import reuse_freed_memory
    from deepsea_rl.checkpoint import CheckpointError
    from deepsea_rl.training import train

    reuse_freed_memory()  # as train.py does
    cfg = json.loads((Path(run_dir) / MEMBER_CONFIG).read_text())
    try:
        summary = train(cfg, run_dir=run_dir)
    except (CheckpointError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 128 + int(summary["signal"]) if summary.get("interrupted") else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m deepsea_rl.population select <run dir> [--rule=R]`` (``member``: internal)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) == 2 and args[0] == "member":
        return _member_main(args[1])
    if len(args) in (2, 3) and args[0] == "select":
        rule = None
        if len(args) == 3:
            if not args[2].startswith("--rule="):
                print(f"error: unknown option {args[2]!r}; known: --rule=", file=sys.stderr)
                return 2
            rule = args[2].removeprefix("--rule=")
        try:
            record = select_member(args[1], rule=rule)
        except (PopulationError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        print(json.dumps(record, indent=2))
        return 0
    print(
        "usage: python -m deepsea_rl.population select <run dir> [--rule=targets|validation]",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
