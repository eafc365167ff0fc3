"""``train.deploy_throttle``: full throttle (plain or side-balanced) off obstacles at deployment,
training untouched."""

from __future__ import annotations

import pytest
import torch
from test_deploy_mirror import _act, _obs, _run, assert_last_validation_scored

from deepsea_rl.agent import make_actor, mirror_actor, throttle_actor, unthrottle_actor
from deepsea_rl.checkpoint import CheckpointError, load_actor, load_checkpoint
from deepsea_rl.policies import PolicyError, load_policy
from deepsea_rl.td3_parts import (
    BALANCE_BEARING,
    ThrottleOffObstacles,
    balance_sides,
    full_throttle,
    no_obstacle_detected,
    throttle_up,
)


def _obs_mixed() -> torch.Tensor:
    """Free rows, half of them with a small bearing |phi_RT| <= 0.47 rad, then obstacle rows."""
    free = _obs()
    free[::2, 2] = torch.linspace(-0.15, 0.15, free[::2].shape[0])  # phi_RT / pi
    return torch.cat([free, _obs(free=False)])


def _balanced(x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """The balanced throttle written out: balance_sides + full throttle where free, else a."""
    return torch.where(no_obstacle_detected(x), full_throttle(balance_sides(x, a, 0.1, 0.3)), a)


def test_throttle_up_shifts_free_rows_to_a_top_action_of_one_and_keeps_obstacle_rows() -> None:
    """a + (1 - max a) on a row without an obstacle in range, a unchanged on a row with one."""
    obs = torch.zeros(3, 12)
    obs[0, 1], obs[1, 1], obs[2, 1] = 1.0, 0.4, 1.0  # D_RO / detection radius
    a = torch.tensor([[0.2, 0.5, -0.1, 0.3], [0.2, 0.5, -0.1, 0.3], [-1.0, -1.0, -1.0, -0.5]])
    expect = torch.tensor([[0.7, 1.0, 0.4, 0.8], [0.2, 0.5, -0.1, 0.3], [0.5, 0.5, 0.5, 1.0]])
    torch.testing.assert_close(throttle_up(obs, a), expect)


def test_throttle_actor_wraps_and_unwraps_the_same_modules() -> None:
    """throttle_actor(f) acts as throttle_up(s, f(s)); unthrottle_actor gives f's module back."""
    f = mirror_actor(make_actor(hidden=(16, 16)), "obstacle_free")
    g = throttle_actor(f)
    x = torch.cat([_obs(), _obs(free=False)])
    assert torch.equal(_act(g, x), throttle_up(x, _act(f, x)))
    assert unthrottle_actor(g).module is f.module and unthrottle_actor(f) is f
    assert throttle_actor(f, False) is f
    with pytest.raises(ValueError, match="already throttled"):
        throttle_actor(g)
    with pytest.raises(ValueError, match="'yes'"):
        throttle_actor(f, "yes")


def test_balance_sides_moves_each_side_to_its_mean_by_the_bend_weight() -> None:
    """Bearing 0 / -0.2 / 0.4 rad with band (0.1, 0.3): w = 1 / 0.5 / 0; side sums kept."""
    obs = torch.zeros(3, 12)
    obs[:, 1] = 1.0
    obs[:, 2] = torch.tensor([0.0, -0.2, 0.4]) / torch.pi
    a = torch.tensor([[0.2, 0.6, -0.4, 0.0]]).expand(3, 4)  # side means 0.4 and -0.2
    expect = torch.tensor([[0.4, 0.4, -0.2, -0.2], [0.3, 0.5, -0.3, -0.1], [0.2, 0.6, -0.4, 0.0]])
    torch.testing.assert_close(balance_sides(obs, a, 0.1, 0.3), expect)


def test_balanced_throttle_hand_computed_and_obstacle_rows_untouched() -> None:
    """Balanced, then shifted to a top action of 1 where free; the raw action near an obstacle."""
    obs = torch.zeros(4, 12)
    obs[:, 1] = torch.tensor([1.0, 1.0, 1.0, 0.5])
    obs[:, 2] = torch.tensor([0.0, 0.2, 0.4, 0.0]) / torch.pi
    net = torch.nn.Linear(12, 4)  # a = (0.2, 0.6, -0.4, 0) whatever the observation
    with torch.no_grad():
        net.weight.zero_()
        net.bias.copy_(torch.tensor([0.2, 0.6, -0.4, 0.0]))
    g = ThrottleOffObstacles(net, balance=(0.1, 0.3))
    expect = torch.tensor(
        [[1.0, 1.0, 0.4, 0.4], [0.8, 1.0, 0.2, 0.4], [0.6, 1.0, 0.0, 0.4], [0.2, 0.6, -0.4, 0.0]]
    )
    torch.testing.assert_close(g(obs), expect)
    with pytest.raises(ValueError, match=r"balance bearing.*\(0.3, 0.1\)"):
        ThrottleOffObstacles(net, balance=(0.3, 0.1))


def test_throttle_actor_balanced_wraps_the_same_modules_with_the_band() -> None:
    """throttle_actor(f, "balanced") acts as the balanced throttle of f, default band 0.1-0.3."""
    from deepsea_rl.train_config import TrainConfig

    assert tuple(TrainConfig(log_every_frames=1, frames=10).deploy_balance_bearing) == (
        BALANCE_BEARING
    )
    f = mirror_actor(make_actor(hidden=(16, 16)), "obstacle_free")
    g = throttle_actor(f, "balanced")
    x = _obs_mixed()
    assert torch.equal(_act(g, x), _balanced(x, _act(f, x)))
    assert not torch.equal(_act(g, x), throttle_up(x, _act(f, x)))  # the balance acted
    assert unthrottle_actor(g).module is f.module and g.module.balance == (0.1, 0.3)
    with pytest.raises(ValueError, match=r"balance bearing.*\[0.5\]"):
        throttle_actor(f, "balanced", [0.5])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny run with train.deploy_throttle=true, false and balanced, same seed."""
    return (
        _run(tmp_path_factory.mktemp("throttle"), "train.deploy_throttle=true"),
        _run(tmp_path_factory.mktemp("plain"), "train.deploy_throttle=false"),
        _run(tmp_path_factory.mktemp("balanced"), "train.deploy_throttle=balanced"),
    )


def test_deploy_throttle_leaves_training_identical_and_files_hold_the_throttled_actor(runs):
    """Same training state either way; final.pt holds f's weights + actor_spec.throttle, and
    loads as the throttled actor that validation scored."""
    throttled, plain, _ = runs
    a = load_checkpoint(throttled / "checkpoints" / "final.pt")
    b = load_checkpoint(plain / "checkpoints" / "final.pt")
    la, lb = a["training"]["loss"], b["training"]["loss"]
    assert la.keys() == lb.keys() and all(torch.equal(la[k], lb[k]) for k in la)
    assert a["actor"].keys() == b["actor"].keys()
    assert all(torch.equal(a["actor"][k], b["actor"][k]) for k in a["actor"])
    assert a["actor_spec"]["throttle"] is True and "throttle" not in b["actor_spec"]
    f = load_actor(plain / "checkpoints" / "final.pt")
    g = load_actor(throttled / "checkpoints" / "final.pt")
    x = torch.cat([_obs(), _obs(free=False)])
    assert torch.equal(_act(g, x), throttle_up(x, _act(f, x)))
    assert not torch.equal(_act(g, x), _act(f, x))
    assert_last_validation_scored(throttled, g)  # g, the throttled actor, was scored


def test_evaluate_deploy_throttle_redeploys_a_checkpoint(runs):
    """deploy_throttle=false on a throttled file gives f; true on a plain file gives g."""
    throttled, plain, _ = runs
    x = torch.cat([_obs(), _obs(free=False)])
    f_ref = load_actor(plain / "checkpoints" / "final.pt")
    g_ref = load_actor(throttled / "checkpoints" / "final.pt")
    spec = {"name": "checkpoint", "path": str(throttled / "checkpoints" / "final.pt")}
    assert torch.equal(_act(load_policy({**spec, "deploy_throttle": False}), x), _act(f_ref, x))
    spec = {"name": "checkpoint", "path": str(plain / "checkpoints" / "final.pt")}
    assert torch.equal(_act(load_policy({**spec, "deploy_throttle": True}), x), _act(g_ref, x))
    both = load_policy({**spec, "deploy_throttle": True, "deploy_mirror": False})
    f_raw = load_policy({**spec, "deploy_mirror": False})
    assert torch.equal(_act(both, x), throttle_up(x, _act(f_raw, x)))
    with pytest.raises(PolicyError, match="deploy_throttle must be.*'fast'"):
        load_policy({**spec, "deploy_throttle": "fast"})


def test_balanced_run_trains_the_same_and_its_files_hold_the_balanced_actor(runs):
    """Same training state as the plain run; final.pt holds f + throttle 'balanced' + the band,
    loads as the balanced actor that validation scored; evaluate re-deploys either way."""
    throttled, plain, balanced = runs
    a = load_checkpoint(balanced / "checkpoints" / "final.pt")
    b = load_checkpoint(plain / "checkpoints" / "final.pt")
    la, lb = a["training"]["loss"], b["training"]["loss"]
    assert la.keys() == lb.keys() and all(torch.equal(la[k], lb[k]) for k in la)
    assert all(torch.equal(a["actor"][k], b["actor"][k]) for k in a["actor"])
    assert a["actor_spec"]["throttle"] == "balanced"
    assert a["actor_spec"]["balance_bearing"] == [0.1, 0.3]
    f = load_actor(plain / "checkpoints" / "final.pt")
    g = load_actor(balanced / "checkpoints" / "final.pt")
    x = _obs_mixed()
    assert torch.equal(_act(g, x), _balanced(x, _act(f, x)))
    assert_last_validation_scored(balanced, g)
    spec = {"name": "checkpoint", "path": str(plain / "checkpoints" / "final.pt")}
    assert torch.equal(_act(load_policy({**spec, "deploy_throttle": "balanced"}), x), _act(g, x))
    spec = {"name": "checkpoint", "path": str(balanced / "checkpoints" / "final.pt")}
    g_plain = load_actor(throttled / "checkpoints" / "final.pt")
    assert torch.equal(_act(load_policy({**spec, "deploy_throttle": True}), x), _act(g_plain, x))


def test_deploy_throttle_bad_values_get_named_errors(runs, tmp_path):
    """A non-bool setting, a malformed actor_spec.throttle and a non-checkpoint policy are
    refused by name."""
    from deepsea_rl.evaluation.run import EvaluationError, _policy_spec
    from deepsea_rl.train_config import TrainConfig

    with pytest.raises(ValueError, match="train.deploy_throttle must be true, false or.*'on'"):
        TrainConfig(log_every_frames=1, frames=10, deploy_throttle="on")
    with pytest.raises(ValueError, match=r"train.deploy_balance_bearing.*\[0.3, 0.1\]"):
        TrainConfig(log_every_frames=1, frames=10, deploy_balance_bearing=[0.3, 0.1])
    data = load_checkpoint(runs[0] / "checkpoints" / "final.pt")
    data["actor_spec"]["throttle"] = "yes"
    bad = tmp_path / "bad.pt"
    torch.save(data, bad)
    with pytest.raises(CheckpointError, match="actor_spec.throttle='yes'"):
        load_actor(bad)
    data["actor_spec"].update(throttle="balanced", balance_bearing=[0.2])
    torch.save(data, bad)
    with pytest.raises(CheckpointError, match=r"actor_spec.balance_bearing=\[0.2\]"):
        load_actor(bad)
    with pytest.raises(EvaluationError, match="deploy_throttle=True.*policy='classical'"):
        _policy_spec({"policy": "classical", "deploy_throttle": True})


def test_exported_throttled_actor_acts_as_the_checkpoint(runs, tmp_path):
    """The export of the throttled (plain and balanced) deployed actor acts as its checkpoint."""
    from deepsea_rl.export import export_actor

    x = _obs_mixed()
    for i, run in enumerate((runs[0], runs[2])):
        g = load_actor(run / "checkpoints" / "final.pt")
        exported = load_policy(str(export_actor(g, tmp_path / f"actor{i}.pt2")))
        assert torch.equal(_act(exported, x), _act(g, x))
