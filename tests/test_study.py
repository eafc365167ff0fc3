"""Study tooling: per-job evaluation callback, job status, rliable aggregation, claims table.

The chain test trains two tiny real jobs through ``hydra/launcher=submitit_local`` with
``+study=evaluate`` and aggregates them; the statistical checks (a better group is detected,
a failed job is skipped) use fabricated job directories, which need no training.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rliable", reason="the study statistics need the `study` extra (rliable)")

from tiny import TINY_AGENT  # noqa: E402

from deepsea_rl.evaluation.compare import probability_of_improvement, stratified_bootstrap_ci  # noqa: E402
from deepsea_rl.study.aggregate import StudyError, aggregate  # noqa: E402
from deepsea_rl.study.claims import ClaimError, load_claims  # noqa: E402
from deepsea_rl.study.jobs import JobStatus, job_status  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
DIRS = [-135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0, 180.0]


# ------------------------------------------------------------------------------ fabricated jobs
def _fake_job(
    root: Path,
    num: int,
    nstep: int,
    seed: int,
    completion: float,
    deviation: float,
    env: str = "dte",
    *,
    summary: dict | None = None,
    metrics: bool = True,
) -> Path:
    """A job directory as train.py + the study callback leave it (no checkpoint needed)."""
    d = root / f"{num}_algo.nstep={nstep},env={env},seed={seed}"
    (d / ".hydra").mkdir(parents=True)
    config = {"seed": seed, "algo": {"nstep": nstep, "tau": 0.005}, "train": {}, "env": {}}
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    (d / "resolved_config.yaml").write_text(yaml.safe_dump(config))
    overrides = [f"algo.nstep={nstep}", f"env={env}", f"seed={seed}", "+study=evaluate"]
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    hydra = {"hydra": {"runtime": {"choices": {"env": env, "algo": "td3", "hydra/launcher": "x"}}}}
    (d / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump(hydra))
    if summary is None:
        summary = {"interrupted": False, "frames": 320, "train_seconds": 60.0}
    if summary:
        (d / "summary.json").write_text(json.dumps(summary))
    if metrics:
        rng = np.random.default_rng(100 * seed + nstep)
        per_dir = np.clip(completion + 0.02 * rng.standard_normal(8), 0, 1)
        per_dir_map = {f"{a:g}": float(v) for a, v in zip(DIRS, per_dir, strict=True)}
        m = {
            "meta": {"nstep": nstep, "train_seed": seed, "seed": 0, "trials": 4, "protocols": []},
            "straight": {"deviation": deviation, "average_speed": 0.8, "completion_rate": 1.0},
            "s_path": {"deviation": 2 * deviation, "average_speed": 0.8, "completion_rate": 0.5},
            "obstacles": {"completion_rate": completion, "collision_rate": 1 - completion},
            "multidir": {
                "directions_deg": DIRS,
                "completion_rate": {
                    "per_direction": per_dir_map,
                    "average": float(per_dir.mean()),
                },
            },
        }
        (d / "metrics.json").write_text(json.dumps(m))
    return d


CLAIMS = {
    "min_seeds": 3,
    "claims": [
        {
            "id": "n5_beats_n1",
            "claim": "n = 5 > n = 1 on obstacle completion",
            "type": "better",
            "metric": "obstacle_completion",
            "where": {"env": "dte"},
            "group": {"label": "n = 5", "where": {"algo.nstep": 5}, "paper": 0.9},
            "versus": [{"label": "n = 1", "where": {"algo.nstep": 1}, "paper": 0.3}],
        },
        {
            "id": "n1_beats_n5",
            "type": "better",
            "metric": "obstacle_completion",
            "group": {"where": {"algo.nstep": 1}},
            "versus": [{"where": {"algo.nstep": 5}}],
        },
        {
            "id": "n5_lower_deviation",
            "type": "better",
            "metric": "straight_deviation",
            "group": {"where": {"algo.nstep": 5}},
            "versus": [{"where": {"algo.nstep": 1}}],
        },
        {
            "id": "n5_best_multidir",
            "type": "best",
            "metric": "multidir_completion",
            "key": "algo.nstep",
            "best": 5,
            "paper": {1: 0.73, 3: 0.94, 5: 1.0},
        },
        {
            "id": "n3_equals_n5",
            "type": "better",
            "metric": "obstacle_completion",
            "group": {"where": {"algo.nstep": 3}},
            "versus": [{"where": {"algo.nstep": 5}}],
        },
        {
            "id": "n5_at_least_80",
            "type": "at_least",
            "metric": "obstacle_completion",
            "value": 0.8,
            "group": {"where": {"algo.nstep": 5}},
        },
        {
            "id": "roe_untested",
            "type": "better",
            "metric": "obstacle_completion",
            "group": {"where": {"env": "roe"}},
            "versus": [{"where": {"env": "dte"}}],
        },
    ],
}


@pytest.fixture
def fake_sweep(tmp_path):
    """n = 1 (completion ~0.3, deviation ~0.4), n = 3 and n = 5 (~0.92, ~0.13), 4 seeds each,
    plus three jobs that must not count: crashed, interrupted and not evaluated."""
    sweep = tmp_path / "multirun"
    num = 0
    for nstep, comp, dev in ((1, 0.3, 0.40), (3, 0.9, 0.14), (5, 0.9, 0.13)):
        for seed in range(1, 5):
            jitter = 0.01 * (5 - seed if nstep == 3 else seed)  # n = 3 and 5: same mean
            _fake_job(sweep, num, nstep, seed, comp + jitter, dev + jitter / 10)
            num += 1
    crashed = _fake_job(sweep, num, 1, 9, 0.0, 9.0, summary={}, metrics=False)
    (crashed / "status.json").write_text(json.dumps({"status": "running"}))
    stopped = {"interrupted": True, "stop_reason": "SIGTERM"}
    _fake_job(sweep, num + 1, 5, 9, 1.0, 0.0, summary=stopped)
    _fake_job(sweep, num + 2, 5, 8, 1.0, 0.0, metrics=False)
    return sweep


def test_better_group_is_detected_and_failed_jobs_are_skipped(fake_sweep, tmp_path, capsys):
    """Verdicts follow the CIs; crashed / interrupted / unevaluated jobs are skipped, named."""
    study = aggregate([fake_sweep], out=tmp_path / "out", claims=_claims_file(tmp_path), reps=300)
    err = capsys.readouterr().err
    assert err.count("warning: skipping") == 3
    assert "(running)" in err and "(interrupted)" in err and "(not_evaluated)" in err
    assert study["n_jobs"] == 15 and study["n_counted"] == 12
    assert study["group_by"] == ["algo.nstep"]  # env and seed do not define groups here
    assert {s["status"] for s in study["skipped"]} == {"running", "interrupted", "not_evaluated"}
    assert list(study["groups"]) == ["algo.nstep=1", "algo.nstep=3", "algo.nstep=5"]
    assert all(g["n_runs"] == 4 for g in study["groups"].values())

    v = {c["id"]: c for c in study["claims"]}
    assert v["n5_beats_n1"]["verdict"] == "holds"
    pair = v["n5_beats_n1"]["comparisons"][0]
    assert pair["diff"] == pytest.approx(0.6) and pair["diff_ci95"][0] > 0.5
    assert pair["poi"] == 1.0 and pair["poi_ci95"][0] == 1.0
    assert v["n1_beats_n5"]["verdict"] == "does not hold"
    assert v["n5_lower_deviation"]["verdict"] == "holds"  # lower deviation is better
    assert v["n5_best_multidir"]["verdict"] == "inconclusive"  # n = 3 is as good as n = 5
    assert {p["b"]: p["verdict"] for p in v["n5_best_multidir"]["comparisons"]} == {
        "algo.nstep=1": "holds",
        "algo.nstep=3": "inconclusive",
    }
    assert v["n3_equals_n5"]["verdict"] == "inconclusive"
    assert v["n5_at_least_80"]["verdict"] == "holds"
    assert v["roe_untested"]["verdict"] == "inconclusive" and v["roe_untested"]["n_seeds"] == 0
    g5 = v["n5_beats_n1"]["groups"][0]
    assert g5["n_runs"] == 4 and g5["value"] == pytest.approx(0.925)
    assert g5["ci95"][0] <= g5["value"] <= g5["ci95"][1]
    assert set(g5["runs"]) == {p.name for p in fake_sweep.glob("*algo.nstep=5*seed=[1-4]")}

    md = (tmp_path / "out" / "study.md").read_text()
    table = md.split("## Claims")[1].split("\n\n")[1].splitlines()
    assert table[0] == "| claim | paper | ours [95 % CI] | seeds | verdict |"
    assert len(table) == 2 + len(CLAIMS["claims"])
    row = next(r for r in table if r.startswith("| n = 5 > n = 1"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "n = 5: 90.0 %; n = 1: 30.0 %"
    assert cells[2].startswith("n = 5: 92.5 % [") and cells[3] == "4 / 4" and "holds" in cells[4]
    assert "## Skipped runs (not counted)" in md and "**interrupted**" in md
    saved = json.loads((tmp_path / "out" / "study.json").read_text())
    assert [c["verdict"] for c in saved["claims"]] == [c["verdict"] for c in study["claims"]]
    m = saved["groups"]["algo.nstep=5"]["metrics"]["multidir_completion"]
    assert len(m["tasks"]) == 8 and m["iqm_ci95"][0] <= m["iqm"] <= m["iqm_ci95"][1]
    prof = saved["profiles"]["by_group"]["algo.nstep=1"]
    assert prof["profile"][0] == 1.0 and prof["profile"][-1] == 0.0
    # no training curves in fabricated jobs: that figure is left out
    assert saved["figures"] == ["figures/metric_vs_n.png", "figures/performance_profiles.png"]
    assert all((tmp_path / "out" / f).is_file() for f in saved["figures"])


def _claims_file(tmp_path: Path) -> Path:
    path = tmp_path / "claims.yaml"
    path.write_text(yaml.safe_dump(CLAIMS, sort_keys=False))
    return path


def test_job_status_classifies_job_dirs(fake_sweep):
    statuses = {d.name.split("_")[0]: job_status(d)[0] for d in fake_sweep.iterdir()}
    assert statuses["12"] == JobStatus.RUNNING
    assert statuses["13"] == JobStatus.INTERRUPTED
    assert statuses["14"] == JobStatus.NOT_EVALUATED
    assert statuses["0"] == JobStatus.OK
    assert job_status(fake_sweep / "nothing")[0] == JobStatus.FAILED


def test_aggregate_errors_name_the_problem(tmp_path):
    with pytest.raises(StudyError, match="no train.py job directories"):
        aggregate([tmp_path])
    _fake_job(tmp_path, 0, 1, 1, 0.5, 0.1, metrics=False)
    with pytest.raises(StudyError, match="none of the 1 jobs"):
        aggregate([tmp_path])
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"claims": [{"id": "x", "type": "better", "metric": "m"}]}))
    with pytest.raises(ClaimError, match="claim 'x'.*higher_is_better"):
        load_claims(bad)
    assert len(load_claims()["claims"]) >= 5  # the shipped paper claims parse


def test_rliable_statistics():
    """compare's statistics are rliable's: POI of separated groups is 1, direction flips it."""
    a, b = np.array([[0.9], [0.95], [1.0]]), np.array([[0.1], [0.2], [0.15]])
    assert probability_of_improvement(a, b, reps=100)[0] == 1.0
    assert probability_of_improvement(a, b, higher_is_better=False, reps=100)[0] == 0.0
    from rliable import metrics

    from deepsea_rl.evaluation.compare import _poi, iqm

    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 4, (5, 3)).astype(float), rng.integers(0, 4, (4, 3)).astype(float)
    assert _poi(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))  # with ties
    z = rng.random((7, 3))
    assert iqm(z) == pytest.approx(metrics.aggregate_iqm(z))
    p1 = stratified_bootstrap_ci(np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]), reps=200, seed=3)
    p2 = stratified_bootstrap_ci(np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]), reps=200, seed=3)
    assert p1 == p2  # seeded: reproducible despite rliable's global NumPy RNG


def test_callback_marks_failed_and_interrupted_jobs(tmp_path):
    """on_job_end writes status.json for a failed or interrupted job and evaluates nothing."""
    from hydra.core.utils import JobReturn
    from hydra.core.utils import JobStatus as HydraStatus
    from omegaconf import OmegaConf

    from deepsea_rl.study.callbacks import StudyCallback

    cb = StudyCallback()
    cfg = OmegaConf.create({"hydra": {"runtime": {"output_dir": str(tmp_path)}}})
    cb.on_job_start(cfg)
    assert json.loads((tmp_path / "status.json").read_text())["status"] == "running"
    ret = JobReturn(status=HydraStatus.FAILED, _return_value=RuntimeError("boom"))
    cb.on_job_end(cfg, ret)
    st = json.loads((tmp_path / "status.json").read_text())
    assert st["status"] == "failed" and "boom" in st["reason"]
    (tmp_path / "summary.json").write_text(json.dumps({"interrupted": True}))
    ret = JobReturn(status=HydraStatus.COMPLETED, _return_value={"interrupted": True})
    cb.on_job_end(cfg, ret)
    assert json.loads((tmp_path / "status.json").read_text())["status"] == "interrupted"
    assert job_status(tmp_path)[0] == JobStatus.INTERRUPTED


def test_study_config_group_enables_the_callback():
    """`+study=evaluate` adds the callback and defaults to the full 500-trial test set."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=["+study=evaluate"], return_hydra_config=True)
    assert cfg.hydra.callbacks.study._target_ == "deepsea_rl.study.callbacks.StudyCallback"
    assert cfg.study.evaluate.trials == 500 and cfg.study.evaluate.protocol == "all"
    from deepsea_rl.study.jobs import evaluation_config

    ev = evaluation_config("x.pt", {"trials": 4, "env": {"max_steps": 30}})
    assert ev["trials"] == 4 and ev["env"]["max_steps"] == 30 and ev["env"]["noise"]["mu"] == 0.5
    assert ev["policy"] == {"name": "checkpoint", "path": "x.pt", "allow_unsafe": False}


# ------------------------------------------------------------------------------ real tiny runs
TINY = [
    *TINY_AGENT,
    "train.frames=320",
    "train.log_every_frames=64",
    "train.progress=false",
    "train.validate_every_frames=null",
    "train.export=false",
]
# the per-job evaluation: 2 trials per protocol with short step budgets
TINY_EVAL = [
    "+study=evaluate",
    "study.evaluate.trials=2",
    "study.evaluate.figures=false",
    "study.evaluate.env={max_steps:30}",
    "study.evaluate.test={steps_per_100m:30}",
    "study.aggregate.reps=100",
    "study.aggregate.figures=false",
]


@pytest.mark.slow
def test_submitit_sweep_to_claims_table(tmp_path):
    """The whole chain on real tiny runs: a 2-job sweep through hydra/launcher=submitit_local
    with +study=evaluate (train, evaluate each job as it ends, aggregate at the end), then
    `python -m deepsea_rl.study aggregate --out` writes the compact copy."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    sweep = tmp_path / "sweep"
    cmd = [sys.executable, str(ROOT / "train.py"), "-m", "hydra/launcher=submitit_local"]
    cmd += ["hydra.launcher.timeout_min=10", "hydra.launcher.cpus_per_task=1", *TINY, *TINY_EVAL]
    cmd += ["algo.nstep=1,5", f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=${hydra.job.num}"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HYDRA_FULL_ERROR": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (sweep / ".submitit").is_dir()  # the jobs ran through submitit
    for num, n in ((0, 1), (1, 5)):
        job = sweep / str(num)
        status = json.loads((job / "status.json").read_text())
        assert status["status"] == "evaluated", status
        metrics = json.loads((job / "metrics.json").read_text())
        assert metrics["meta"]["trials"] == 2 and metrics["meta"]["nstep"] == n
        assert metrics["meta"]["study"]["checkpoint"].endswith("checkpoints/final.pt")
        assert (job / "eval" / "report.md").is_file() and not (job / "eval" / "rollouts").exists()
    md = (sweep / "study" / "study.md").read_text()  # written by on_multirun_end
    n_claims = len(load_claims()["claims"])
    assert md.count("inconclusive |") >= n_claims  # one seed per group: nothing is decided
    assert "grouped by algo.nstep" in md

    from deepsea_rl.study.__main__ import main

    out = tmp_path / "results" / "tiny"
    assert main(["aggregate", str(sweep), "--out", str(out), "--reps", "50", "--quiet"]) == 0
    study = json.loads((out / "study.json").read_text())
    assert study["name"] == "tiny" and study["n_counted"] == 2
    assert list(study["groups"]) == ["algo.nstep=1", "algo.nstep=5"]
    assert [c["id"] for c in study["claims"]] == [c["id"] for c in load_claims()["claims"]]
    for c in study["claims"]:
        assert {"claim", "verdict", "groups", "n_seeds", "reason"} <= set(c)
        assert c["verdict"] in ("holds", "does not hold", "inconclusive")
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == [
        "claims.yaml",
        "figures/metric_vs_n.png",
        "figures/performance_profiles.png",
        "figures/training_curves.png",
        "study.json",
        "study.md",
    ]
    assert sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) < 2_000_000


def test_cli_evaluate_grades_the_same_checkpoint_as_the_sweep_callback():
    """`python -m deepsea_rl.study evaluate` defaults to the checkpoint `+study=evaluate` grades."""
    from deepsea_rl.study.__main__ import build_parser

    callback = yaml.safe_load((CONF / "study" / "evaluate.yaml").read_text())
    args = build_parser().parse_args(["evaluate", "some/sweep"])
    assert args.checkpoint == callback["study"]["evaluate"]["checkpoint"] == "best"
