"""Evaluation protocols, policies, reports and run comparison (deepsea_rl.evaluation & co.)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from deepsea_rl.agent import make_actor
from deepsea_rl.checkpoint import CheckpointError, actor_payload
from deepsea_rl.config import EnvConfig
from deepsea_rl.dynamics import simulate
from deepsea_rl.evaluation import (
    DIRECTIONS_DEG,
    PROTOCOLS,
    EvalSettings,
    EvaluationError,
    parse_protocols,
    protocol_layouts,
    run_evaluation,
    run_protocol,
)
from deepsea_rl.evaluation.compare import (
    compare_runs,
    difference_ci,
    iqm,
    render_comparison,
    stratified_bootstrap_ci,
)
from deepsea_rl.evaluation.plotting import (
    plot_multidir_completion,
    plot_multidir_fan,
    read_scalar_logs,
)
from deepsea_rl.evaluation.report import render_report
from deepsea_rl.evaluation.summary import spacing_summary
from deepsea_rl.policies import ConstantPolicy, PolicyError, load_policy, register_policy

ROOT = Path(__file__).resolve().parent.parent
NO_JITTER = {"position_jitter": 0.0, "heading_jitter_deg": 0.0}


@pytest.fixture(autouse=True)
def _one_thread():
    """The env's many small ops run fastest on one thread (shared 2-core CPU)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), *args, f"hydra.run.dir={cwd / 'out'}"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


# ------------------------------------------------------------------------------ protocols
def test_straight_policy_follows_straight_path():
    """Full command on a jitter-free straight path: completes, on the line, at the model speed."""
    settings = EvalSettings(trials=4, **NO_JITTER)
    res = run_protocol("straight", ConstantPolicy(1.0), settings)
    s = res.summary
    assert s["n_trials"] == 4
    assert s["completion_rate"] == 1.0
    assert s["collision_rate"] == 0.0
    assert s["deviation"] < 0.01
    assert s["max_deviation"] < 0.05
    steps = int(res.trials["steps"].max())
    wmax = EnvConfig().robot.wheel_speed_max
    sim = simulate(torch.full((1, 4), wmax), steps * 0.5)
    assert s["average_speed"] == pytest.approx(float(sim["speed"].mean()), rel=0.03)
    assert s["average_speed"] == pytest.approx(0.84, rel=0.03)
    assert s["time_to_goal_s"] == pytest.approx(0.5 * steps, abs=1.0)
    assert s["slip_penalty_share"] == 0.0
    assert s["control_smoothness"] == 0.0


def test_s_tight_runs_and_reports_like_s_path(tmp_path):
    """s_tight runs through run_protocol after s_path and reports the same path metrics.

    Full command from a jitter-free start on the path tangent: the robot drives a straight line,
    so it reaches no waypoint bend and times out; the tight S bends away from that line sooner
    (min radius 6.3 m against 25 m), so its deviation is larger. The step budget is
    ceil(30 * L / 100) with L the waypoint polyline length (108.96 m / 128.63 m).
    """
    from deepsea_rl.evaluation import metrics
    from deepsea_rl.scenarios import path_waypoints

    assert PROTOCOLS.index("s_tight") == PROTOCOLS.index("s_path") + 1
    assert parse_protocols("s_path,s_tight") == ["s_path", "s_tight"]
    settings = EvalSettings(trials=2, steps_per_100m=30, **NO_JITTER)
    res = {n: run_protocol(n, ConstantPolicy(1.0), settings) for n in ("s_path", "s_tight")}
    path_keys = {"deviation", "rms_deviation", "max_deviation", "average_speed", "completion_rate"}
    for name, budget in (("s_path", 33), ("s_tight", 39)):
        r = res[name]
        s = r.summary
        assert path_keys <= set(s) and set(s) == set(res["s_path"].summary)
        assert s["n_trials"] == 2 and s["completion_rate"] == 0.0 and s["timeout_rate"] == 1.0
        assert s["steps_rolled_out"] == budget
        assert torch.equal(r.layout.waypoints[0], path_waypoints(name))
        xy, valid = r.steps["pose"][..., :2], r.steps["valid"]
        dev = metrics.trajectory_deviation(xy, metrics.dense_reference(name), valid)
        np.testing.assert_allclose(r.trials["deviation"], dev.numpy(), atol=1e-5)
        assert s["deviation"] == pytest.approx(float(dev.mean()), abs=1e-5)
        speed = metrics.average_speed(r.steps["speed"], valid)
        assert s["average_speed"] == pytest.approx(float(speed.mean()), abs=1e-5)
        assert s["average_speed"] == pytest.approx(0.83, abs=0.02)
    assert res["s_tight"].summary["deviation"] > 2 * res["s_path"].summary["deviation"]
    metrics_json = {"meta": {"policy": {"name": "x"}}}
    metrics_json.update({n: r.summary for n, r in res.items()})
    text = render_report(metrics_json)
    assert "## Tight S path (beyond the paper)" in text and "| s_tight |" in text
    fig = tmp_path / "paths.png"
    from deepsea_rl.evaluation.plotting import plot_path_following

    plot_path_following({n: r.as_tensordict() for n, r in res.items()}, fig)
    assert fig.stat().st_size > 0


def test_straight_policy_collides_on_obstructed_line():
    """Driving straight at a target whose line is blocked collides in every trial."""
    settings = EvalSettings(trials=8, directions_deg=(0.0,), **NO_JITTER)
    res = run_protocol("multidir", ConstantPolicy(1.0), settings)
    assert res.summary["collision_rate"]["average"] == 1.0
    assert res.summary["completion_rate"]["per_direction"] == {"0": 0.0}
    assert res.summary["min_clearance_worst"] <= EnvConfig().robot.effective_radius


def test_collisions_by_spacing_count_every_trial_once():
    """The spacing classes split the trials and the collisions of a protocol without overlap."""
    settings = EvalSettings(trials=16, env=EnvConfig(max_steps=200), **NO_JITTER)
    res = run_protocol("obstacles", ConstantPolicy(1.0), settings)
    by = res.summary["collision_by_spacing"]
    assert list(by) == ["overlap", "closed", "tight", "open"]
    assert sum(c["n_trials"] for c in by.values()) == res.summary["n_trials"] == 16
    assert sum(c["n_collision"] for c in by.values()) == res.summary["n_collision"]
    assert res.trials["neighbour_gap"].shape == (16,)
    assert "## Collisions by obstacle spacing" in render_report({"obstacles": res.summary})


def test_spacing_summary_hand_counts():
    """Gaps -1, 3, 8, 20, inf m with R_eff 3: one trial per class, open gets two."""
    gap = np.array([-1.0, 3.0, 8.0, 20.0, np.inf])
    hit = np.array([True, True, False, False, True])
    by = spacing_summary(gap, hit, effective_radius=3.0)
    assert [by[k]["n_trials"] for k in by] == [1, 1, 1, 2]
    assert [by[k]["n_collision"] for k in by] == [1, 1, 0, 1]
    assert by["closed"]["gap_m"] == [0.0, 6.0] and by["tight"]["gap_m"] == [6.0, 12.0]
    assert by["open"]["collision_rate"] == pytest.approx(0.5)
    assert by["overlap"]["collision_share"] == pytest.approx(1 / 3)


def test_multidir_shapes_and_keys(tmp_path):
    """8 directions x 32 trials run as one batch with per-direction results and figures."""
    settings = EvalSettings(trials=32, env=EnvConfig(max_steps=40))
    res = run_protocol("multidir", ConstantPolicy(1.0), settings)
    assert res.layout.batch_size == torch.Size([256])
    assert res.steps.batch_size == torch.Size([256, 40])
    assert res.steps["pose"].shape == (256, 40, 3)
    assert res.steps["events", "collision"].shape == (256, 40, 1)
    s = res.summary
    assert s["n_trials"] == 256
    assert s["trials_per_direction"] == 32
    assert s["directions_deg"] == list(DIRECTIONS_DEG)
    assert list(s["completion_rate"]["per_direction"]) == [f"{d:g}" for d in DIRECTIONS_DEG]
    assert set(s["completion_rate"]) == {"per_direction", "average"}
    assert s["timeout_rate"]["average"] + s["collision_rate"]["average"] == pytest.approx(1.0)
    counts = np.unique(res.trials["direction_deg"], return_counts=True)[1]
    assert counts.tolist() == [32] * 8
    td = res.as_tensordict()
    assert set(td.keys()) == {"steps", "layout", "trial"}
    assert td["trial", "pass_side"].shape == (256,)
    assert plot_multidir_completion(s, tmp_path / "completion.png").stat().st_size > 0
    assert plot_multidir_fan(td, tmp_path / "fan.png").stat().st_size > 0


def test_same_seed_same_metrics_and_new_seed_new_layouts():
    """A seed fixes layouts and noise; another seed draws another test set."""
    settings = EvalSettings(trials=4, seed=3, env=EnvConfig(max_steps=30))
    a = run_protocol("obstacles", ConstantPolicy(1.0), settings)
    b = run_protocol("obstacles", ConstantPolicy(1.0), settings)
    assert torch.equal(a.steps["pose"], b.steps["pose"])
    drop = ("wall_time_s",)
    assert {k: v for k, v in a.summary.items() if k not in drop} == {
        k: v for k, v in b.summary.items() if k not in drop
    }
    other = dataclasses.replace(settings, seed=4)
    for name in ("straight", "obstacles", "multidir"):
        same = protocol_layouts(name, settings)
        assert torch.equal(same.start, protocol_layouts(name, settings).start)
        assert not torch.equal(same.start, protocol_layouts(name, other).start)
    assert not torch.equal(
        protocol_layouts("obstacles", settings).obstacles,
        protocol_layouts("obstacles", other).obstacles,
    )


def test_repeat_uses_first_obstacle_layout():
    """Repeatability replays row 0 of the obstacle test set with fresh noise per run."""
    settings = EvalSettings(trials=5, repeat_runs=3, env=EnvConfig(max_steps=20))
    lay = protocol_layouts("repeat", settings)
    first = protocol_layouts("obstacles", settings)[0]
    assert lay.batch_size == torch.Size([3])
    assert torch.equal(lay.obstacles, first.obstacles.expand(3, -1, -1))
    res = run_protocol("repeat", ConstantPolicy(1.0), settings)
    assert res.summary["n_runs"] == 3
    assert res.summary["step_spread"] > 0.0
    assert set(res.summary) >= {"step_spread", "max_step_spread", "hausdorff", "outcomes"}


# ------------------------------------------------------------------------------ bad input
def test_missing_checkpoint_is_a_clear_error(tmp_path):
    """A missing checkpoint raises CheckpointError naming the path."""
    path = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="nope.pt"):
        load_policy(str(path))


def test_incompatible_checkpoint_is_a_clear_error(tmp_path):
    """Wrong obs_dim, or weights that do not match actor_spec, raise CheckpointError."""
    bad_dim = actor_payload(make_actor(10, 4, (8,)), (8,), {}, obs_dim=10)
    torch.save(bad_dim, tmp_path / "dim.pt")
    with pytest.raises(CheckpointError, match="obs_dim=10"):
        load_policy(str(tmp_path / "dim.pt"))
    bad_hidden = actor_payload(make_actor(12, 4, (8,)), (16,), {})
    torch.save(bad_hidden, tmp_path / "hidden.pt")
    with pytest.raises(CheckpointError, match="do not match its actor_spec"):
        load_policy(str(tmp_path / "hidden.pt"))


def test_unknown_protocol_and_bad_trials_are_clear_errors():
    """Unknown protocol names and trials < 1 raise EvaluationError naming the value."""
    assert parse_protocols("straight, s_path") == ["straight", "s_path"]
    assert parse_protocols("all") == list(PROTOCOLS)
    assert parse_protocols(["multidir", "repeat"]) == ["multidir", "repeat"]
    with pytest.raises(EvaluationError, match="'bogus'"):
        parse_protocols("straight,bogus")
    with pytest.raises(EvaluationError, match="trials must be an integer >= 1, got 0"):
        EvalSettings(trials=0)
    with pytest.raises(EvaluationError, match="got -3"):
        run_evaluation({"policy": "straight", "trials": -3}, "/nonexistent/never_written")
    with pytest.raises(PolicyError, match="unknown policy 'warp_drive'"):
        load_policy("warp_drive")


def test_cli_bad_input_exits_nonzero_without_traceback(tmp_path):
    """evaluate.py prints `error: ...` naming the bad value and exits 2, no stack trace."""
    missing = _cli(f"checkpoint={tmp_path / 'missing.pt'}", cwd=tmp_path)
    assert missing.returncode == 2
    assert "error: checkpoint" in missing.stderr and "missing.pt" in missing.stderr
    assert "Traceback" not in missing.stderr + missing.stdout
    proto = _cli("policy=straight", "protocol=straight,teleport", cwd=tmp_path)
    assert proto.returncode == 2
    assert "unknown protocol(s) ['teleport']" in proto.stderr
    assert "Traceback" not in proto.stderr + proto.stdout


def test_cli_runs_a_checkpoint(tmp_path):
    """evaluate.py checkpoint=PATH writes metrics.json, report, CSV and rollouts."""
    payload = actor_payload(make_actor(), (256, 256), {"seed": 7, "algo": {"nstep": 5}})
    torch.save(payload, tmp_path / "final.pt")
    proc = _cli(
        f"checkpoint={tmp_path / 'final.pt'}",
        "protocol=straight",
        "trials=2",
        "test.steps_per_100m=20",
        "figures=false",
        "progress=false",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out"
    assert f"outputs: {out}" in proc.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["meta"]["nstep"] == 5 and metrics["meta"]["train_seed"] == 7
    assert metrics["meta"]["policy"]["kind"] == "checkpoint"
    assert metrics["straight"]["n_trials"] == 2
    assert metrics["straight"]["steps_rolled_out"] == 20
    assert (out / "trials_straight.csv").read_text().count("\n") == 3
    assert (out / "rollouts" / "straight" / "meta.json").is_file()
    assert "Table 5 layout" in (out / "report.md").read_text()


# ------------------------------------------------------------------------------ policies
def test_policy_registry_and_exported_actor(tmp_path, monkeypatch):
    """Registered names, whole-module pickles (opt-in only) and a missing classical baseline."""
    register_policy("half", lambda cfg: ConstantPolicy(0.5), overwrite=True)
    assert load_policy({"name": "half"}).value.tolist() == [0.5] * 4
    assert load_policy("straight").policy_info["privileged_keys"] == []
    actor = make_actor()
    torch.save(actor, tmp_path / "actor_export.pt")
    with pytest.raises(CheckpointError, match=r"actor_export\.pt.*pickled Python objects"):
        load_policy(str(tmp_path / "actor_export.pt"))  # unpickling a module can run code
    with pytest.warns(UserWarning, match="allow_unsafe"):
        exported = load_policy(str(tmp_path / "actor_export.pt"), allow_unsafe=True)
    assert exported.policy_info["kind"] == "exported"
    monkeypatch.setitem(sys.modules, "deepsea_rl.baselines.classical", None)
    with pytest.raises(PolicyError, match="policy 'classical' is unavailable"):
        load_policy("classical")


# ------------------------------------------------------------------------------ outputs
def test_report_and_config_defaults():
    """report.md carries the paper's values; evaluate.yaml's env section equals EnvConfig."""
    text = render_report({"meta": {"policy": {"name": "x"}, "protocols": []}})
    assert "## Beyond the paper" in text
    text = render_report(
        {"meta": {"policy": {"name": "x"}}, "straight": {"deviation": 0.1, "n_trials": 1}}
    )
    assert "0.128" in text and "0.685" in text
    cfg = yaml.safe_load((ROOT / "conf" / "evaluate.yaml").read_text())
    defaults = EnvConfig().to_dict()
    assert cfg["env"]["observed_obstacles"] is None  # null: the policy's own width decides
    for section, values in cfg["env"].items():
        if section == "observed_obstacles":
            continue
        for key, value in values.items():
            assert defaults[section][key] == value, (section, key)
    assert tuple(cfg["test"]["directions_deg"]) == DIRECTIONS_DEG
    assert cfg["trials"] == 500


def test_read_scalar_logs_from_csvlogger(tmp_path):
    """Scalars written by torchrl's CSVLogger come back by name, sorted by step."""
    from torchrl.record.loggers import CSVLogger

    logger = CSVLogger(exp_name="run", log_dir=str(tmp_path))
    for step, value in [(2, 3.0), (1, 1.0), (3, 5.0)]:
        logger.log_scalar("train/episode_return", value, step=step)
    (tmp_path / "run" / "scalars" / "broken.csv").write_text("garbage\n")
    logs = read_scalar_logs(tmp_path)
    steps, values = logs["train/episode_return"]
    assert steps.tolist() == [1.0, 2.0, 3.0] and values.tolist() == [1.0, 3.0, 5.0]
    assert "broken" not in logs


# ------------------------------------------------------------------------------ comparison
def test_bootstrap_statistics():
    """IQM trims a quarter at each end; the bootstrap CI brackets the point estimate."""
    assert iqm(np.arange(1, 9)) == 4.5
    assert iqm(np.array([0.0, 1.0, 1.0, 100.0])) == 1.0
    assert stratified_bootstrap_ci(np.array([0.3])) == (0.3, 0.3, 0.3)
    point, lo, hi = stratified_bootstrap_ci(np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]))
    assert point == pytest.approx(0.35)
    assert 0.1 <= lo <= point <= hi <= 0.6
    d, dlo, dhi = difference_ci(np.array([1.0, 1.2, 1.1]), np.array([0.1, 0.2, 0.0]))
    assert d == pytest.approx(1.0)
    assert 0.0 < dlo <= d <= dhi


def test_compare_groups_runs_by_n(tmp_path):
    """compare_runs groups by the config's n (or --labels) and differences to the baseline."""
    dirs = []
    for i, (n, dev) in enumerate([(1, 0.40), (1, 0.42), (5, 0.12), (5, 0.14)]):
        d = tmp_path / f"run{i}"
        d.mkdir()
        metrics = {
            "meta": {"nstep": n, "train_seed": i, "seed": 0, "trials": 500},
            "straight": {"deviation": dev, "average_speed": 0.8},
            "s_tight": {"completion_rate": 0.5, "deviation": 2 * dev, "average_speed": 0.65},
            "multidir": {
                "directions_deg": [0.0, 90.0],
                "completion_rate": {
                    "per_direction": {"0": 0.5 + 0.1 * n, "90": 0.6},
                    "average": 0.0,
                },
            },
        }
        (d / "metrics.json").write_text(json.dumps(metrics))
        dirs.append(d)
    cmp = compare_runs(dirs, reps=200)
    assert cmp["labels"] == ["1", "5"] and cmp["baseline"] == "1" and cmp["same_test_set"]
    dev5 = cmp["groups"]["5"]["metrics"]["straight_deviation"]
    assert dev5["values"] == [0.12, 0.14]
    assert dev5["mean"] == pytest.approx(0.13)
    assert dev5["diff_vs_baseline"]["mean"] == pytest.approx(-0.28)
    md = cmp["groups"]["5"]["metrics"]["multidir_completion"]
    assert md["per_task"]["0"]["mean"] == pytest.approx(1.0)
    tight5 = cmp["groups"]["5"]["metrics"]
    assert tight5["s_tight_deviation"]["values"] == [0.24, 0.28]
    assert tight5["s_tight_speed"]["mean"] == pytest.approx(0.65)
    assert tight5["s_tight_completion"]["mean"] == pytest.approx(0.5)
    text = render_comparison(cmp)
    assert "## Tight S path" in text
    assert "| n = 5 (2 seeds) | 50.0 ± 0.0 [50.0, 50.0] % | 0.260 ± 0.028 [0.240, 0.280] |" in text
    relabelled = compare_runs(dirs, labels=["a", "a", "b", ""], reps=10)
    assert relabelled["labels"] == ["5", "a", "b"]


def test_pruned_polyline_distance_matches_metrics():
    """The block-pruned search polyline_distance uses for the S path equals the full search."""
    from deepsea_rl.evaluation import metrics

    gen = torch.Generator().manual_seed(1)
    xy = torch.rand(40, 60, 2, generator=gen) * torch.tensor([140.0, 60.0]) - 20.0
    ref = metrics.dense_reference("s")
    assert ref.shape[0] - 1 > metrics._BLOCK * metrics._KEEP  # the pruned branch runs
    full = metrics._full_distance(xy.reshape(1, -1, 2), ref[None], xy.shape[:-1])
    assert torch.equal(metrics.polyline_distance(xy, ref), full)


def test_chunked_rollout_equals_shapes_of_one_batch():
    """A test set larger than max_batch runs in chunks and is padded back to one [B, T]."""
    settings = EvalSettings(trials=5, max_batch=2, env=EnvConfig(max_steps=12))
    res = run_protocol("obstacles", ConstantPolicy(1.0), settings)
    assert res.steps.batch_size == torch.Size([5, 12])
    assert res.summary["n_trials"] == 5
    assert res.steps["valid"].sum(dim=1).tolist() == res.trials["steps"].tolist()


def test_env_overrides_map_into_envconfig():
    """The `env:` section of evaluate.yaml overrides EnvConfig fields; unknown keys are named."""
    from deepsea_rl.evaluation import settings_from_mapping

    s = settings_from_mapping({"env": {"noise": {"mu": 0}, "reward": {"k1": 4}}, "trials": "7"})
    assert s.env.noise.mu == 0.0 and s.env.reward.k1 == 4.0 and s.trials == 7
    with pytest.raises(EvaluationError, match="bogus"):
        settings_from_mapping({"env": {"noise": {"bogus": 1}}})
    with pytest.raises(EvaluationError, match="unknown test option"):
        settings_from_mapping({"test": {"warp": 1}})


def test_classical_baseline_runs_through_a_protocol():
    """The classical baseline (when present) drives a protocol like any actor."""
    pytest.importorskip("deepsea_rl.baselines.classical")
    settings = EvalSettings(trials=2, env=EnvConfig(max_steps=20))
    policy = load_policy("classical", env_config=settings.env)
    assert policy.policy_info["privileged"] is False
    res = run_protocol("obstacles", policy, settings)
    assert res.steps.batch_size == torch.Size([2, 20])
    assert res.summary["n_trials"] == 2


def test_env_compile_builds_compiled_envs_with_the_same_protocol(monkeypatch):
    """test.env_compile=true evaluates on MiningEnv(compile_step=True); with a stand-in
    compile (eager tracks-first step) every per-trial figure equals the eager run's."""
    calls = []

    def fake_compile(fn, **kwargs):
        calls.append(kwargs)
        return fn

    settings = EvalSettings(trials=4, env=EnvConfig(max_steps=30))
    eager = run_protocol("obstacles", ConstantPolicy(0.8), settings)
    monkeypatch.setattr(torch, "compile", fake_compile)
    compiled = run_protocol(
        "obstacles", ConstantPolicy(0.8), dataclasses.replace(settings, env_compile=True)
    )
    assert calls == [{"dynamic": False}]
    assert eager.trials.keys() == compiled.trials.keys()
    for key, value in eager.trials.items():
        np.testing.assert_array_equal(np.asarray(value), np.asarray(compiled.trials[key]), key)
