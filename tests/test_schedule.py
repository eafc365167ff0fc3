"""Learning-rate / Polyak-rate schedules: the factor by hand, its wiring, bad input."""

from __future__ import annotations

import math

import pytest
from omegaconf import OmegaConf
from test_training import _cfg

from deepsea_rl.schedule import schedule_factor
from deepsea_rl.training import _Trainer, train, validate_config


def test_constant_is_one():
    """constant: factor 1 at every frame, whatever the final factor."""
    assert [schedule_factor("constant", t, 100, 0.1) for t in (0, 50, 200)] == [1.0, 1.0, 1.0]


def test_linear_by_hand():
    """linear 1 -> 0.2 over 100 frames: 1, 0.6 at half, 0.2 at the end and after."""
    got = [schedule_factor("linear", t, 100, 0.2) for t in (0, 50, 100, 300)]
    assert got == pytest.approx([1.0, 0.6, 0.2, 0.2])


def test_cosine_by_hand():
    """cosine 1 -> 0.1: (1 + 0.1) / 2 at half, 0.1 + 0.9 (1 + cos(pi/4)) / 2 at a quarter."""
    assert schedule_factor("cosine", 50, 100, 0.1) == pytest.approx(0.55)
    assert schedule_factor("cosine", 25, 100, 0.1) == pytest.approx(
        0.1 + 0.45 * (1 + math.cos(math.pi / 4))
    )
    assert schedule_factor("cosine", 0, 100, 0.1) == 1.0
    assert schedule_factor("cosine", 100, 100, 0.1) == pytest.approx(0.1)


def _scheduled(tmp_path, fraction: float, *overrides: str) -> _Trainer:
    """A tiny trainer on a linear 1 -> 0.5 schedule, rates applied at ``fraction`` of the run."""
    plain = OmegaConf.to_container(
        _cfg("algo.lr_schedule=linear", "algo.lr_final_factor=0.5", *overrides), resolve=True
    )
    algo, train_cfg = validate_config(plain)
    trainer = _Trainer(plain, tmp_path, algo, train_cfg)
    trainer.counters.frames = int(train_cfg.frames * fraction)
    trainer._apply_rate_schedule()
    return trainer


def test_trainer_sets_rates_and_polyak_weight(tmp_path):
    """Half way through a linear 1 -> 0.5 schedule: both lrs and tau are 0.75 times their base."""
    c = _scheduled(
        tmp_path,
        0.5,
        "algo.schedule_tau=true",
        "algo.actor_lr=2e-4",
        "algo.critic_lr=4e-4",
        "algo.tau=0.01",
    ).comp
    assert [g["lr"] for g in c.actor_optimizer.param_groups] == pytest.approx([1.5e-4])
    assert [g["lr"] for g in c.critic_optimizer.param_groups] == pytest.approx([3e-4])
    assert c.update_fn.polyak_weight == pytest.approx(0.0075)
    assert 1 - c.target_updater.eps == pytest.approx(0.0075)


def test_tau_stays_without_schedule_tau(tmp_path):
    """schedule_tau=false: the lrs follow the schedule, tau keeps its base value."""
    c = _scheduled(
        tmp_path, 1.0, "algo.schedule_tau=false", "algo.tau=0.01", "algo.actor_lr=1e-4"
    ).comp
    assert c.actor_optimizer.param_groups[0]["lr"] == pytest.approx(0.5e-4)
    assert c.update_fn.polyak_weight == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["algo.lr_schedule=step"], "algo.lr_schedule must be one of"),
        (["algo.lr_final_factor=1.5"], "algo.lr_final_factor must be a number in"),
        (["algo.schedule_tau=maybe"], "algo.schedule_tau must be true or false"),
        (["algo.lr_schedule=cosine", "algo.compile=true"], "cannot run with algo.compile"),
        (
            ["algo.lr_schedule=cosine", "train.frames=null", "train.max_minutes=1"],
            "decays over train.frames",
        ),
    ],
)
def test_bad_schedule_settings_name_the_value(overrides, message, tmp_path):
    """A bad schedule setting raises ValueError naming it."""
    with pytest.raises(ValueError, match=message):
        train(_cfg(*overrides), run_dir=tmp_path)
