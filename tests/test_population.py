"""train.population: independent members side by side, the best ranked one kept."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from deepsea_rl.checkpoint import load_checkpoint
from deepsea_rl.population import (
    PopulationError,
    chosen_member_dir,
    main,
    member_config,
    member_seeds,
    rank_member,
    select_member,
    train_population,
)
from deepsea_rl.training import train

ROOT = Path(__file__).resolve().parents[1]
VAL = "{roe: 2, ope: 2, straight: 1, s_path: 1, seed: 3}"


def _cfg(*overrides: str):
    from test_training import TINY

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(
            "config",
            overrides=[
                *TINY,
                "train.validate_every_frames=160",
                f"train.validation={VAL}",
                "train.export=false",
                "train.checkpoint_every_minutes=null",
                *overrides,
            ],
        )


@pytest.fixture(scope="module")
def population(tmp_path_factory):
    """A population of 2 tiny runs (seed 5: members 5 and 1005) and its summary."""
    run = tmp_path_factory.mktemp("population")
    summary = train_population(_cfg("seed=5", "train.population=2"), run_dir=run)
    return run, summary


def _weights(path: Path) -> dict:
    return load_checkpoint(path)["actor"]


def test_member_seeds_and_configs() -> None:
    """Member i trains with seed + 1000 i, population 1 and no bar; the rest is unchanged."""
    assert member_seeds(7, 3) == [7, 1007, 2007]
    plain = {"seed": 7, "train": {"population": 3, "progress": True, "frames": 10}, "algo": {}}
    cfg = member_config(plain, 2)
    assert cfg["seed"] == 2007 and cfg["train"]["population"] == 1
    assert cfg["train"]["progress"] is False and cfg["train"]["frames"] == 10
    assert plain["seed"] == 7 and plain["train"]["population"] == 3  # not modified


def test_population_keeps_the_member_with_the_best_score(population) -> None:
    """The copied best.pt/final.pt are the highest-scoring member's; population.json says so."""
    run, summary = population
    record = json.loads((run / "population.json").read_text())
    members = record["members"]
    assert [m["seed"] for m in members] == [5, 1005]
    scores = [m["best_score"] for m in members]
    chosen = max(range(2), key=lambda i: (scores[i], -i))
    assert record["chosen"] == chosen and summary["population"]["chosen"] == chosen
    src = run / "members" / str(chosen)
    for name in ("best.pt", "final.pt"):
        assert (run / "checkpoints" / name).read_bytes() == (
            src / "checkpoints" / name
        ).read_bytes()
    assert summary["best_score"] == scores[chosen]
    assert summary["best_checkpoint"] == str(run / "checkpoints" / "best.pt")
    assert chosen_member_dir(run) == src
    assert json.loads((run / "summary.json").read_text())["population"]["chosen"] == chosen


def test_member_is_the_plain_run_of_its_seed(population, tmp_path) -> None:
    """Member 1 of seed 5 gives the same weights and score as train(seed=1005) in-process."""
    run, _ = population
    direct = train(_cfg("seed=1005"), run_dir=tmp_path)
    member = json.loads((run / "members" / "1" / "summary.json").read_text())
    assert member["best_score"] == direct["best_score"]
    assert member["frames"] == direct["frames"] and member["updates"] == direct["updates"]
    a = _weights(run / "members" / "1" / "checkpoints" / "final.pt")
    b = _weights(tmp_path / "checkpoints" / "final.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _members(root: Path, scores: list, ranked: list | None = None, seed: int = 1) -> None:
    """Fake members: summary.json with ``scores``, a best.pt, and (``ranked``) a cached ranking
    record with that many targets met for the ranking suite at ``seed``, 500 trials."""
    for i, score in enumerate(scores):
        d = root / "members" / str(i)
        (d / "checkpoints").mkdir(parents=True, exist_ok=True)
        (d / "checkpoints" / "best.pt").write_bytes(bytes([i]))
        (d / "summary.json").write_text(json.dumps({"best_score": score}))
        if ranked is not None:
            (d / "ranking").mkdir(exist_ok=True)
            digest = hashlib.sha256(bytes([i])).hexdigest()
            record = {"targets_met": ranked[i], "rows": [], "seed": seed, "trials": 500,
                      "checkpoint_sha256": digest, "wall_s": 0.0}  # fmt: skip
            (d / "ranking" / "ranking.json").write_text(json.dumps(record))


def test_select_breaks_ties_by_lower_index_and_needs_a_score(tmp_path) -> None:
    """Validation rule: equal scores keep member 0; unscored members are skipped; none raises."""
    _members(tmp_path, [0.5, 0.5, None])
    assert select_member(tmp_path, rule="validation")["chosen"] == 0
    assert (tmp_path / "checkpoints" / "best.pt").read_bytes() == bytes([0])
    for i in (0, 1):
        (tmp_path / "members" / str(i) / "summary.json").write_text("{}")
    with pytest.raises(PopulationError, match="validation score"):
        select_member(tmp_path, rule="validation")
    with pytest.raises(PopulationError, match="no members"):
        select_member(tmp_path / "empty")


def test_targets_rule_keeps_the_most_targets_then_the_score(tmp_path) -> None:
    """Targets rule: most targets met on the suite wins over a higher score; ties go to the
    score, then to the lower index; the record names the rule and each member's count."""
    _members(tmp_path / "a", [0.9, 0.5, 0.7], ranked=[6, 8, 8])
    record = select_member(tmp_path / "a", rule="targets", trials=500, seed=1)
    assert record["chosen"] == 2 and record["rank"] == {"rule": "targets", "trials": 500, "seed": 1}
    assert [m["rank_targets_met"] for m in record["members"]] == [6, 8, 8]
    assert (tmp_path / "a" / "checkpoints" / "best.pt").read_bytes() == bytes([2])
    assert select_member(tmp_path / "a", rule="validation", seed=1)["chosen"] == 0
    _members(tmp_path / "b", [0.5, 0.5], ranked=[7, 7])
    assert select_member(tmp_path / "b", rule="targets", trials=500, seed=1)["chosen"] == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rule": "best"}, r"population_rank must be one of .*, got 'best'"),
        ({"trials": 0}, r"population_rank_trials must be an integer >= 1, got 0"),
        ({"seed": 0}, r"population_rank_seed=0 is evaluate.py's test set"),
        ({"seed": -2}, r"population_rank_seed must be an integer >= 0, got -2"),
    ],
)
def test_bad_ranking_settings_name_the_value(kwargs, match, tmp_path) -> None:
    """A bad rule, trial count or seed (0: the test set) is refused before anything is ranked."""
    _members(tmp_path, [0.5, 0.6])
    with pytest.raises(ValueError, match=match):
        select_member(tmp_path, **kwargs)
    assert not (tmp_path / "population.json").exists()


def test_rank_member_runs_the_target_protocols_once_per_checkpoint(population) -> None:
    """The ranking suite is evaluate.py's five target protocols at the given seed; its record
    counts the targets of its metrics.json and is reused while best.pt is unchanged."""
    from deepsea_rl.evaluation.targets import TARGET_PROTOCOLS, targets_met

    run, _ = population
    member = run / "members" / "0"
    record = rank_member(member, trials=1, seed=1)
    metrics = json.loads((member / "ranking" / "metrics.json").read_text())
    assert set(TARGET_PROTOCOLS) <= set(metrics) and "repeat" not in metrics
    assert metrics["meta"]["seed"] == 1 and metrics["meta"]["trials"] == 1
    assert record["targets_met"] == targets_met(metrics) and len(record["rows"]) == 9
    assert sum(r["met"] for r in record["rows"]) == record["targets_met"]
    again = rank_member(member, trials=1, seed=1)
    assert again == record  # cached: same SHA-256, seed and trials


def test_select_from_the_shell(population, capsys) -> None:
    """python -m deepsea_rl.population select <run> prints the record; a bad dir exits 2."""
    run, _ = population
    assert main(["select", str(run)]) == 0
    assert json.loads(capsys.readouterr().out)["chosen"] in (0, 1)
    assert main(["select", str(run / "nope")]) == 2
    assert "no members" in capsys.readouterr().err
    assert main(["frobnicate"]) == 2


def test_resume_continues_every_member_and_chooses_again(tmp_path, monkeypatch) -> None:
    """resume=<population dir> continues each member in members/<i>/ and redoes the choice,
    ranking by the configured suite (rank_member faked: member 1 meets more targets)."""
    import deepsea_rl.population as population_module

    calls = []

    def fake_rank(member_dir, *, trials, seed):
        calls.append((Path(member_dir).name, trials, seed))
        return {"targets_met": int(Path(member_dir).name), "rows": [], "wall_s": 0.0}

    monkeypatch.setattr(population_module, "rank_member", fake_rank)
    run = tmp_path / "run"
    short = ("seed=5", "train.population=2", "algo.lr_schedule=constant",
             "train.population_rank=targets", "train.population_rank_trials=7",
             "train.population_rank_seed=11")  # fmt: skip
    train_population(_cfg(*short, "train.frames=160"), run_dir=run)
    assert calls == [("0", 7, 11), ("1", 7, 11)]
    summary = train_population(
        _cfg(*short, f"resume={run}", "train.frames=320"), run_dir=tmp_path / "elsewhere"
    )
    for i in (0, 1):
        member = json.loads((run / "members" / str(i) / "summary.json").read_text())
        assert member["frames"] == 320 and member["resumed_from"]
    record = json.loads((run / "population.json").read_text())
    assert [m["frames"] for m in record["members"]] == [320, 320]
    assert record["chosen"] == 1 and record["rank"] == {"rule": "targets", "trials": 7, "seed": 11}
    assert len(calls) == 4
    assert summary["run_dir"] == str(run) and not (tmp_path / "elsewhere" / "members").exists()


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["train.population=0"], r"train\.population.*0"),
        (["train.population=two"], r"train\.population.*'two'"),
        (["train.population=true"], r"train\.population.*True"),
        (["train.population=2", "train.population_jobs=0"], r"population_jobs.*0"),
        (["train.population=2", "train.validate_every_frames=null"], r"validate_every_frames"),
        (["train.population=2", "resume=/some/run"], r"resume='/some/run' has no members/0"),
        (["train.population_rank=best"], r"population_rank must be one of .*got 'best'"),
        (["train.population_rank_seed=0"], r"population_rank_seed=0 is evaluate.py's test set"),
    ],
)
def test_bad_population_settings_name_the_value(overrides, match, tmp_path) -> None:
    """Bad sizes, job counts, validation off and a non-population resume are named, nothing
    started."""
    with pytest.raises(ValueError, match=match):
        train(_cfg(*overrides), run_dir=tmp_path)  # train() hands populations on
    assert not (tmp_path / "members").exists()


def test_a_failing_member_is_named_with_its_log(tmp_path, monkeypatch) -> None:
    """A failing member is named with its log's tail; the other one is stopped, not waited for."""
    import deepsea_rl.population as pop

    good = pop.member_config

    def bad_second(plain, index):
        cfg = good(plain, index)
        if index == 1:
            cfg["algo"]["batch_size"] = -3  # refused by the member's own config check
        return cfg

    monkeypatch.setattr(pop, "member_config", bad_second)
    with pytest.raises(PopulationError, match=r"member 1 \(seed 1024\).*code 2(.|\n)*batch_size"):
        train_population(_cfg("train.population=2"), run_dir=tmp_path)
    assert not (tmp_path / "population.json").exists()
    other = tmp_path / "members" / "0" / "summary.json"  # absent if stopped before its loop
    assert not other.exists() or json.loads(other.read_text())["frames"] < 320  # stopped early


def test_evaluate_takes_the_copied_best_and_the_chosen_members_curves(population) -> None:
    """evaluate's run-dir guess for <run>/checkpoints/best.pt is the chosen member's dir."""
    from deepsea_rl.evaluation.run import _guess_run_dir

    run, summary = population
    chosen = summary["population"]["chosen"]
    assert _guess_run_dir(str(run / "checkpoints" / "best.pt")) == run / "members" / str(chosen)


def test_members_do_not_outlive_a_failing_parent(tmp_path, monkeypatch) -> None:
    """An exception in the parent (here from its polling sleep) stops and reaps every member."""
    import deepsea_rl.population as pop

    started = []
    real_start = pop._start

    def start(member, cfg):
        real_start(member, cfg)
        started.append(member.process)

    real_sleep, calls = pop.time.sleep, []

    def boom(seconds):  # the parent's first poll fails; later sleeps (Popen.wait's) are real
        calls.append(seconds)
        if len(calls) == 1:
            raise RuntimeError("boom")
        real_sleep(seconds)

    monkeypatch.setattr(pop, "_start", start)
    monkeypatch.setattr(pop.time, "sleep", boom)
    with pytest.raises(RuntimeError, match="boom"):
        train_population(_cfg("train.population=2"), run_dir=tmp_path)
    assert len(started) == 2 and all(p.poll() is not None for p in started)


def test_ctrl_c_stops_every_member_at_a_checkpoint(tmp_path) -> None:
    """SIGINT to the whole foreground group (a terminal's Ctrl-C) stops each member once, at
    its last.pt (not given up by a second signal); the parent exits 130."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from test_training import TINY
    from tiny import subprocess_env

    run = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), *TINY, "train.population=2",
           "train.frames=100000000", "algo.lr_schedule=constant", "train.validate_every_frames=160",
           f"train.validation={VAL}", "train.export=false", f"hydra.run.dir={run}"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, env=subprocess_env(), start_new_session=True, stdout=subprocess.PIPE, text=True
    )
    scalars = [run / "members" / str(i) / "logs" for i in (0, 1)]
    deadline = time.monotonic() + 240
    while not all(p.is_dir() for p in scalars) and time.monotonic() < deadline:
        time.sleep(0.5)
    time.sleep(3.0)  # both members inside their training loops
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 130, out
    assert "interrupted by SIGINT" in out
    for i in (0, 1):
        member = json.loads((run / "members" / str(i) / "summary.json").read_text())
        assert member["interrupted"] and member["stop_reason"] == "SIGINT"
        assert (run / "members" / str(i) / "checkpoints" / "last.pt").is_file()


def _plain(**train: object) -> dict:
    """A config as resolve_size reads it: validation on, one thread, CPU."""
    return {
        "seed": 0,
        "algo": {"num_threads": 1, "device": "cpu"},
        "train": {"population": "auto", "validate_every_frames": 100, **train},
    }


def test_auto_is_two_learners_for_a_single_run_on_two_cores(monkeypatch) -> None:
    """auto: 2 for a single train.py run on >= 2 cores; 1 on one core; integers pass as given."""
    from deepsea_rl.population import resolve_size

    monkeypatch.setattr("os.cpu_count", lambda: 2)
    assert resolve_size(_plain(), single_run=True)[0] == 2
    assert resolve_size(_plain(population=3), single_run=False) == (3, "train.population=3")
    monkeypatch.setattr("os.cpu_count", lambda: 1)
    size, why = resolve_size(_plain(), single_run=True)
    assert size == 1 and "1 CPU cores" in why


def test_null_jobs_runs_every_member_at_once(monkeypatch) -> None:
    """population_jobs null: all members at once (3 on 2 cores); an integer caps them."""
    from deepsea_rl.population import _check

    monkeypatch.setattr("os.cpu_count", lambda: 2)
    assert _check(_plain(), 3, None) == 3
    assert _check(_plain(), 3, 2) == 2 and _check(_plain(), 2, 5) == 2


@pytest.mark.parametrize(
    ("change", "single_run", "reason"),
    [
        ({}, False, "a sweep job"),
        ({"validate_every_frames": 0}, True, "validation off"),
        ({"device": "cuda"}, True, "algo.device=cuda"),
        ({"num_threads": 2}, True, "algo.num_threads=2"),
        ({"num_threads": 0}, True, "algo.num_threads=all"),
    ],
)
def test_auto_is_one_learner_where_two_would_not_pay(change, single_run, reason, monkeypatch):
    """auto: 1 in a sweep job or from Python, validation off, on a GPU, or short of cores."""
    from deepsea_rl.population import resolve_size

    monkeypatch.setattr("os.cpu_count", lambda: 2)
    plain = _plain()
    for key, value in change.items():
        plain["algo" if key in ("device", "num_threads") else "train"][key] = value
    size, why = resolve_size(plain, single_run=single_run)
    assert size == 1 and reason in why


def test_auto_resumes_a_population_with_its_members(tmp_path) -> None:
    """auto with resume=: a population directory's member count, a plain run's 1."""
    from deepsea_rl.population import resolve_size, resume_members

    for i in (0, 1, 2, 4):  # 3 is missing: members 0..2 count
        (tmp_path / "members" / str(i)).mkdir(parents=True)
    assert resume_members(tmp_path) == 3 and resume_members(None) == 0
    assert resolve_size({**_plain(), "resume": str(tmp_path)}, single_run=False)[0] == 3
    plain_run = {**_plain(), "resume": str(tmp_path / "members" / "0")}
    assert resolve_size(plain_run, single_run=True)[0] == 1


def test_train_from_python_with_auto_is_one_run(tmp_path) -> None:
    """train() called from Python (not train.py) with the default auto trains one run."""
    summary = train(_cfg("train.population=auto", "train.frames=160"), run_dir=tmp_path)
    assert summary["frames"] == 160 and "population" not in summary
    assert not (tmp_path / "members").exists()
    cfg = load_checkpoint(tmp_path / "checkpoints" / "final.pt")["config"]
    assert cfg["train"]["population"] == 1  # the saved config holds the number


def test_train_py_default_trains_two_learners_and_a_sweep_job_one(tmp_path) -> None:
    """`python train.py` (auto) trains 2 members on a >= 2-core machine; `-m` one per job."""
    import os
    import subprocess
    import sys

    from test_training import TINY
    from tiny import subprocess_env

    tiny = [o for o in TINY if not o.startswith("train.population=")]
    common = [*tiny, "train.frames=160", "train.validate_every_frames=160",
              f"train.validation={VAL}", "train.export=false"]  # fmt: skip
    run = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *common, f"hydra.run.dir={run}"],
        env=subprocess_env(), capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    two = (os.cpu_count() or 1) >= 2
    assert (run / "population.json").is_file() == two
    assert ("train.population=auto: 2 learners" in proc.stdout) == two
    sweep = tmp_path / "sweep"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "-m", "seed=3", *common,
         f"hydra.sweep.dir={sweep}"],
        env=subprocess_env(), capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    (job,) = [p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert (job / "checkpoints" / "final.pt").is_file() and not (job / "members").exists()
    assert "a sweep job" in proc.stdout


def test_scalar_logs_of_a_population_are_its_kept_members(tmp_path) -> None:
    """read_scalar_logs(<population dir>) reads the kept member's curves, not both mixed."""
    from deepsea_rl.evaluation.plotting import read_scalar_logs
    from deepsea_rl.logging_utils import read_scalars

    for i, loss in ((0, 1.5), (1, 9.0)):  # member 1 sorts last: it would win a mixed read
        scalars = tmp_path / "members" / str(i) / "logs" / "td3" / "scalars" / "train"
        scalars.mkdir(parents=True)
        (scalars / "loss.csv").write_text(f"10,{loss}\n20,{loss}\n")
    chosen = str(tmp_path / "members" / "0")
    (tmp_path / "population.json").write_text(json.dumps({"chosen_run_dir": chosen}))
    assert read_scalar_logs(tmp_path)["train/loss"][1].tolist() == [1.5, 1.5]
    assert read_scalar_logs(tmp_path / "members" / "1")["train/loss"][1].tolist() == [9.0, 9.0]
    assert read_scalars(tmp_path)["train/loss"] == ([10, 20], [1.5, 1.5])  # the same for the CSVs
