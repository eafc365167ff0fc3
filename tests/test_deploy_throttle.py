"""``train.deploy_throttle``: full throttle off obstacles at deployment, training untouched."""

from __future__ import annotations

import pytest
import torch
from test_deploy_mirror import _act, _obs, _run, assert_last_validation_scored

from deepsea_rl.agent import make_actor, mirror_actor, throttle_actor, unthrottle_actor
from deepsea_rl.checkpoint import CheckpointError, load_actor, load_checkpoint
from deepsea_rl.policies import PolicyError, load_policy
from deepsea_rl.td3_parts import throttle_up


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


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny run with train.deploy_throttle=true and with false, same seed."""
    return (
        _run(tmp_path_factory.mktemp("throttle"), "train.deploy_throttle=true"),
        _run(tmp_path_factory.mktemp("plain"), "train.deploy_throttle=false"),
    )


def test_deploy_throttle_leaves_training_identical_and_files_hold_the_throttled_actor(runs):
    """Same training state either way; final.pt holds f's weights + actor_spec.throttle, and
    loads as the throttled actor that validation scored."""
    throttled, plain = runs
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
    throttled, plain = runs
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


def test_deploy_throttle_bad_values_get_named_errors(runs, tmp_path):
    """A non-bool setting, a malformed actor_spec.throttle and a non-checkpoint policy are
    refused by name."""
    from deepsea_rl.evaluation.run import EvaluationError, _policy_spec
    from deepsea_rl.train_config import TrainConfig

    with pytest.raises(ValueError, match="train.deploy_throttle must be true or false.*'on'"):
        TrainConfig(log_every_frames=1, frames=10, deploy_throttle="on")
    data = load_checkpoint(runs[0] / "checkpoints" / "final.pt")
    data["actor_spec"]["throttle"] = "yes"
    bad = tmp_path / "bad.pt"
    torch.save(data, bad)
    with pytest.raises(CheckpointError, match="actor_spec.throttle='yes'"):
        load_actor(bad)
    with pytest.raises(EvaluationError, match="deploy_throttle=True.*policy='classical'"):
        _policy_spec({"policy": "classical", "deploy_throttle": True})


def test_exported_throttled_actor_acts_as_the_checkpoint(runs, tmp_path):
    """The export of the throttled deployed actor gives the same actions as its checkpoint."""
    from deepsea_rl.export import export_actor

    g = load_actor(runs[0] / "checkpoints" / "final.pt")
    exported = load_policy(str(export_actor(g, tmp_path / "actor.pt2")))
    x = torch.cat([_obs(), _obs(free=False)])
    assert torch.equal(_act(exported, x), _act(g, x))
