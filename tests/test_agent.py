"""TD3 agent pieces: networks, gradient isolation, delayed updates, exploration schedule."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from deepsea_rl.agent import (
    actor_update_due,
    exploration_sigma,
    make_actor,
    make_critics,
    make_exploration_policy,
    make_optimizers,
    make_target_updater,
    make_td3_loss,
    update_step,
)

torch.set_num_threads(1)

OBS, ACT, HID, B = 12, 4, (16, 16), 8


def _batch(seed: int = 0) -> TensorDict:
    """A random TD3 training batch with the project's key layout."""
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.rand(B, OBS, generator=g) * 2 - 1,
            "action": torch.rand(B, ACT, generator=g) * 2 - 1,
            "steps_to_next_obs": torch.randint(1, 6, (B,), generator=g),
            "next": {
                "observation": torch.rand(B, OBS, generator=g) * 2 - 1,
                "reward": torch.randn(B, 1, generator=g),
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminal": torch.rand(B, 1, generator=g) < 0.3,
            },
        },
        batch_size=[B],
    )


def _agent(tau: float = 0.05):
    """Actor, TD3 loss, target updater and optimizers on tiny networks."""
    torch.manual_seed(0)
    actor = make_actor(OBS, ACT, HID)
    loss = make_td3_loss(actor, make_critics(OBS, ACT, HID), gamma=0.95)
    updater = make_target_updater(loss, tau=tau)
    actor_opt, critic_opt = make_optimizers(loss, actor_lr=1e-3, critic_lr=1e-3)
    return actor, loss, updater, actor_opt, critic_opt


def _params(td) -> list[torch.Tensor]:
    """Leaf tensors of a TensorDictParams."""
    return list(td.values(True, True))


def _snapshot(td) -> list[torch.Tensor]:
    """Detached copies of a TensorDictParams' leaves."""
    return [p.detach().clone() for p in _params(td)]


def _differs(before: list[torch.Tensor], after: list[torch.Tensor]) -> bool:
    """Whether any tensor differs from its snapshot."""
    return any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))


def _no_grad(td) -> bool:
    """Whether every leaf has no gradient, or an all-zero one."""
    return all(p.grad is None or not p.grad.any() for p in _params(td))


def test_actor_shapes_keys_and_bounds():
    """The actor maps observation -> action in the bounds, also for a non-symmetric box."""
    obs = TensorDict({"observation": 10 * torch.randn(64, OBS)}, [64])
    action = make_actor(OBS, ACT, HID)(obs.clone())["action"]
    assert action.shape == (64, ACT) and action.abs().max() <= 1
    shifted = make_actor(OBS, ACT, HID, action_low=0.0, action_high=2.0)(obs.clone())["action"]
    assert shifted.min() >= 0 and shifted.max() <= 2


def test_loss_keys_and_twin_critics():
    """The loss reads ("next", "terminal"), has two distinct critics, γ^k via steps_to_next_obs."""
    _, loss, *_ = _agent()
    assert loss.tensor_keys.terminated == "terminal"
    assert loss.value_estimator.tensor_keys.terminated == "terminal"
    assert loss.value_estimator.tensor_keys.steps_to_next_obs == "steps_to_next_obs"
    weight = loss.qvalue_network_params["module", "0", "weight"]
    assert weight.shape[0] == 2 and not torch.equal(weight[0], weight[1])


def test_actor_loss_leaves_critic_grads_empty():
    """Actor loss backward fills actor grads only (critics and targets get none)."""
    _, loss, *_ = _agent()
    loss.actor_loss(_batch())[0].backward()
    assert _no_grad(loss.qvalue_network_params)
    assert all(p.grad is not None for p in _params(loss.actor_network_params))
    assert _no_grad(loss.target_actor_network_params)
    assert _no_grad(loss.target_qvalue_network_params)


def test_critic_loss_leaves_actor_untouched():
    """Critic loss backward fills critic grads only (actor and targets get none)."""
    _, loss, *_ = _agent()
    loss.value_loss(_batch())[0].backward()
    assert _no_grad(loss.actor_network_params)
    assert all(p.grad is not None for p in _params(loss.qvalue_network_params))
    assert _no_grad(loss.target_actor_network_params)
    assert _no_grad(loss.target_qvalue_network_params)


def test_actor_loss_matches_torchrl_td3loss():
    """Our first-critic actor loss equals TorchRL's TD3Loss actor loss, value and gradients."""
    from torchrl.objectives import TD3Loss

    _, loss, *_ = _agent()
    ref = TD3Loss(
        actor_network=loss.actor_network,
        qvalue_network=loss.qvalue_network,
        bounds=(-1.0, 1.0),
        num_qvalue_nets=2,
        loss_function="l2",
    )
    ref.load_state_dict(loss.state_dict(), strict=False)
    ours, _ = loss.actor_loss(_batch())
    theirs, _ = ref.actor_loss(_batch())
    torch.testing.assert_close(ours, theirs)
    g_ours = torch.autograd.grad(ours, list(_params(loss.actor_network_params)))
    g_ref = torch.autograd.grad(theirs, list(_params(ref.actor_network_params)))
    for a, b in zip(g_ours, g_ref, strict=True):
        torch.testing.assert_close(a, b)


def test_target_params_never_get_grads():
    """Target params do not require grad and stay grad-free through update steps."""
    _, loss, updater, actor_opt, critic_opt = _agent()
    for i in range(4):
        update_step(loss, _batch(i), actor_opt, critic_opt, updater, i)
    for td in (loss.target_actor_network_params, loss.target_qvalue_network_params):
        assert all(not p.requires_grad and p.grad is None for p in _params(td))


#: Updates 0, 1, 2, ... that move the actor and targets (Fujimoto's rule), per policy_delay.
ACTOR_DUE = {
    1: [True] * 6,
    2: [False, True, False, True, False, True],
    3: [False, False, True, False, False, True],
}


@pytest.mark.parametrize("policy_delay", [1, 2, 3])
def test_actor_update_due_is_the_delay_rule(policy_delay):
    """The one delay rule (agent.update_step and the training loop both use it)."""
    due = [actor_update_due(i, policy_delay) for i in range(6)]
    assert due == ACTOR_DUE[policy_delay]


@pytest.mark.parametrize("policy_delay", [2, 3])
def test_update_step_delays_actor_and_targets(policy_delay):
    """Critics move every call; actor (seen by the collector) and targets every delay-th call."""
    actor, loss, updater, actor_opt, critic_opt = _agent()
    for i in range(2 * policy_delay):
        critic0 = _snapshot(loss.qvalue_network_params)
        actor0 = [p.detach().clone() for p in actor.parameters()]
        targets0 = _snapshot(loss.target_actor_network_params)
        targets0 += _snapshot(loss.target_qvalue_network_params)
        out = update_step(loss, _batch(i), actor_opt, critic_opt, updater, i, policy_delay)
        actor_due = ACTOR_DUE[policy_delay][i]
        assert _differs(critic0, _params(loss.qvalue_network_params))
        assert _differs(actor0, list(actor.parameters())) == actor_due
        target_now = _params(loss.target_actor_network_params)
        target_now += _params(loss.target_qvalue_network_params)
        assert _differs(targets0, target_now) == actor_due
        assert ("loss_actor" in out) == actor_due
        assert all(not v.requires_grad for v in out.values())


def test_optimizers_cover_disjoint_param_sets():
    """Actor and critic Adam optimizers hold exactly the loss's actor / critic params."""
    _, loss, _, actor_opt, critic_opt = _agent()
    actor_ids = {id(p) for g in actor_opt.param_groups for p in g["params"]}
    critic_ids = {id(p) for g in critic_opt.param_groups for p in g["params"]}
    assert actor_ids == {id(p) for p in _params(loss.actor_network_params)}
    assert critic_ids == {id(p) for p in _params(loss.qvalue_network_params)}
    assert isinstance(actor_opt, torch.optim.Adam) and isinstance(critic_opt, torch.optim.Adam)


@pytest.mark.parametrize(
    ("t", "expected"),
    [(0, 0.1), (5000, 0.09), (10000, 0.081), (12345, 0.1 * math.exp(2.469 * math.log(0.9)))],
)
def test_exploration_sigma_schedule(t, expected):
    """σ(t) = 0.1·0.9^(t/5000), as a pure function and in the exploration module."""
    assert exploration_sigma(t) == pytest.approx(expected, rel=1e-12)
    noise = make_exploration_policy(make_actor(OBS, ACT, HID), sigma_init=0.1)[1]
    noise.step(t // 2)
    noise.step(t - t // 2)
    assert int(noise.env_steps) == t
    assert noise.sigma.item() == pytest.approx(expected, rel=1e-6)


def test_exploration_noise_only_when_random():
    """The exploration policy adds clipped noise in RANDOM mode, none in DETERMINISTIC mode."""
    actor = make_actor(OBS, ACT, HID)
    policy = make_exploration_policy(actor, sigma_init=5.0)
    obs = TensorDict({"observation": torch.rand(32, OBS)}, [32])
    with torch.no_grad():
        clean = actor(obs.clone())["action"]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            assert torch.equal(policy(obs.clone())["action"], clean)
        with set_exploration_type(ExplorationType.RANDOM):
            noisy = policy(obs.clone())["action"]
    assert not torch.equal(noisy, clean)
    assert noisy.abs().max() <= 1


def test_tied_actor_gives_both_tracks_of_a_side_the_same_command():
    """tie_sides: 2 network outputs copied to (L1, L2) and (R1, R2); still a 4-wide action."""
    actor = make_actor(hidden=(16, 16), tie_sides=True)
    last = [m for m in actor.module.modules() if isinstance(m, torch.nn.Linear)][-1]
    assert last.out_features == 2
    a = actor(TensorDict({"observation": torch.rand(5, 12) * 2 - 1}, [5]))["action"]
    assert a.shape == (5, 4)
    assert torch.equal(a[:, 0], a[:, 1]) and torch.equal(a[:, 2], a[:, 3])


def test_tied_actor_round_trips_through_a_checkpoint(tmp_path):
    """actor_spec records tie_sides, so load_actor rebuilds the tied network."""
    from deepsea_rl.checkpoint import actor_payload, load_actor, save_checkpoint

    actor = make_actor(hidden=(8, 8), tie_sides=True)
    save_checkpoint(actor_payload(actor, [8, 8], {}, tie_sides=True), tmp_path / "a.pt")
    back = load_actor(tmp_path / "a.pt")
    obs = TensorDict({"observation": torch.rand(3, 12)}, [3])
    assert torch.equal(back(obs.clone())["action"], actor(obs.clone())["action"])


def test_exploration_floor_holds_sigma_once_the_decay_passes_it():
    """σ(t) = max(σ_min, σ0·0.9^(t/5000)): 0.1 at t=0, 0.09 at 5000, the floor 0.05 from ~33 k."""
    from deepsea_rl.agent import exploration_sigma, make_actor, make_exploration_policy

    assert exploration_sigma(0, 0.1, 0.9, 5000, sigma_min=0.05) == pytest.approx(0.1)
    assert exploration_sigma(5000, 0.1, 0.9, 5000, sigma_min=0.05) == pytest.approx(0.09)
    assert exploration_sigma(200_000, 0.1, 0.9, 5000, sigma_min=0.05) == 0.05
    assert exploration_sigma(200_000, 0.1, 0.9, 5000) == pytest.approx(0.1 * 0.9**40)
    noise = make_exploration_policy(make_actor(hidden=(8,)), 0.1, 0.9, 5000, sigma_min=0.05)[1]
    noise.step(5000)
    assert float(noise.sigma) == pytest.approx(0.09)
    noise.step(195_000)
    assert float(noise.sigma) == pytest.approx(0.05)
    with pytest.raises(ValueError, match="sigma_min=-0.1"):
        make_exploration_policy(make_actor(hidden=(8,)), sigma_min=-0.1)


def _noise_of(policy, obs: TensorDict, seed: int) -> torch.Tensor:
    """The noise a RANDOM-mode exploration policy adds (before clipping: sigma keeps it inside)."""
    torch.manual_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        return policy(obs.clone())["action"] - policy[0](obs.clone())["action"]


def test_per_env_noise_scales_each_env_by_its_level():
    """env_scales (lo, hi): env i's noise is the shared draw times lo + (hi - lo) i / (N - 1)."""
    actor = make_actor(OBS, ACT, HID)
    torch.nn.init.zeros_(actor.module[0][-1].weight)  # action 0 everywhere: no clipping
    torch.nn.init.zeros_(actor.module[0][-1].bias)
    obs = TensorDict({"observation": torch.rand(5, OBS)}, [5])
    plain = make_exploration_policy(actor, sigma_init=0.01)
    spread = make_exploration_policy(actor, sigma_init=0.01, env_scales=(1.0, 3.0), num_envs=5)
    a, b = _noise_of(plain, obs, 7), _noise_of(spread, obs, 7)
    scale = torch.tensor([1.0, 1.5, 2.0, 2.5, 3.0]).unsqueeze(-1)
    assert torch.allclose(b, a * scale, atol=1e-6)
    assert not torch.equal(a, b)


def test_per_env_noise_obstacle_free_scope_keeps_sigma_where_an_obstacle_is_seen():
    """Scope obstacle_free: levels apply where D_RO is at the detection radius, else scale 1."""
    actor = make_actor(OBS, ACT, HID)
    torch.nn.init.zeros_(actor.module[0][-1].weight)
    torch.nn.init.zeros_(actor.module[0][-1].bias)
    observation = torch.zeros(4, OBS)
    observation[:, 1] = torch.tensor([1.0, 0.5, 1.0, -0.2])  # envs 1 and 3 detect an obstacle
    obs = TensorDict({"observation": observation}, [4])
    plain = make_exploration_policy(actor, sigma_init=0.01)
    scoped = make_exploration_policy(
        actor, sigma_init=0.01, env_scales=(1.0, 4.0), num_envs=4, env_scale_scope="obstacle_free"
    )
    a, b = _noise_of(plain, obs, 5), _noise_of(scoped, obs, 5)
    scale = torch.tensor([1.0, 1.0, 3.0, 1.0]).unsqueeze(-1)
    assert torch.allclose(b, a * scale, atol=1e-6)
    assert "observation" in scoped[1].in_keys
    with pytest.raises(ValueError, match="exploration_env_scales_scope .* got 'near'"):
        make_exploration_policy(actor, env_scales=(1.0, 2.0), num_envs=3, env_scale_scope="near")


def test_per_env_noise_off_is_the_plain_module_and_bad_scales_are_named():
    """Without env_scales the noise is unchanged; bad scales and batch shapes raise, naming them."""
    actor = make_actor(OBS, ACT, HID)
    obs = TensorDict({"observation": torch.rand(4, OBS)}, [4])
    a = _noise_of(make_exploration_policy(actor, sigma_init=0.1), obs, 3)
    b = _noise_of(make_exploration_policy(actor, sigma_init=0.1, env_scales=None), obs, 3)
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match=r"exploration_env_scales .* got \(2.0, 1.0\)"):
        make_exploration_policy(actor, env_scales=(2.0, 1.0), num_envs=4)
    with pytest.raises(ValueError, match="num_envs >= 2, got 1"):
        make_exploration_policy(actor, env_scales=(1.0, 2.0), num_envs=1)
    spread = make_exploration_policy(actor, env_scales=(1.0, 2.0), num_envs=3)
    with pytest.raises(ValueError, match=r"set up for 3 envs .* got \(4, 4\)"):
        _noise_of(spread, obs, 0)


def test_mirror_observation_by_hand():
    """Angles and A_ω negated, sides swapped; φ_RO kept when no obstacle is detected."""
    from deepsea_rl.td3_parts import mirror_action, mirror_observation

    obs = torch.tensor(
        [
            [0.1, 0.2, 0.3, -0.4, 0.5, 0.6, 0.7, -0.8, 0.01, 0.02, 0.03, 0.04],
            [0.1, 1.0, 0.3, 0.5, 0.5, 0.6, 0.7, -0.8, 0.01, 0.02, 0.03, 0.04],
        ]
    )
    want = torch.tensor(
        [
            [0.1, 0.2, -0.3, 0.4, 0.6, 0.5, 0.7, 0.8, 0.03, 0.04, 0.01, 0.02],
            [0.1, 1.0, -0.3, 0.5, 0.6, 0.5, 0.7, 0.8, 0.03, 0.04, 0.01, 0.02],
        ]
    )
    assert torch.equal(mirror_observation(obs), want)
    assert torch.equal(mirror_observation(want), obs)
    assert torch.equal(
        mirror_action(torch.tensor([0.1, 0.2, 0.3, 0.4])), torch.tensor([0.3, 0.4, 0.1, 0.2])
    )


def test_mirror_actor_is_exactly_equivariant_and_symmetric_states_drive_straight():
    """π(mirror(s)) = mirror(π(s)); a mirror-symmetric state gets equal commands per side."""
    from deepsea_rl.td3_parts import mirror_action, mirror_observation

    torch.manual_seed(1)
    actor = make_actor(hidden=(16, 16), mirror=True)
    plain = make_actor(hidden=(16, 16))
    obs = torch.rand(64, 12) * 2 - 1
    net = actor.module
    assert torch.equal(net(mirror_observation(obs)), mirror_action(net(obs)))
    assert not torch.allclose(
        plain.module(mirror_observation(obs)), mirror_action(plain.module(obs))
    )
    # straight ahead, no obstacle, equal side speeds and slips, no yaw acceleration
    sym = torch.tensor([0.5, 1.0, 0.0, 0.5, 0.3, 0.3, 0.1, 0.0, 0.02, 0.01, 0.02, 0.01])
    a = net(sym)
    assert torch.equal(a[:2], a[2:]) and a.shape == (4,)
    assert a.abs().max() <= 1


def test_mirror_actor_round_trips_through_a_checkpoint_and_export(tmp_path):
    """actor_spec records mirror, so load_actor rebuilds it; the exported program agrees."""
    from deepsea_rl.checkpoint import actor_payload, load_actor, save_checkpoint
    from deepsea_rl.export import export_actor, load_exported_actor

    actor = make_actor(hidden=(8, 8), mirror=True, tie_sides=True)
    payload = actor_payload(actor, [8, 8], {}, tie_sides=True, mirror=True)
    assert payload["actor_spec"]["mirror"] is True
    save_checkpoint(payload, tmp_path / "a.pt")
    back = load_actor(tmp_path / "a.pt")
    obs = torch.rand(3, 12) * 2 - 1
    want = actor(TensorDict({"observation": obs}, [3]))["action"]
    assert torch.equal(back(TensorDict({"observation": obs}, [3]))["action"], want)
    exported = load_exported_actor(export_actor(back, tmp_path / "a.pt2"))
    torch.testing.assert_close(exported(obs), want)


def test_obstacle_free_mirror_is_equivariant_only_without_a_detected_obstacle(tmp_path):
    """mirror=obstacle_free: equivariant where D_RO reads the detection radius, free elsewhere;
    it round-trips through a checkpoint and torch.export."""
    from deepsea_rl.checkpoint import actor_payload, load_actor, save_checkpoint
    from deepsea_rl.export import export_actor, load_exported_actor
    from deepsea_rl.td3_parts import mirror_action, mirror_observation

    torch.manual_seed(2)
    actor = make_actor(hidden=(16, 16), mirror="obstacle_free")
    net = actor.module
    obs = torch.rand(64, 12) * 2 - 1
    clear = obs.clone()
    clear[:, 1] = 1.0  # no obstacle detected
    assert torch.equal(net(mirror_observation(clear)), mirror_action(net(clear)))
    gap = (net(mirror_observation(obs)) - mirror_action(net(obs))).abs().max()
    assert gap > 1e-3  # with an obstacle in range the actor is not constrained
    payload = actor_payload(actor, [16, 16], {}, mirror="obstacle_free")
    save_checkpoint(payload, tmp_path / "a.pt")
    back = load_actor(tmp_path / "a.pt")
    both = torch.cat((obs, clear))
    want = actor(TensorDict({"observation": both}, [128]))["action"]
    assert torch.equal(back(TensorDict({"observation": both}, [128]))["action"], want)
    exported = load_exported_actor(export_actor(back, tmp_path / "a.pt2"))
    torch.testing.assert_close(exported(both), want)


def test_make_actor_refuses_an_unknown_mirror_mode():
    """A mirror value other than false / true / 'obstacle_free' is named in the error."""
    with pytest.raises(
        ValueError, match="mirror must be false, true or 'obstacle_free', got 'left'"
    ):
        make_actor(hidden=(8, 8), mirror="left")
