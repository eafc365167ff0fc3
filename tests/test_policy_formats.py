"""evaluate.py end to end on every documented policy format, from one tiny train.py run.

Formats (README, deepsea_rl/policies.py): ``checkpoints/final.pt``, ``checkpoints/last.pt``, a
run directory, the run's ``actor_exported.pt2`` and a TorchScript ``.ts`` export. Also: the
checkpoints training writes load with ``torch.load(weights_only=True)``, and the CLIs refuse a
code-running pickle unless ``allow_unsafe=true``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf
from tiny import TINY_AGENT, subprocess_env

from deepsea_rl.checkpoint import CheckpointError, load_actor, safe_load
from deepsea_rl.export import export_actor
from deepsea_rl.policies import load_policy
from deepsea_rl.training import train

ROOT = Path(__file__).resolve().parent.parent
TINY = [
    *TINY_AGENT,
    "train.frames=640",
    "train.log_every_frames=64",
    "train.checkpoint_every_frames=256",  # last.pt at 256, 512 (last.prev.pt = the 256 one)
    "train.progress=false",
    "++train.validate_every_frames=null",
]
EVAL = [
    "protocol=straight",
    "trials=2",
    "test.steps_per_100m=20",
    "figures=false",
    "progress=false",
    "save_rollouts=false",
]


def _evaluate(*args: str, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), *args, *EVAL, f"hydra.run.dir={out}"],
        cwd=out.parent,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """One tiny `python train.py` run (final.pt, last.pt, last.prev.pt, .pt2) plus a .ts export."""
    run = tmp_path_factory.mktemp("formats") / "run"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *TINY, f"hydra.run.dir={run}"],
        cwd=run.parent,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    export_actor(
        load_actor(run / "checkpoints" / "final.pt"),
        run.parent / "actor.pt2",
        torchscript_path=run.parent / "actor.ts",
    )
    return run


def test_training_checkpoints_load_weights_only(run_dir):
    """Every checkpoint a run writes is plain: torch.load(weights_only=True) reads it all."""
    ck = run_dir / "checkpoints"
    names = sorted(p.name for p in ck.iterdir())
    assert {"final.pt", "last.pt", "last.prev.pt"} <= set(names), names
    assert "actor_0000000256.pt" in names and "actor_0000000512.pt" in names
    for path in ck.iterdir():
        data = torch.load(path, map_location="cpu", weights_only=True)
        assert type(data["config"]) is dict and data["config"]["train"]["frames"] == 640
    last = torch.load(ck / "last.pt", weights_only=True)
    prev = torch.load(ck / "last.prev.pt", weights_only=True)
    assert (prev["frames"], last["frames"]) == (256, 512)
    rng = last["training"]["rng"]
    assert all(isinstance(rng[k], torch.Tensor) for k in ("torch", "env", "buffer"))
    storage = last["training"]["replay_buffer"]["_storage"]
    assert 0 < storage["_len"] <= 512  # the n-step transform still holds the last steps
    assert storage["_storage"]["observation"].shape == (1000, 12)


@pytest.mark.parametrize(
    "spec, kind",
    [
        ("checkpoints/final.pt", "checkpoint"),
        ("checkpoints/last.pt", "checkpoint"),
        (".", "checkpoint"),  # the run directory
        ("actor_exported.pt2", "exported"),
        ("../actor.ts", "torchscript"),
    ],
    ids=["final.pt", "last.pt", "run_dir", "pt2", "ts"],
)
def test_evaluate_cli_on_each_policy_format(run_dir, spec, kind):
    """`python evaluate.py checkpoint=<format>` runs the protocol and writes metrics.json."""
    path = (run_dir / spec).resolve()
    out = run_dir.parent / f"eval_{path.name}"
    proc = _evaluate(f"checkpoint={path}", out=out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["meta"]["policy"]["kind"] == kind
    assert metrics["straight"]["n_trials"] == 2
    if kind == "checkpoint":
        expected = "final.pt" if spec == "." else Path(spec).name
        assert metrics["meta"]["policy"]["path"].endswith(expected)
        assert metrics["meta"]["train_seed"] == 24


class _WritesMarker:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",))


def test_evaluate_cli_refuses_pickles_unless_allow_unsafe(run_dir):
    """A code-running pickle exits 2 with one line and runs nothing; allow_unsafe=true opts in."""
    data = safe_load(run_dir / "checkpoints" / "final.pt")
    marker = run_dir.parent / "marker.txt"
    evil = run_dir.parent / "evil.pt"
    torch.save({**data, "config": {"hook": _WritesMarker(marker)}}, evil)
    proc = _evaluate(f"checkpoint={evil}", out=run_dir.parent / "eval_evil")
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "evil.pt" in errors[0] and "exec" in errors[0], proc.stderr
    assert "allow_unsafe=true" in errors[0] and "Traceback" not in proc.stderr
    assert not marker.exists()
    old = run_dir.parent / "old_format.pt"  # e.g. the config pickled as an OmegaConf object
    torch.save({**data, "config": OmegaConf.create(data["config"])}, old)
    with pytest.raises(CheckpointError, match=r"old_format\.pt.*omegaconf.*allow_unsafe=true"):
        load_policy(str(old))
    proc = _evaluate(f"checkpoint={old}", "allow_unsafe=true", out=run_dir.parent / "eval_old2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "allow_unsafe" in proc.stderr  # the warning


def test_resume_of_old_format_needs_allow_unsafe(run_dir, tmp_path):
    """train resume= refuses a pickled-object checkpoint unless allow_unsafe=true."""
    data = safe_load(run_dir / "checkpoints" / "last.pt")
    old = tmp_path / "old.pt"
    torch.save({**data, "config": OmegaConf.create(data["config"])}, old)
    overrides = [o for o in TINY if not o.startswith("train.frames")] + ["train.frames=576"]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[*overrides, f"resume={old}"])
        cfg_unsafe = compose("config", overrides=[*overrides, f"resume={old}", "allow_unsafe=true"])
    assert isinstance(cfg, DictConfig)
    with pytest.raises(CheckpointError, match=r"old\.pt.*omegaconf.*allow_unsafe=true"):
        train(cfg, run_dir=tmp_path / "refused")
    with pytest.warns(UserWarning, match="allow_unsafe"):
        summary = train(cfg_unsafe, run_dir=tmp_path / "resumed")
    assert summary["resumed_from"] == str(old) and summary["frames"] == 576
