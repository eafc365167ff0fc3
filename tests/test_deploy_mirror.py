"""``train.deploy_mirror``: the deployed actor made left-right equivariant, training untouched."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict

from deepsea_rl.agent import make_actor, mirror_actor, unmirror_actor
from deepsea_rl.checkpoint import CheckpointError, load_actor, load_checkpoint
from deepsea_rl.config import EnvConfig
from deepsea_rl.evaluation import EvalSettings, run_protocol
from deepsea_rl.policies import PolicyError, load_policy
from deepsea_rl.td3_parts import mirror_action, mirror_observation, mirror_pair, rows_forward
from deepsea_rl.training import _env_config, train
from deepsea_rl.validation import build_validation_set, run_validation

ROOT = Path(__file__).resolve().parent.parent
VAL = "{roe: 2, ope: 2, straight: 1, s_path: 1, seed: 3}"


def _obs(n: int = 64, free: bool = True) -> torch.Tensor:
    """Random observations; ``free``: D_RO at the detection radius (no obstacle detected)."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(n, 12, generator=g) * 2 - 1
    x[:, 1] = 1.0 if free else 0.3
    return x


def _act(actor, x: torch.Tensor) -> torch.Tensor:
    return actor(TensorDict({"observation": x}, batch_size=[x.shape[0]]))["action"]


@pytest.mark.parametrize("tie", [False, True])
def test_mirror_actor_is_the_mirror_mean_where_no_obstacle_is_detected(tie: bool) -> None:
    """obstacle_free: (f(s) + M f(M s)) / 2 with no obstacle in range, f(s) with one."""
    f = make_actor(hidden=(16, 16), tie_sides=tie)
    g = mirror_actor(f, "obstacle_free")
    x = _obs()
    expect = 0.5 * (_act(f, x) + mirror_action(_act(f, mirror_observation(x))))
    torch.testing.assert_close(_act(g, x), expect)
    torch.testing.assert_close(_act(g, mirror_observation(x)), mirror_action(_act(g, x)))
    near = _obs(free=False)
    assert torch.equal(_act(g, near), _act(f, near))


@pytest.mark.parametrize("mode", [True, "obstacle_free"])
def test_mirror_actor_loads_into_make_actor_and_unmirrors_back(mode) -> None:
    """The view's state_dict is make_actor(mirror=mode)'s; unmirror_actor gives f back."""
    f = make_actor(hidden=(16, 16))
    g = mirror_actor(f, mode)
    h = make_actor(hidden=(16, 16), mirror=mode)
    h.load_state_dict(g.state_dict())
    x = torch.cat([_obs(), _obs(free=False)])
    assert torch.equal(_act(h, x), _act(g, x))
    back = make_actor(hidden=(16, 16))
    back.load_state_dict(unmirror_actor(h, mode).state_dict())
    assert torch.equal(_act(back, x), _act(f, x))
    assert mirror_actor(f, False) is f


def test_mirror_actor_refuses_bad_modes_and_mirrored_actors() -> None:
    """A bad mode and an already mirrored actor get named errors."""
    with pytest.raises(ValueError, match="'sideways'"):
        mirror_actor(make_actor(hidden=(8,)), "sideways")
    with pytest.raises(ValueError, match="unmirrored actor"):
        mirror_actor(make_actor(hidden=(8,), mirror=True), "obstacle_free")


def _run(tmp: Path, *overrides: str) -> Path:
    from test_training import TINY

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[
                *TINY,
                "train.validate_every_frames=320",
                f"train.validation={VAL}",
                "train.export=false",
                "train.deploy_throttle=false",  # the mirror alone (throttle: test_deploy_throttle)
                *overrides,
            ],
        )
    train(cfg, run_dir=tmp)
    return tmp


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny run with train.deploy_mirror=obstacle_free and with false, same seed."""
    return (
        _run(tmp_path_factory.mktemp("mirror"), "train.deploy_mirror=obstacle_free"),
        _run(tmp_path_factory.mktemp("plain"), "train.deploy_mirror=false"),
    )


def test_deploy_mirror_leaves_training_identical_and_files_hold_the_mirrored_actor(runs):
    """Same training state either way; best.pt/final.pt hold f behind the mirror, scored so."""
    mirrored, plain = runs
    a = load_checkpoint(mirrored / "checkpoints" / "final.pt")
    b = load_checkpoint(plain / "checkpoints" / "final.pt")
    la, lb = a["training"]["loss"], b["training"]["loss"]
    assert la.keys() == lb.keys() and all(torch.equal(la[k], lb[k]) for k in la)
    assert a["actor_spec"]["mirror"] == "obstacle_free" and "mirror" not in b["actor_spec"]
    f = load_actor(plain / "checkpoints" / "final.pt")
    g = load_actor(mirrored / "checkpoints" / "final.pt")
    x = torch.cat([_obs(), _obs(free=False)])
    assert torch.equal(_act(g, x), _act(mirror_actor(f, "obstacle_free"), x))
    assert not torch.equal(_act(g, x), _act(f, x))  # the mirror changes the actor
    assert_last_validation_scored(mirrored, g)


def assert_last_validation_scored(run: Path, actor) -> None:
    """The last ``validation.csv`` score of ``run`` is ``actor``'s on the run's own set."""
    lines = (run / "validation.csv").read_text().splitlines()
    header, row = lines[0].split(","), lines[-1].split(",")
    cfg = OmegaConf.load(run / "resolved_config.yaml")
    vset = build_validation_set(cfg.train.validation, _env_config(cfg))
    score = float(row[header.index("score")])
    assert score == pytest.approx(run_validation(actor, vset)["score"], rel=1e-5)


def test_evaluate_deploy_mirror_redeploys_a_checkpoint(runs):
    """deploy_mirror=false on a mirrored file gives f; obstacle_free on a plain file gives g."""
    mirrored, plain = runs
    x = torch.cat([_obs(), _obs(free=False)])
    spec = {"name": "checkpoint", "path": str(mirrored / "checkpoints" / "final.pt")}
    f = load_policy({**spec, "deploy_mirror": False})
    assert torch.equal(_act(f, x), _act(load_actor(plain / "checkpoints" / "final.pt"), x))
    spec = {"name": "checkpoint", "path": str(plain / "checkpoints" / "final.pt")}
    g = load_policy({**spec, "deploy_mirror": "obstacle_free"})
    assert torch.equal(_act(g, x), _act(load_actor(mirrored / "checkpoints" / "final.pt"), x))
    with pytest.raises(PolicyError, match="deploy_mirror must be"):
        load_policy({**spec, "deploy_mirror": "left"})


def test_deploy_mirror_bad_values_get_named_errors(tmp_path):
    """An unknown mode is refused by name; a run trained with algo.actor_mirror keeps its own
    mirror, and re-deploying its actor with another one is refused by name."""
    from deepsea_rl.evaluation.run import EvaluationError, _policy_spec
    from deepsea_rl.train_config import TrainConfig

    with pytest.raises(ValueError, match="train.deploy_mirror must be.*'both'"):
        TrainConfig(log_every_frames=1, frames=10, deploy_mirror="both")
    run = _run(tmp_path, "train.deploy_mirror=obstacle_free", "algo.actor_mirror=true")
    data = load_checkpoint(run / "checkpoints" / "final.pt")
    assert data["actor_spec"]["mirror"] is True  # the trained mirror, not wrapped twice
    with pytest.raises(CheckpointError, match="algo.actor_mirror=True"):
        load_actor(run / "checkpoints" / "final.pt", deploy_mirror="obstacle_free")
    with pytest.raises(EvaluationError, match="policy='classical'"):
        _policy_spec({"policy": "classical", "deploy_mirror": "obstacle_free"})


def test_deploy_mirror_with_the_target_actor_holds_the_target_weights(tmp_path):
    """deploy_actor=target + deploy_mirror: the file's actor is the target actor, mirrored."""
    run = _run(tmp_path, "train.deploy_mirror=obstacle_free", "train.deploy_actor=target")
    data = load_checkpoint(run / "checkpoints" / "final.pt")
    assert data["actor_spec"]["mirror"] == "obstacle_free"
    loss = data["training"]["loss"]
    f = unmirror_actor(load_actor(run / "checkpoints" / "final.pt"), "obstacle_free")
    for key, value in f.state_dict().items():
        assert torch.equal(value, loss[f"target_actor_network_params.{key}"]), key


@pytest.mark.parametrize("n", [1, 5, 16, 40, 300])
def test_obstacle_free_mirror_acting_path_equals_the_stacked_forward(n: int) -> None:
    """Acting on CPU without grad (mirrored half only on obstacle-free rows) gives the
    stacked two-batch forward's actions, at every batch size and share of free rows."""
    torch.manual_seed(0)
    net = mirror_actor(make_actor(hidden=(32, 32)), "obstacle_free").module[0]
    x = _obs(n)
    x[::3, 1] = 0.2  # every third row detects an obstacle
    with torch.no_grad():
        acting = net(x)
        stacked = net.combine(x, net.net(mirror_pair(x)))
        assert torch.allclose(acting, stacked, rtol=0.0, atol=1e-6)
        assert torch.allclose(net(x[None]), stacked[None], rtol=0.0, atol=1e-6)  # leading dims
    assert net(x).requires_grad  # with grad (training): the stacked path, differentiable


def test_rows_forward_pads_a_small_selection_and_returns_only_its_rows() -> None:
    """rows_forward(net, x, rows) is net(x[rows]), also for fewer rows than its padding."""
    torch.manual_seed(0)
    net = make_actor(hidden=(8,)).module
    x = torch.randn(40, 12)
    for picked in ([3], [0, 39], list(range(0, 40, 2))):
        rows = torch.zeros(40, dtype=torch.bool)
        rows[picked] = True
        with torch.no_grad():
            out = rows_forward(net, x, rows)
            assert out.shape == (len(picked), 4)
            assert torch.allclose(out, net(x[rows]), rtol=0.0, atol=1e-6)


def test_evaluation_acts_on_live_rows_only_with_the_same_results() -> None:
    """A row-wise checkpoint actor gets only the live rows once episodes end (finished rows
    get a zero action the env ignores), and the protocol's trials come out the same."""
    torch.manual_seed(0)
    actor = make_actor(hidden=(32, 32))
    with torch.no_grad():  # drive ahead at nearly full command: episodes end at many steps
        last = actor.module[0][-1]
        last.weight.mul_(0.2)
        last.bias.fill_(2.0)
    actor = mirror_actor(actor, "obstacle_free")
    settings = EvalSettings(trials=24, env=EnvConfig(max_steps=300))
    seen: list[int] = []
    actor.register_forward_pre_hook(lambda mod, args: seen.append(args[0].batch_size[0]))
    actor.rowwise = False
    whole = run_protocol("obstacles", actor, settings).trials
    assert set(seen) == {24}
    assert len(set(whole["steps"].tolist())) > 3  # the episodes end at different steps
    seen.clear()
    actor.rowwise = True
    live = run_protocol("obstacles", actor, settings).trials
    assert min(seen) == 16 and 16 < sorted(set(seen))[1] < 24  # live rows, padded to 16
    assert list(whole["outcome"]) == list(live["outcome"])
    for key in ("steps", "average_speed", "return", "min_clearance"):
        assert np.allclose(np.asarray(whole[key]), np.asarray(live[key]), atol=1e-5), key
