"""``algo.update_impl=fast`` (deepsea_rl.fast_td3) is TorchRL's ``TD3Loss`` update, bit for bit.

From the same state, the same batches and the same RNG state, the fast update and the TorchRL
update (``loss.value_loss`` / ``loss.actor_loss`` + ``SoftUpdate``) must give the same losses,
Q / target means, gradients, RNG state afterwards (the target-policy-smoothing noise is drawn
from the same stream), parameters, target parameters and Adam states after every update --
with terminal masking, per-sample ``γ^steps_to_next_obs``, LayerNorm critics, other critic
losses and action bounds. Exact equality on CPU (same kernels in the same order).
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict
from tiny import TINY_AGENT
from torch import nn

from deepsea_rl.agent import (
    actor_update_due,
    make_actor,
    make_critics,
    make_optimizers,
    make_target_updater,
    make_td3_loss,
    make_update_fn,
)
from deepsea_rl.fast_td3 import FastTD3Update
from deepsea_rl.replay import TRAIN_KEYS, make_replay_buffer, sample_fields, sampler_generator

torch.set_num_threads(1)

OBS, ACT, HID, B = 12, 4, (32, 32), 64
CONF = Path(__file__).resolve().parent.parent / "conf"


def _obs(n: int, g: torch.Generator) -> torch.Tensor:
    """Random observations; every third row has no obstacle detected (D_RO entry at 1)."""
    obs = torch.rand(n, OBS, generator=g) * 2 - 1
    obs[::3, 1] = 1.0
    return obs


def _batch(seed: int, n: int = B, steps_shape: tuple = ()) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": _obs(n, g),
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "steps_to_next_obs": torch.randint(1, 6, (n, *steps_shape), generator=g),
            "next": {
                "observation": _obs(n, g),
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.rand(n, 1, generator=g) < 0.2,
                "terminal": torch.rand(n, 1, generator=g) < 0.3,
            },
        },
        batch_size=[n],
    )


def _agent(
    layer_norm: bool = False,
    loss_function: str = "l2",
    low: float = -1.0,
    high: float = 1.0,
    fused: bool = True,
    tau: float = 0.05,
    policy_noise: float = 0.2,
    tie_sides: bool = False,
    mirror: bool = False,
):
    torch.manual_seed(0)
    actor = make_actor(
        OBS, ACT, HID, action_low=low, action_high=high, tie_sides=tie_sides, mirror=mirror
    )
    critics = make_critics(OBS, ACT, HID, layer_norm=layer_norm)
    loss = make_td3_loss(
        actor,
        critics,
        gamma=0.9,
        policy_noise=policy_noise,
        noise_clip=0.3,
        action_low=low,
        action_high=high,
        loss_function=loss_function,
    )
    updater = make_target_updater(loss, tau=tau)
    actor_opt, critic_opt = make_optimizers(loss, 1e-3, 2e-3, fused=fused)
    return loss, actor_opt, critic_opt, updater


def _grads(loss) -> list[torch.Tensor | None]:
    td = [loss.actor_network_params, loss.qvalue_network_params]
    return [p.grad for t in td for p in t.values(True, True)]


def _assert_same_state(a, b) -> None:
    (la, aoa, coa, _), (lb, aob, cob, _) = a, b
    for (ka, va), (kb, vb) in zip(la.state_dict().items(), lb.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb), ka
    for oa, ob in ((aoa, aob), (coa, cob)):
        sa, sb = oa.state_dict()["state"], ob.state_dict()["state"]
        assert sa.keys() == sb.keys()
        for i in sa:
            for k in sa[i]:
                assert torch.equal(sa[i][k], sb[i][k]), (i, k)


def _run_both(a, b, batches, delay: int = 2) -> None:
    """The TorchRL update on agent ``a``, the fast one on ``b``: equal after every call."""
    torchrl_fn = make_update_fn(a[0], a[1], a[2], a[3], impl="torchrl")
    fast_fn = make_update_fn(b[0], b[1], b[2], b[3], impl="fast")
    assert isinstance(fast_fn, FastTD3Update)
    for i, batch in enumerate(batches):
        update_actor = actor_update_due(i, delay)
        torch.manual_seed(1000 + i)
        out_a = torchrl_fn(batch, update_actor)
        rng_a = torch.get_rng_state()
        torch.manual_seed(1000 + i)
        out_b = fast_fn(batch, update_actor)
        assert torch.equal(rng_a, torch.get_rng_state()), "smoothing noise not drawn alike"
        for name, x, y in zip(
            ("loss_qvalue", "loss_actor", "q", "target"), out_a, out_b, strict=True
        ):
            assert torch.equal(x, y), (i, name, x, y)
        for ga, gb in zip(_grads(a[0]), _grads(b[0]), strict=True):
            assert (ga is None and gb is None) or torch.equal(ga, gb), i
        _assert_same_state(a, b)


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"layer_norm": True},
        {"loss_function": "smooth_l1", "fused": False},
        {"low": -2.0, "high": 0.5, "loss_function": "l1"},
        {"tie_sides": True, "layer_norm": True},
        {"mirror": True, "layer_norm": True},
        {"mirror": True, "tie_sides": True, "low": -2.0, "high": 0.5},
        {"mirror": "obstacle_free", "layer_norm": True},
    ],
    ids=[
        "default",
        "layer_norm",
        "smooth_l1-unfused",
        "bounds-l1",
        "tie_sides",
        "mirror",
        "mirror-tie",
        "mirror-free",
    ],
)
def test_fast_update_equals_torchrl_td3loss(kw):
    """Losses, grads, params, targets, Adam states and RNG equal after 7 updates."""
    a, b = _agent(**kw), _agent(**kw)
    _assert_same_state(a, b)
    _run_both(a, b, [_batch(s) for s in range(7)])


def test_fast_update_equals_torchrl_with_policy_delay_3_and_column_steps():
    """``steps_to_next_obs`` of shape [B, 1] (the replay buffer's) and delay 3."""
    a, b = _agent(), _agent()
    _run_both(a, b, [_batch(s, steps_shape=(1,)) for s in range(6)], delay=3)


def test_fast_update_on_replay_buffer_batches():
    """Batches drawn by ``sample_fields`` from the n-step buffer, both implementations."""
    g = torch.Generator().manual_seed(3)
    rb = make_replay_buffer(500, 32, nstep=3, gamma=0.9, num_envs=4, seed=1)
    for _ in range(3):
        done = torch.rand(4, 20, 1, generator=g) < 0.15
        rb.extend(
            TensorDict(
                {
                    "observation": torch.randn(4, 20, OBS, generator=g),
                    "action": torch.rand(4, 20, ACT, generator=g) * 2 - 1,
                    "next": {
                        "observation": torch.randn(4, 20, OBS, generator=g),
                        "reward": torch.randn(4, 20, 1, generator=g),
                        "done": done,
                        "terminal": done & (torch.rand(4, 20, 1, generator=g) < 0.5),
                    },
                },
                batch_size=[4, 20],
            )
        )
    state = sampler_generator(rb).get_state()
    full = rb.sample(5 * 32).select(*TRAIN_KEYS)
    sampler_generator(rb).set_state(state)
    few = sample_fields(rb, 5 * 32)
    assert set(few.keys(True, True)) == set(TRAIN_KEYS)
    assert (few == full).all()  # same indices from the same RNG stream, same values
    steps = few["steps_to_next_obs"]
    assert steps.unique().numel() > 1 and few["next", "terminal"].any()
    a, b = _agent(), _agent()
    _run_both(a, b, list(few.reshape(5, 32).unbind(0)))


def test_target_masks_terminals_and_discounts_by_gamma_k():
    """``y = r + γ^k (1 - terminal) min Q'``: terminal rows are the reward, k scales by γ^k."""
    fast = FastTD3Update(*_agent(policy_noise=0.0))
    batch = _batch(0)
    obs, act, rew, nobs, term, steps = fast.unpack(batch)
    term = torch.zeros_like(term)
    term[:8] = True
    steps = torch.arange(B) % 5 + 1
    _, _, y = fast.critic_loss(obs, act, rew, nobs, term, steps)
    assert torch.equal(y[:8], rew[:8, 0])
    _, _, y1 = fast.critic_loss(obs, act, rew, nobs, torch.zeros_like(term), torch.ones_like(steps))
    boot1 = y1 - rew[:, 0]  # γ · min Q'
    boot = (y - rew[:, 0])[8:]
    torch.testing.assert_close(boot, boot1[8:] * 0.9 ** (steps[8:] - 1).float())


def test_fast_update_follows_loaded_state():
    """After ``loss.load_state_dict`` the fast update trains the loaded tensors."""
    a, b = _agent(), _agent()
    _run_both(a, b, [_batch(s) for s in range(3)])
    c = _agent(tau=0.05)
    fast_c = make_update_fn(*c[:3], c[3], impl="fast")  # bound before the load
    for i in range(3):  # deep copies: Optimizer.load_state_dict would alias a's state tensors
        c[i].load_state_dict(copy.deepcopy(a[i].state_dict()))
    torch.manual_seed(5)
    out_a = make_update_fn(*a[:3], a[3], impl="torchrl")(_batch(9), True)
    torch.manual_seed(5)
    out_c = fast_c(_batch(9), True)
    assert all(torch.equal(x, y) for x, y in zip(out_a, out_c, strict=True))
    _assert_same_state(a, c)


def test_unsupported_network_is_refused():
    """Layers the fast path does not know raise (use ``algo.update_impl=torchrl``)."""
    loss, aopt, copt, upd = _agent()
    loss.actor_network.module[0][1] = nn.ELU()
    with pytest.raises(ValueError, match="unsupported layer ELU"):
        FastTD3Update(loss, aopt, copt, upd)
    with pytest.raises(ValueError, match="update impl"):
        make_update_fn(loss, aopt, copt, upd, impl="jax")


def test_batch_with_a_loss_mask_is_refused():
    loss, aopt, copt, upd = _agent()
    batch = _batch(0)
    batch["shifted_valid"] = torch.ones(B, dtype=torch.bool)
    with pytest.raises(ValueError, match="masks / weights"):
        make_update_fn(loss, aopt, copt, upd, impl="fast")(batch, False)


def _weighted(seed: int) -> TensorDict:
    batch = _batch(seed)
    g = torch.Generator().manual_seed(100 + seed)
    batch["priority_weight"] = torch.rand(B, generator=g) + 0.05
    return batch


def test_fast_update_equals_torchrl_with_priority_weights():
    """Prioritized batches: weighted losses, gradients, states and new priorities all equal."""
    a, b = _agent(layer_norm=True), _agent(layer_norm=True)
    torchrl_fn = make_update_fn(*a, impl="torchrl")
    fast_fn = make_update_fn(*b, impl="fast")
    for i in range(4):
        update_actor = actor_update_due(i, 2)
        batch_a, batch_b = _weighted(i), _weighted(i)
        torch.manual_seed(1000 + i)
        out_a = torchrl_fn(batch_a, update_actor)
        torch.manual_seed(1000 + i)
        out_b = fast_fn(batch_b, update_actor)
        for x, y in zip(out_a, out_b, strict=True):
            assert torch.equal(x, y), i
        assert torch.equal(batch_a["td_error"], batch_b["td_error"]), i
        assert batch_b["td_error"].shape == (B,) and (batch_b["td_error"] >= 0).all()
        _assert_same_state(a, b)


def test_unit_priority_weights_give_the_unweighted_update():
    """w = 1 everywhere is the uniform-replay update (same losses up to rounding)."""
    a, b = _agent(), _agent()
    fa, fb = make_update_fn(*a, impl="fast"), make_update_fn(*b, impl="fast")
    plain, ones = _batch(3), _batch(3)
    ones["priority_weight"] = torch.ones(B)
    torch.manual_seed(7)
    out_a = fa(plain, True)
    torch.manual_seed(7)
    out_b = fb(ones, True)
    for x, y in zip(out_a, out_b, strict=True):
        torch.testing.assert_close(x, y)
    assert "td_error" not in plain.keys() and "td_error" in ones.keys()


def test_priority_weights_shift_the_critic_loss_to_heavy_rows():
    """The weighted critic loss is Σ w·l / Σ w: all weight on one row gives that row's loss."""
    loss, aopt, copt, upd = _agent()
    fast = FastTD3Update(loss, aopt, copt, upd)
    batch = _batch(5)
    obs, act, rew, nobs, term, steps = fast.unpack(batch)
    torch.manual_seed(0)
    _, pred, target = fast.critic_loss(obs, act, rew, nobs, term, steps)
    per_row = ((pred - target) ** 2).sum(0)
    w = torch.zeros(B)
    w[11] = 2.0
    torch.manual_seed(0)
    lq, _, _ = fast.critic_loss(obs, act, rew, nobs, term, steps, w)
    torch.testing.assert_close(lq, per_row[11])


def test_build_uses_fast_by_default_and_torchrl_on_request():
    """``conf/algo/td3.yaml`` selects the fast update; ``algo.update_impl=torchrl`` the old one."""
    from deepsea_rl.training import build

    def cfg(*over):
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            c = compose("config", overrides=["algo.num_envs=2", *over])
        return OmegaConf.to_container(c, resolve=True)

    assert isinstance(build(cfg()).update_fn, FastTD3Update)
    assert not isinstance(build(cfg("algo.update_impl=torchrl")).update_fn, FastTD3Update)


def test_tiny_training_run_is_identical_with_either_update(tmp_path):
    """The whole training loop (sampling, delays, stats) gives the same numbers and weights."""
    from deepsea_rl.checkpoint import load_checkpoint
    from deepsea_rl.logging_utils import read_scalars
    from deepsea_rl.training import train

    tiny = [
        *TINY_AGENT,
        "algo.warmup_frames=64",
        "algo.sample_chunk=3",
        "train.frames=192",
        "train.log_every_frames=64",
        "train.progress=false",
        "train.export=false",
        "train.validate_every_frames=0",
    ]
    out = {}
    for impl in ("torchrl", "fast"):
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose("config", overrides=[*tiny, f"algo.update_impl={impl}"])
        train(cfg, run_dir=tmp_path / impl)
        scalars = {
            k: v
            for k, v in read_scalars(tmp_path / impl).items()
            if not k.startswith(("time/", "perf/")) and not k.endswith("wall_s")
        }
        ckpt = load_checkpoint(tmp_path / impl / "checkpoints" / "final.pt")
        out[impl] = scalars, ckpt["training"]["loss"]
    assert out["fast"][0] == out["torchrl"][0]
    assert out["fast"][0]  # something was logged
    for k, v in out["torchrl"][1].items():
        assert torch.equal(v, out["fast"][1][k]), k


def _imported_modules(module: str) -> set[str]:
    """``deepsea_rl.*`` modules a package module imports anywhere (top level or in functions)."""
    import ast

    path = Path(__file__).resolve().parent.parent / "deepsea_rl" / f"{module}.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {m for m in found if m.startswith("deepsea_rl")}


def test_no_import_cycle_between_agent_and_fast_update():
    """fast_td3 and td3_parts never import agent; agent re-exports the shared pieces."""
    import deepsea_rl.agent as agent
    import deepsea_rl.td3_parts as parts

    assert "deepsea_rl.agent" not in _imported_modules("fast_td3")
    assert not {"deepsea_rl.agent", "deepsea_rl.fast_td3"} & _imported_modules("td3_parts")
    assert agent.TieSides is parts.TieSides and agent.FirstCriticTD3Loss is parts.FirstCriticTD3Loss
    assert agent.ScaledTanh is parts.ScaledTanh and agent._ScaledTanh is parts.ScaledTanh
    assert agent.FastTD3Update is FastTD3Update
