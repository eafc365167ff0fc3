"""Validation while training: the held-out set, its metrics, the score and ``best.pt``."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from deepsea_rl.checkpoint import load_checkpoint
from deepsea_rl.config import EnvConfig
from deepsea_rl.evaluation import EvalSettings, protocol_layouts
from deepsea_rl.policies import ConstantPolicy
from deepsea_rl.training import train
from deepsea_rl.validation import (
    ValidationSettings,
    build_validation_set,
    run_validation,
    validation_score,
)

ROOT = Path(__file__).resolve().parent.parent
SMALL = {"roe": 3, "ope": 3, "straight": 2, "s_path": 2, "seed": 5}


def _small_set():
    return build_validation_set(SMALL, EnvConfig())


def test_set_has_each_group_in_order_and_is_deterministic():
    """Groups sit in one batch in GROUPS order; the same seed draws the same layouts."""
    a, b = _small_set(), _small_set()
    assert {k: (s.start, s.stop) for k, s in a.groups.items()} == {
        "roe": (0, 3),
        "ope": (3, 6),
        "straight": (6, 8),
        "s_path": (8, 10),
    }
    assert torch.equal(a.layout.start, b.layout.start)
    assert torch.equal(a.layout.obstacles, b.layout.obstacles)
    other = build_validation_set({**SMALL, "seed": 6}, EnvConfig())
    assert not torch.equal(a.layout.start[:6], other.layout.start[:6])


def test_padding_keeps_paths_obstacle_free_and_goals_unchanged():
    """Path rows get masked-out obstacles; obstacle rows keep one waypoint (their target)."""
    v = _small_set()
    lay = v.layout
    assert not lay.obstacle_mask[6:].any()
    assert lay.obstacle_mask[:6].all()
    assert lay.num_waypoints[:6].tolist() == [1] * 6
    assert lay.num_waypoints[6:].tolist() == [10] * 4
    assert torch.allclose(lay.goal[:6].norm(dim=-1), torch.full((6,), 100.0), atol=1e-4)
    assert lay.goal[6:, 0].tolist() == pytest.approx([100.0] * 4)


def test_validation_layouts_differ_from_the_test_protocols():
    """The validation OPE rows are not evaluate.py's obstacle test layouts (other seeds)."""
    v = build_validation_set({"roe": 0, "ope": 8, "straight": 0, "s_path": 0}, EnvConfig())
    test = protocol_layouts("obstacles", EvalSettings(trials=8))
    assert not torch.allclose(v.layout.obstacles, test.obstacles)


def test_score_formula_by_hand():
    """score = mean success - mean obstacle collision + 0.1 * mean path speed."""
    m = {
        "roe/success": 0.9,
        "roe/collision": 0.1,
        "ope/success": 0.5,
        "ope/collision": 0.3,
        "straight/success": 1.0,
        "straight/speed": 0.8,
        "s_path/success": 0.5,
        "s_path/speed": 0.6,
    }
    expected = (0.9 + 0.5 + 1.0 + 0.5) / 4 - (0.1 + 0.3) / 2 + 0.1 * (0.8 + 0.6) / 2
    assert validation_score(m) == pytest.approx(expected)
    m |= {"straight/deviation": 0.2, "s_path/deviation": 0.6}  # w = 0: deviation not counted
    assert validation_score(m) == pytest.approx(expected)
    assert validation_score(m, 0.1) == pytest.approx(expected - 0.1 * (0.2 + 0.6) / 2)


def test_s_tight_counts_through_its_success_only():
    """An s_tight group joins the success mean; its speed and deviation stay out of the score."""
    m = {
        "roe/success": 1.0,
        "roe/collision": 0.0,
        "straight/success": 1.0,
        "straight/speed": 0.8,
        "straight/deviation": 0.2,
        "s_tight/success": 0.5,
        "s_tight/speed": 0.1,
        "s_tight/deviation": 9.0,
    }
    expected = (1.0 + 1.0 + 0.5) / 3 - 0.0 + 0.1 * 0.8 - 0.1 * 0.2
    assert validation_score(m, 0.1) == pytest.approx(expected)


def test_s_tight_rows_come_last_and_leave_the_other_groups_unchanged():
    """train.validation.s_tight adds rows after s_path; the other groups' layouts are the same."""
    base = _small_set()
    tight = build_validation_set({**SMALL, "s_tight": 2}, EnvConfig())
    assert (tight.groups["s_tight"].start, tight.groups["s_tight"].stop) == (10, 12)
    assert "s_tight" not in base.groups
    assert torch.equal(tight.layout.start[:10], base.layout.start)
    assert torch.equal(tight.layout.obstacles[:6], base.layout.obstacles[:6])
    assert tight.layout.num_waypoints[10:].tolist() == [int(tight.layout.num_waypoints[10])] * 2
    assert "s_tight" in tight.references


def test_full_speed_policy_metrics_on_the_straight_path():
    """Full command everywhere: no collision, top speed, each trial either reaches or times out."""
    v = build_validation_set({"roe": 0, "ope": 0, "straight": 4, "s_path": 0}, EnvConfig())
    m = run_validation(ConstantPolicy(1.0), v)
    assert m["straight/collision"] == 0.0
    assert m["straight/success"] + m["straight/timeout"] == pytest.approx(1.0)
    assert 0.80 < m["straight/speed"] < 0.85  # steady 0.842 m/s minus the start (SPEC §1.4)
    assert m["straight/deviation"] > 0.0  # a ±10° start error is never corrected
    assert math.isfinite(m["score"])


def test_bad_settings_name_the_value():
    """Negative counts and unknown keys are refused with the key in the message."""
    with pytest.raises(ValueError, match="train.validation.roe"):
        ValidationSettings(roe=-1)
    with pytest.raises(ValueError, match="bogus"):
        ValidationSettings.from_mapping({"bogus": 3})
    with pytest.raises(ValueError, match=r"deviation_weight must be .* got -0.1"):
        ValidationSettings(deviation_weight=-0.1)
    with pytest.raises(ValueError, match="every group has 0 rows"):
        ValidationSettings(roe=0, ope=0, straight=0, s_path=0)


def test_training_writes_validation_csv_and_best_checkpoint(tmp_path):
    """A tiny run validates on schedule, logs the curve and keeps best.pt with its score."""
    from test_training import TINY

    overrides = [
        *TINY,
        "train.frames=320",
        "train.validate_every_frames=128",
        "train.validation={roe: 2, ope: 2, straight: 1, s_path: 1, seed: 3}",
        "train.export=false",
    ]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    summary = train(cfg, run_dir=tmp_path)
    rows = (tmp_path / "validation.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[:3] == ["frames", "updates", "episodes"] and "score" in header
    frames = [int(r.split(",")[0]) for r in rows[1:]]
    assert frames[:2] == [128, 256] and frames[-1] == 320  # every 128 frames, then the final
    best = load_checkpoint(tmp_path / "checkpoints" / "best.pt")
    scores = [float(r.split(",")[header.index("score")]) for r in rows[1:]]
    assert best["validation"]["score"] == pytest.approx(max(scores), rel=1e-5)
    assert best["frames"] == frames[scores.index(max(scores))]
    assert summary["best_checkpoint"].endswith("best.pt")


def test_deploy_actor_target_saves_and_validates_the_target_actor(tmp_path):
    """train.deploy_actor=target: final.pt's actor and the validation row of the final actor are
    the TD3 target actor's (not the online actor's, which the training state still holds);
    train.validation_snapshots keeps both actors of every validation."""
    from test_training import TINY

    from deepsea_rl.checkpoint import load_actor
    from deepsea_rl.validation import build_validation_set, run_validation

    val = "{roe: 2, ope: 2, straight: 1, s_path: 1, seed: 3}"
    overrides = [
        *TINY,
        "train.frames=320",
        "train.validate_every_frames=320",
        f"train.validation={val}",
        "train.export=false",
        "train.deploy_actor=target",
        "train.deploy_mirror=false",  # the files hold the raw actor (mirror: test below)
        "train.validation_snapshots=true",
    ]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    train(cfg, run_dir=tmp_path)
    data = load_checkpoint(tmp_path / "checkpoints" / "final.pt")
    loss = data["training"]["loss"]
    assert data["deployed_actor"] == "target"
    for key, value in data["actor"].items():
        assert torch.equal(value, loss[f"target_actor_network_params.{key}"]), key
        online = loss[f"actor_network_params.{key}"]
        assert not torch.equal(value, online), key  # 14 actor updates: the two differ
    snaps = tmp_path / "checkpoints" / "validation"
    assert sorted(p.name for p in snaps.iterdir()) == [
        "0000000320_online.pt",
        "0000000320_target.pt",
    ]
    for which, prefix in (
        ("online", "actor_network_params"),
        ("target", "target_actor_network_params"),
    ):
        snap = load_checkpoint(snaps / f"0000000320_{which}.pt")
        assert snap["deployed_actor"] == which and "training" not in snap
        assert ("validation" in snap) == (which == "target")  # the scored (deployed) one
        for key, value in snap["actor"].items():
            assert torch.equal(value, loss[f"{prefix}.{key}"]), (which, key)
    actor = load_actor(tmp_path / "checkpoints" / "final.pt")
    from deepsea_rl.training import _env_config

    vset = build_validation_set(cfg.train.validation, _env_config(cfg))
    last = (tmp_path / "validation.csv").read_text().splitlines()
    header, row = last[0].split(","), last[-1].split(",")
    assert int(row[0]) == 320
    got = run_validation(actor, vset)["score"]
    assert float(row[header.index("score")]) == pytest.approx(got, rel=1e-5)


def test_run_directory_means_best_pt_for_policies_and_newest_for_resume(tmp_path):
    """evaluate.py / export take a run dir's best.pt; resume takes the newest final/last."""
    import os

    from deepsea_rl.checkpoint import resolve_checkpoint_path, resolve_policy_checkpoint

    ck = tmp_path / "checkpoints"
    ck.mkdir()
    (ck / "final.pt").write_bytes(b"x")
    assert resolve_policy_checkpoint(tmp_path) == ck / "final.pt"  # no validation: as before
    (ck / "best.pt").write_bytes(b"x")
    os.utime(ck / "best.pt", ns=(1, 1))  # older than final.pt: still preferred
    assert resolve_policy_checkpoint(tmp_path) == ck / "best.pt"
    assert resolve_checkpoint_path(tmp_path) == ck / "final.pt"
    assert resolve_policy_checkpoint(ck / "final.pt") == ck / "final.pt"  # a file is a file


def test_validation_does_not_change_training(tmp_path):
    """Validating every 128 frames (with snapshots) leaves the trained weights bit-identical
    to a run without validation: validation uses its own generator and no training RNG."""
    from test_training import TINY

    def final_loss_state(run_dir: Path, *extra: str) -> dict:
        overrides = [*TINY, "train.frames=320", "train.export=false", *extra]
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("config", overrides=overrides)
        train(cfg, run_dir=run_dir)
        return load_checkpoint(run_dir / "checkpoints" / "final.pt")["training"]["loss"]

    plain = final_loss_state(tmp_path / "plain", "train.validate_every_frames=0")
    validated = final_loss_state(
        tmp_path / "validated",
        "train.validate_every_frames=128",
        "train.validation={roe: 2, ope: 2, straight: 0, s_path: 0, seed: 3}",  # no long paths
        "train.validation_snapshots=true",
    )
    assert plain.keys() == validated.keys()
    for key, value in plain.items():
        assert torch.equal(value, validated[key]), key
