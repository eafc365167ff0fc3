"""Training pipeline: artefacts, resume, determinism, multirun, signals, bad input (tiny runs)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from tensordict import TensorDict
from tiny import TINY_AGENT

from deepsea_rl.checkpoint import CheckpointError, load_actor, load_checkpoint, save_checkpoint
from deepsea_rl.logging_utils import read_scalars
from deepsea_rl.training import OUTCOMES, train

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
TINY = [
    *TINY_AGENT,
    "train.frames=320",
    "train.log_every_frames=64",
    "train.progress=false",
]


def _cfg(*overrides: str):
    """The composed conf/config.yaml with the tiny overrides plus ``overrides``."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[*TINY, *overrides])


def _numbers(run_dir: Path) -> dict:
    """Logged scalars except wall-clock timings and rates."""
    return {k: v for k, v in read_scalars(run_dir).items() if not k.startswith(("time/", "perf/"))}


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    """One tiny training run shared by several tests: (summary, run dir)."""
    run_dir = tmp_path_factory.mktemp("base")
    return train(_cfg(), run_dir=run_dir), run_dir


def test_run_writes_config_logs_checkpoint_episodes_and_export(base_run):
    """A run writes resolved config, CSV scalars, final checkpoint, episodes/ and the export."""
    summary, run_dir = base_run
    assert summary["frames"] == 320 and summary["stop_reason"] == "frames"
    assert summary["updates"] == 56  # (320 - 96 warm-up frames) * 0.25
    assert "nstep: 5" in (run_dir / "resolved_config.yaml").read_text()
    logs = read_scalars(run_dir)
    assert logs["train/frames"][0] == [64, 128, 192, 256, 320]
    for key in ("train/success_rate", "loss/qvalue", "q/value", "explore/sigma", "time/update_s"):
        assert key in logs, key
    ckpt = load_checkpoint(run_dir / "checkpoints" / "final.pt")
    assert ckpt["frames"] == 320 and ckpt["updates"] == 56
    assert ckpt["training"]["counters"]["episodes"] == summary["episodes"]
    assert len(ckpt["training"]["replay_buffer"]["_storage"]) > 0
    actor = load_actor(run_dir / "checkpoints" / "final.pt")
    obs = torch.rand(5, 12) * 2 - 1
    exported = torch.export.load(str(run_dir / "actor_exported.pt2")).module()
    with torch.no_grad():
        assert torch.allclose(exported(obs), actor.module(obs), atol=1e-6)
    episodes = TensorDict.load_memmap(run_dir / "episodes")
    assert episodes.batch_size == (summary["episodes"],) and summary["episodes"] >= 8
    assert set(episodes.keys()) >= {"return", "length", "outcome", "scenario", "mean_speed"}
    assert int(episodes["length"].max()) <= 40
    assert int(episodes["outcome"].max()) < len(OUTCOMES)
    assert torch.equal(episodes["end_frame"], episodes["end_frame"].sort().values)


def test_checkpoints_hold_the_run_facts(base_run):
    """Every checkpoint of a run carries its run facts as plain fields (checkpoint.run_facts)."""
    _, run_dir = base_run
    facts = {
        "nstep": 5,
        "seed": 24,
        "scenario": "dte",
        "gamma": 0.99,
        "timeout_is_terminal": True,
        "tie_sides": False,
        "mirror": False,
    }
    for name in ("final.pt", *(p.name for p in (run_dir / "checkpoints").glob("actor_*.pt"))):
        assert load_checkpoint(run_dir / "checkpoints" / name)["run"] == facts, name


def test_resume_continues_counters(base_run, tmp_path):
    """resume=<run dir> continues frames, updates, episodes and σ instead of restarting."""
    first, first_dir = base_run
    summary = train(_cfg(f"resume={first_dir}", "train.frames=640"), run_dir=tmp_path)
    assert summary["resumed_from"].endswith("final.pt")
    assert summary["frames"] == 640
    assert summary["updates"] == 56 + 80  # no new warm-up: 320 more frames * 0.25
    assert summary["episodes"] > first["episodes"]
    assert read_scalars(tmp_path)["train/frames"][0][0] == 384  # first log after 320
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "final.pt")
    assert int(ckpt["training"]["exploration"]["env_steps"]) == 640
    old = TensorDict.load_memmap(first_dir / "episodes")
    new = TensorDict.load_memmap(tmp_path / "episodes")
    assert torch.equal(new["return"][: len(old)], old["return"])


def test_same_seed_same_numbers(base_run, tmp_path):
    """The same seed reproduces every logged number; another seed does not."""
    _, run_dir = base_run
    train(_cfg(), run_dir=tmp_path / "again")
    assert _numbers(tmp_path / "again") == _numbers(run_dir)
    train(_cfg("seed=25"), run_dir=tmp_path / "other")
    assert _numbers(tmp_path / "other") != _numbers(run_dir)


def test_per_env_noise_trains_and_changes_only_the_exploration(base_run, tmp_path):
    """algo.exploration_env_scales: the run trains, and its numbers differ from the base run's."""
    _, run_dir = base_run
    summary = train(_cfg("algo.exploration_env_scales=[1.0,4.0]"), run_dir=tmp_path / "spread")
    assert summary["frames"] == 320
    assert _numbers(tmp_path / "spread") != _numbers(run_dir)
    scoped = "algo.exploration_env_scales_scope=obstacle_free"
    train(_cfg("algo.exploration_env_scales=[1.0,4.0]", scoped), run_dir=tmp_path / "scoped")
    assert _numbers(tmp_path / "scoped") not in (_numbers(run_dir), _numbers(tmp_path / "spread"))


def test_sigterm_checkpoints_and_stops(tmp_path):
    """SIGTERM during training writes checkpoints/last.pt and stops the run cleanly."""
    timer = threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        summary = train(_cfg("train.frames=10000000", "train.max_minutes=1"), run_dir=tmp_path)
    finally:
        timer.cancel()
    assert summary["interrupted"] and summary["stop_reason"] == "SIGTERM"
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ckpt["frames"] == summary["frames"] > 0
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_max_minutes_before_the_frame_target_warns_and_says_how_to_finish(tmp_path):
    """A run cut by train.max_minutes before train.frames warns with the count and the resume."""
    with pytest.warns(UserWarning, match=r"train\.max_minutes=0\.02 after \d+ of 10000000 frames"):
        summary = train(_cfg("train.frames=10000000", "train.max_minutes=0.02"), run_dir=tmp_path)
    assert summary["stop_reason"] == "max_minutes" and 0 < summary["frames"] < 10_000_000
    assert not summary["interrupted"]


def test_multirun_two_jobs_two_dirs(tmp_path):
    """`train.py -m algo.nstep=1,2` runs two jobs, each writing its own output dir."""
    cmd = [sys.executable, str(ROOT / "train.py"), "-m", "algo.nstep=1,2", *TINY]
    cmd += ["train.frames=128", "train.export=false", f"hydra.sweep.dir={tmp_path}"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    dirs = sorted(p for p in tmp_path.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert [d.name.split("_")[0] for d in dirs] == ["0", "1"]
    for d, n in zip(dirs, (1, 2), strict=True):
        assert f"algo.nstep={n}" in d.name
        assert (d / ".hydra" / "config.yaml").is_file()
        assert load_checkpoint(d / "checkpoints" / "final.pt")["config"]["algo"]["nstep"] == n
        assert "train/frames" in read_scalars(d)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("algo.nstep=0", "algo.nstep must be an integer >= 1"),
        ("algo.batch_size=2000", "algo.batch_size=2000 exceeds algo.buffer_size=1000"),
        ("env.num_envs=8", "env.num_envs=8 differs from algo.num_envs=4"),
        ("train.frames=null,train.max_minutes=null", "set a training length"),
    ],
)
def test_bad_settings_name_the_problem(override, message, tmp_path):
    """Bad training settings raise ValueError naming the setting."""
    with pytest.raises(ValueError, match=message):
        train(_cfg(*override.split(",")), run_dir=tmp_path)


def test_unknown_env_option_lists_choices():
    """env=lunar fails at composition with Hydra's message naming the group and the options."""
    with pytest.raises(HydraException, match=r"(?s)Could not find 'env/lunar'.*dte.*free.*ope"):
        _cfg("env=lunar")


def test_bad_resume_checkpoints(base_run, tmp_path):
    """Corrupt, missing, actor-only and mismatched resume= checkpoints raise CheckpointError."""
    _, run_dir = base_run
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match=r"corrupt\.pt.*could not be read"):
        train(_cfg(f"resume={corrupt}"), run_dir=tmp_path / "a")
    with pytest.raises(CheckpointError, match=r"nowhere\.pt.*does not exist"):
        train(_cfg(f"resume={tmp_path / 'nowhere.pt'}"), run_dir=tmp_path / "b")
    data = load_checkpoint(run_dir / "checkpoints" / "final.pt")
    actor_only = save_checkpoint(
        {k: data[k] for k in ("format", "actor", "actor_spec", "config")},
        tmp_path / "actor_only.pt",
    )
    with pytest.raises(CheckpointError, match=r"actor_only\.pt.*only an actor"):
        train(_cfg(f"resume={actor_only}"), run_dir=tmp_path / "c")
    with pytest.raises(CheckpointError, match=r"algo\.critic_hidden.*\[8, 8\].*\[16, 16\]"):
        train(_cfg(f"resume={run_dir}", "algo.critic_hidden=[16,16]"), run_dir=tmp_path / "d")
    data["training"]["loss"] = {"bogus": torch.zeros(1)}
    broken = save_checkpoint(data, tmp_path / "broken.pt")
    with pytest.raises(CheckpointError, match=r"broken\.pt.*cannot restore the loss"):
        train(_cfg(f"resume={broken}"), run_dir=tmp_path / "e")
