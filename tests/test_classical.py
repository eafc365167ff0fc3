"""Classical baseline (line-of-sight PD + dynamic-window avoidance): interface, gains, rates."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from deepsea_rl.baselines.classical import (
    ClassicalGains,
    ClassicalPolicy,
    PrivilegedClassicalPolicy,
    load_failures,
    make_classical_policy,
    run_until_done,
    save_failures,
    shortest_path_lengths,
)
from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv
from deepsea_rl.scenarios import path_layouts, sample_directional_layouts, sample_layouts

CONF = Path(__file__).resolve().parents[1] / "conf" / "policy" / "classical.yaml"
V_MAX = 0.84  # m/s, steady full-command speed
# Test seeds (3000+) are disjoint from the tuning seeds (1000-1999) and the evaluation (0).
SEED_STRAIGHT, SEED_FREE, SEED_OPE, SEED_GEN = 3000, 3001, 3002, 3003


@pytest.fixture(autouse=True)
def _one_thread():
    """Many small tensor ops: one torch thread is much faster on the shared CPUs."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def policy() -> ClassicalPolicy:
    """The default (fair) classical policy from conf/policy/classical.yaml."""
    from omegaconf import OmegaConf

    return make_classical_policy(OmegaConf.load(CONF))


def _obs(n: int = 1, **values: float) -> torch.Tensor:
    """Observation rows from physical values (defaults: target 60 m ahead, nothing detected)."""
    v = {"d_rt": 60.0, "d_ro": 30.0, "phi_rt": 0.0, "phi_ro": math.pi / 2, "vl": 0.8, "vr": 0.8}
    v.update(values)
    row = torch.tensor(
        [
            v["d_rt"] / 50 - 1,
            v["d_ro"] / 15 - 1,
            v["phi_rt"] / math.pi,
            v["phi_ro"] / math.pi,
            v["vl"] / 0.5 - 1,
            v["vr"] / 0.5 - 1,
            0.4 / 4.8,
            0.0,
            0.05,
            0.05,
            0.05,
            0.05,
        ]
    )
    return row.clamp(-1, 1).expand(n, 12).clone()


def _run(layout, seed: int) -> dict:
    n = layout.batch_size[0]
    env = MiningEnv(EnvConfig(num_envs=n), fixed_layout=layout, seed=seed)
    return run_until_done(env, make_classical_policy(_yaml()))


def _yaml() -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(CONF))


def test_yaml_names_classical_and_matches_gain_fields():
    """conf/policy/classical.yaml has name: classical and only ClassicalGains fields."""
    cfg = _yaml()
    assert cfg.pop("name") == "classical"
    known = set(ClassicalGains().to_dict())
    assert set(cfg) <= known
    ClassicalGains.from_mapping(cfg)


def test_module_interface(policy):
    """Fair policy: TensorDictModuleBase, observation in, action out, not privileged."""
    assert isinstance(policy, TensorDictModuleBase)
    assert policy.in_keys == ["observation"] and policy.out_keys == ["action"]
    assert policy.privileged is False and policy.name == "classical"


def test_action_bounds_shape_and_side_symmetry(policy):
    """Any observation gives actions in [-1, 1] of the input's batch shape, equal per side."""
    gen = torch.Generator().manual_seed(0)
    obs = torch.rand(5, 3, 12, generator=gen) * 2 - 1
    td = policy(TensorDict({"observation": obs}, batch_size=[5, 3]))
    a = td["action"]
    assert a.shape == (5, 3, 4) and bool(torch.isfinite(a).all())
    assert a.min() >= -1 and a.max() <= 1
    assert torch.equal(a[..., 0], a[..., 1]) and torch.equal(a[..., 2], a[..., 3])


def test_stateless_same_input_same_output(policy):
    """The default policy is stateless: the same observation always gives the same action."""
    obs = _obs(4, d_ro=8.0, phi_ro=0.1, phi_rt=0.05)
    a1 = policy(TensorDict({"observation": obs}, [4]))["action"].clone()
    policy(TensorDict({"observation": _obs(4, phi_rt=1.0)}, [4]))
    a2 = policy(TensorDict({"observation": obs}, [4]))["action"]
    assert torch.equal(a1, a2)


def test_turns_toward_target(policy):
    """phi_RT > 0 (target right of the heading) slows the right side, and vice versa."""
    right = policy(TensorDict({"observation": _obs(phi_rt=0.5)}, [1]))["action"][0]
    left = policy(TensorDict({"observation": _obs(phi_rt=-0.5)}, [1]))["action"][0]
    ahead = policy(TensorDict({"observation": _obs(phi_rt=0.0)}, [1]))["action"][0]
    assert right[2] < right[0] and left[0] < left[2]
    assert torch.allclose(ahead, torch.ones(4))


def test_swerves_from_obstacle_dead_ahead(policy):
    """An obstacle 6 m dead ahead on the target line makes the robot turn hard."""
    a = policy(TensorDict({"observation": _obs(d_ro=6.0, phi_ro=0.0)}, [1]))["action"][0]
    assert (a[0] - a[2]).abs() > 0.5


@pytest.mark.parametrize(
    "bad, name",
    [
        ({"heading_kp": -1.0}, "heading_kp"),
        ({"safety_margin": float("nan")}, "safety_margin"),
        ({"cruise": 1.5}, "cruise"),
        ({"max_differential": 3.0}, "max_differential"),
        ({"offsets_deg": [10.0, 20.0]}, "offsets_deg"),
        ({"table_levels": 2}, "table_levels"),
        ({"not_a_gain": 1.0}, "not_a_gain"),
        ({"name": "pid"}, "pid"),
    ],
)
def test_bad_gains_raise_value_error_naming_them(bad, name):
    """Invalid or unknown gains raise ValueError naming the offending key."""
    with pytest.raises(ValueError, match=name):
        make_classical_policy(bad)


def test_none_and_dictconfig_accepted():
    """make_classical_policy accepts None and an OmegaConf DictConfig."""
    from omegaconf import OmegaConf

    assert isinstance(make_classical_policy(None), ClassicalPolicy)
    p = make_classical_policy(OmegaConf.create({"name": "classical", "heading_kp": 2.0}))
    assert p.gains.heading_kp == 2.0


def test_privileged_variant_declares_itself():
    """classical_privileged says privileged=True, reads true-state keys and needs an env."""
    p = make_classical_policy({"name": "classical_privileged"})
    assert isinstance(p, PrivilegedClassicalPolicy)
    assert p.privileged is True and p.name == "classical_privileged"
    assert "observation" not in p.in_keys
    env = MiningEnv(EnvConfig(num_envs=4, scenario="ope"), seed=SEED_GEN)
    td = env.reset()
    with pytest.raises(RuntimeError, match="bind"):
        p(td)
    a = p.bind(env)(td)["action"]
    assert a.shape == (4, 4) and a.abs().max() <= 1


def test_memory_option_resets_on_fresh_episode():
    """With memory_slots > 0 the obstacle memory is cleared by a reset-signature observation."""
    p = make_classical_policy({"memory_slots": 2})
    p(TensorDict({"observation": _obs(2, d_ro=10.0, phi_ro=0.3)}, [2]))
    assert bool(torch.isfinite(p._memory["age"]).any(dim=-1).all())
    fresh = _obs(2)
    fresh[:, 4:6] = -1.0
    fresh[:, 7:] = 0.0
    p(TensorDict({"observation": fresh}, [2]))
    assert not bool(torch.isfinite(p._memory["age"]).any())


def test_straight_path_deviation_and_speed():
    """Straight 100 m path, 64 noisy trials: mean |y| < 0.5 m at mean speed >= 0.7 m/s."""
    layout = path_layouts("straight", 64, torch.Generator().manual_seed(SEED_STRAIGHT))
    r = _run(layout, SEED_STRAIGHT)
    assert bool(r["goal"].all())
    assert r["mean_abs_y"].mean().item() < 0.5
    assert r["mean_speed"].mean().item() >= 0.7


def test_free_scenario_always_reaches_target():
    """Obstacle-free scenario: all 64 layouts end at the target."""
    layout = sample_layouts("free", 64, torch.Generator().manual_seed(SEED_FREE))
    r = _run(layout, SEED_FREE)
    assert bool(r["goal"].all()), f"{int((~r['goal']).sum())} of 64 free layouts failed"


def test_ope_clear_majority_and_failures_saved(tmp_path):
    """OPE, 256 layouts: >= 85 % reach the target, <= 8 % collide; failures are saved."""
    layout = sample_layouts("ope", 256, torch.Generator().manual_seed(SEED_OPE))
    r = _run(layout, SEED_OPE)
    success = r["goal"].float().mean().item()
    collision = r["collision"].float().mean().item()
    timeout = r["timeout"].float().mean().item()
    print(f"OPE n=256: success {success:.3f} collision {collision:.3f} timeout {timeout:.3f}")
    assert success >= 0.85 and collision <= 0.08
    path = tmp_path / "ope_failures.pt"
    saved = save_failures(layout, ~r["goal"], path, collision=r["collision"])
    back, extra = load_failures(path)
    assert saved == int((~r["goal"]).sum()) == back.batch_size[0]
    assert torch.equal(back.obstacles, layout.obstacles[~r["goal"]])
    assert torch.equal(extra["collision"], r["collision"][~r["goal"]])


def test_generator_cannot_produce_unsolvable_layouts():
    """Every generated OPE/ROE/directional layout has a collision-free path within budget."""
    gen = torch.Generator().manual_seed(SEED_GEN)
    layouts = [
        sample_layouts("ope", 48, gen),
        sample_layouts("roe", 16, gen),
        sample_directional_layouts(torch.tensor([-135.0, 90.0, 180.0]).repeat(8), 24, gen),
    ]
    for layout in layouts:
        length = shortest_path_lengths(layout)
        budget = layout.max_steps.float() * 0.5 * V_MAX
        assert bool(torch.isfinite(length).all()), "start cut off from the target"
        assert bool((length < 0.8 * budget).all()), f"path too long: {length.max():.1f} m"
