"""env.observed_obstacles (beyond SPEC): the 2nd ... k-th nearest obstacle in the observation."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tiny import TINY_AGENT

from deepsea_rl.agent import make_actor
from deepsea_rl.checkpoint import CheckpointError, actor_payload, load_actor, save_checkpoint
from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv
from deepsea_rl.evaluation.run import _match_observation
from deepsea_rl.evaluation.settings import EvalSettings, EvaluationError, settings_from_mapping
from deepsea_rl.export import export_actor
from deepsea_rl.gym_env import DeepSeaMiningEnv
from deepsea_rl.observation import (
    nearest_obstacle,
    nearest_obstacles,
    next_nearest_obstacles,
    observation_dim,
    observed_obstacles_of,
)
from deepsea_rl.policies import load_policy, policy_info
from deepsea_rl.td3_parts import mirror_observation, swap_tracks_observation
from deepsea_rl.training import train

CONF = Path(__file__).resolve().parent.parent / "conf"


def _scene() -> tuple[torch.Tensor, ...]:
    """A robot at (0, 0) heading +x; obstacles (x, y, R) in m: (10,0,2), (0,20,3), (50,0,1)."""
    robot = torch.zeros(1, 2)
    heading = torch.zeros(1)
    obstacles = torch.tensor([[[10.0, 0.0, 2.0], [0.0, 20.0, 3.0], [50.0, 0.0, 1.0]]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    return robot, heading, obstacles, mask


def test_observation_dim_and_its_inverse():
    """k obstacles give 12 + 2 (k - 1) values; the inverse maps widths back."""
    assert [observation_dim(k) for k in (1, 2, 3)] == [12, 14, 16]
    assert [observed_obstacles_of(w) for w in (12, 14, 16)] == [1, 2, 3]


@pytest.mark.parametrize("bad", [0, -1, True, 1.5])
def test_observation_dim_rejects_bad_counts(bad):
    """A count that is no integer >= 1 is named in the error."""
    with pytest.raises(ValueError, match=f"got {bad!r}"):
        observation_dim(bad)


@pytest.mark.parametrize("bad", [11, 13, 0])
def test_observed_obstacles_of_rejects_odd_widths(bad):
    """A width that is not 12 + 2 (k - 1) is named in the error."""
    with pytest.raises(ValueError, match=f"width {bad!r}"):
        observed_obstacles_of(bad)


def test_next_nearest_obstacles_hand_computed():
    """2nd nearest: (0, 20, 3) at surface 17 m and φ = 0 - atan2(20, 0) = -π/2; the 3rd
    (surface 49 m) is beyond the 30 m detection radius: (30, π/2)."""
    robot, heading, obstacles, mask = _scene()
    _, _, idx = nearest_obstacle(robot, heading, obstacles[..., :2], obstacles[..., 2], mask, 30.0)
    assert idx.tolist() == [0]
    d, phi = next_nearest_obstacles(
        robot, heading, obstacles[..., :2], obstacles[..., 2], mask, 30.0, idx, 2
    )
    assert d.tolist() == [[17.0, 30.0]]
    assert phi[0, 0].item() == pytest.approx(-math.pi / 2)
    assert phi[0, 1].item() == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("count", [1, 2, 3, 5])
def test_nearest_obstacles_is_both_functions_from_one_computation(count):
    """nearest_obstacles(k) equals nearest_obstacle + next_nearest_obstacles(k - 1) bit for bit
    (random scenes, masked slots, nothing detected, no obstacles at all)."""
    g = torch.Generator().manual_seed(count)
    b, m = 64, 4
    robot = torch.rand(b, 2, generator=g) * 60 - 30
    heading = torch.rand(b, generator=g) * 6 - 3
    xy = torch.rand(b, m, 2, generator=g) * 80 - 40
    radius = torch.rand(b, m, generator=g) * 5 + 1
    mask = torch.rand(b, m, generator=g) > 0.25
    none = (robot, heading, xy[:, :0], radius[:, :0], mask[:, :0])  # no obstacle slots
    for args in ((robot, heading, xy, radius, mask), none):
        d0, p0, idx = nearest_obstacle(*args, 30.0)
        d1, p1 = next_nearest_obstacles(*args, 30.0, idx, count - 1)
        d, p, more_d, more_p = nearest_obstacles(*args, 30.0, count)
        assert torch.equal(d, d0) and torch.equal(p, p0)
        assert more_d.shape == (b, count - 1)
        assert torch.equal(more_d, d1) and torch.equal(more_p, p1)


def test_next_nearest_obstacles_skips_masked_and_missing():
    """A masked obstacle is never picked; with none left the pair reads 'not detected'."""
    robot, heading, obstacles, mask = _scene()
    mask[0, 1] = False
    d, phi = next_nearest_obstacles(
        robot, heading, obstacles[..., :2], obstacles[..., 2], mask, 30.0, torch.tensor([0]), 1
    )
    assert d.tolist() == [[30.0]] and phi[0, 0].item() == pytest.approx(math.pi / 2)
    empty = torch.zeros(1, 0, 2)
    d, phi = next_nearest_obstacles(
        robot,
        heading,
        empty,
        torch.zeros(1, 0),
        torch.zeros(1, 0, dtype=torch.bool),
        30.0,
        torch.tensor([-1]),
        1,
    )
    assert d.tolist() == [[30.0]]


def test_env_keeps_the_spec_values_bit_for_bit():
    """With k = 2 the first 12 values equal the SPEC env's, step by step, and the 2nd
    obstacle is never nearer than the 1st."""
    a = MiningEnv(EnvConfig(scenario="roe", num_envs=8), seed=5)
    b = MiningEnv(EnvConfig(scenario="roe", num_envs=8, observed_obstacles=2), seed=5)
    assert b.observation_spec["observation"].shape == (8, 14) and b.observation_dim == 14
    ta, tb = a.reset(), b.reset()
    g = torch.Generator().manual_seed(0)
    seen_second = False
    for _ in range(60):
        act = torch.rand(8, 4, generator=g) * 2 - 1
        ta.set("action", act)
        tb.set("action", act)
        _, ta = a.step_and_maybe_reset(ta)
        _, tb = b.step_and_maybe_reset(tb)
        ob = tb["observation"]
        assert ob.shape == (8, 14)
        assert torch.equal(ta["observation"], ob[:, :12])
        assert (ob[:, 12] >= ob[:, 1]).all()
        seen_second |= bool((ob[:, 12] < 1.0).any())
    assert seen_second  # the test saw a detected 2nd obstacle


def test_mirror_negates_a_detected_second_bearing_only():
    """Mirror: φ of a detected 2nd obstacle flips, the π/2 of an undetected one stays;
    twice is the identity; the track swap leaves the extra values alone."""
    obs = torch.zeros(2, 14)
    obs[:, 1] = -0.5  # 1st obstacle detected
    obs[0, 12:] = torch.tensor([-0.2, 0.3])  # 2nd detected, φ/π = 0.3
    obs[1, 12:] = torch.tensor([1.0, 0.5])  # 2nd not detected
    m = mirror_observation(obs)
    assert m[0, 12:].tolist() == pytest.approx([-0.2, -0.3])
    assert m[1, 12:].tolist() == [1.0, 0.5]
    assert torch.equal(mirror_observation(m), obs)
    assert torch.equal(swap_tracks_observation(obs)[:, 12:], obs[:, 12:])


def test_env_config_rejects_bad_counts_and_the_true_distance_switch():
    """observed_obstacles < 1 is named; k > 1 does not combine with nearest_by_true_distance."""
    with pytest.raises(ValueError, match="observed_obstacles must be an integer >= 1, got 0"):
        EnvConfig(observed_obstacles=0)
    with pytest.raises(ValueError, match="nearest_by_true_distance"):
        EnvConfig(observed_obstacles=2, noise={"nearest_by_true_distance": True})


def test_checkpoint_with_two_obstacles_loads_and_names_bad_widths(tmp_path):
    """A 14-wide actor's checkpoint loads and says k = 2; a 13-wide one is refused by name."""
    actor = make_actor(14, 4, (8,))
    path = save_checkpoint(actor_payload(actor, (8,), {}, obs_dim=14), tmp_path / "a.pt")
    loaded = load_actor(path)
    obs = torch.rand(3, 14) * 2 - 1
    with torch.no_grad():
        assert torch.equal(loaded.module(obs), actor.module(obs))
    assert policy_info(load_policy(str(path)))["observed_obstacles"] == 2
    bad = save_checkpoint(
        actor_payload(make_actor(13, 4, (8,)), (8,), {}, obs_dim=13), tmp_path / "b.pt"
    )
    with pytest.raises(CheckpointError, match="obs_dim=13"):
        load_actor(bad)


def test_export_takes_the_width_from_the_actor(tmp_path):
    """export_actor traces a 14-wide actor at its width; loading the .pt2 reports k = 2."""
    actor = make_actor(14, 4, (8,))
    policy = load_policy(str(export_actor(actor, tmp_path / "a.pt2")))
    assert policy_info(policy)["observed_obstacles"] == 2


def test_evaluation_follows_the_policy_and_refuses_a_contradiction():
    """evaluate.py's env takes the policy's k unless env.observed_obstacles says otherwise."""
    settings = settings_from_mapping({"env": {"observed_obstacles": None}})
    assert settings.env.observed_obstacles == 1
    _match_observation({"env": {"observed_obstacles": None}}, settings, {"observed_obstacles": 2})
    assert settings.env.observed_obstacles == 2
    other = EvalSettings()
    with pytest.raises(EvaluationError, match="env.observed_obstacles=1.*trained with 2"):
        _match_observation({"env": {"observed_obstacles": 1}}, other, {"observed_obstacles": 2})


def test_gym_adapter_space_follows_the_config():
    """The gym adapter's observation space is 14 wide with two observed obstacles."""
    env = DeepSeaMiningEnv(scenario="roe", observed_obstacles=2)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (14,) and obs.shape == (14,)
    env.close()


def test_tiny_training_run_with_two_obstacles(tmp_path):
    """train() builds 14-wide actor and critics and saves a checkpoint that says so."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[
                *TINY_AGENT,
                "train.frames=192",
                "train.progress=false",
                "env.observed_obstacles=2",
            ],
        )
    train(cfg, run_dir=tmp_path)
    data = torch.load(tmp_path / "checkpoints" / "final.pt", weights_only=False)
    assert data["actor_spec"]["obs_dim"] == 14
    assert (
        policy_info(load_policy(str(tmp_path / "checkpoints" / "final.pt")))["observed_obstacles"]
        == 2
    )
    final = tmp_path / "checkpoints" / "final.pt"
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        again = compose(
            "config",
            overrides=[*TINY_AGENT, "train.frames=384", "train.progress=false", f"resume={final}"],
        )
    with pytest.raises(CheckpointError, match="14-value observation.*env.observed_obstacles=2"):
        train(again, run_dir=tmp_path / "resumed")


def test_protocols_refuse_a_policy_of_another_width(tmp_path):
    """protocols.evaluate names the mismatch instead of failing inside the actor's matmul."""
    from deepsea_rl.evaluation import protocols

    path = save_checkpoint(
        actor_payload(make_actor(14, 4, (8,)), (8,), {}, obs_dim=14), tmp_path / "a.pt"
    )
    with pytest.raises(EvaluationError, match="observes 2 obstacle.*observed_obstacles=1"):
        protocols.evaluate(load_policy(str(path)), "straight", EvalSettings(trials=1))


def test_run_protocol_refuses_a_policy_of_another_width(tmp_path):
    """run_protocol (the public per-protocol call) names the mismatch as well."""
    from deepsea_rl.evaluation.protocols import run_protocol

    path = save_checkpoint(
        actor_payload(make_actor(14, 4, (8,)), (8,), {}, obs_dim=14), tmp_path / "a.pt"
    )
    with pytest.raises(EvaluationError, match="observes 2 obstacle.*observed_obstacles=1"):
        run_protocol("straight", load_policy(str(path)), EvalSettings(trials=1))


def test_exported_actor_of_four_obstacles_loads(tmp_path):
    """An 18-wide exported actor (k = 4) loads; its first layer's width names k."""
    actor = make_actor(18, 4, (8,))
    policy = load_policy(str(export_actor(actor, tmp_path / "a.pt2")))
    assert policy_info(policy)["observed_obstacles"] == 4


def test_env_names_the_true_distance_switch_set_after_construction():
    """A config mutated past EnvConfig's check is refused by the env, by name."""
    cfg = EnvConfig(observed_obstacles=2)
    cfg.noise.nearest_by_true_distance = True
    with pytest.raises(ValueError, match="observed_obstacles=2 cannot be combined"):
        MiningEnv(cfg)
