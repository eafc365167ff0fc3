"""DMSU n-step targets (SPEC §5, Eqs. 17–18) through the replay buffer and the TD3 loss.

Every target is read from the loss itself (:func:`compute_td_target`) with a critic we
control: ``Q(s, a) = s`` (1-D observation, action ignored), so the bootstrap value of step
``t`` is its next observation ``V_t = -64·(t + 1)``. Rewards are ``r_t = 10^t`` and
``γ = 0.5``, so every window sum is an integer whose digits show which rewards it contains
(e.g. ``1 + 0.5·10 + 0.25·100 = 31``).
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import MultiStepTransform

from deepsea_rl.agent import make_actor, make_critics, make_target_updater, make_td3_loss
from deepsea_rl.replay import (
    augment_by_symmetry,
    compute_td_target,
    make_nstep_transform,
    make_replay_buffer,
    nstep_targets_reference,
)

torch.set_num_threads(1)

GAMMA = 0.5
TERM, TRUNC, TIMEOUT = "terminated", "truncated", "timeout"  # timeout = truncated + terminal


def _rollout(num_envs: int, T: int, events: dict[tuple[int, int], str]) -> TensorDict:
    """A ``[num_envs, T]`` collector batch; ``events[(env, t)]`` ends an episode at step t."""
    t = torch.arange(T, dtype=torch.float32).expand(num_envs, T)
    terminated = torch.zeros(num_envs, T, 1, dtype=torch.bool)
    truncated = torch.zeros_like(terminated)
    terminal = torch.zeros_like(terminated)
    for (env, step), kind in events.items():
        terminated[env, step] = kind == TERM
        truncated[env, step] = kind in (TRUNC, TIMEOUT)
        terminal[env, step] = kind in (TERM, TIMEOUT)
    return TensorDict(
        {
            "env": torch.arange(num_envs).unsqueeze(-1).expand(num_envs, T).clone(),
            "step": t.long().clone(),
            "observation": (-64.0 * t).unsqueeze(-1).clone(),
            "action": torch.zeros(num_envs, T, 1),
            "next": {
                "observation": (-64.0 * (t + 1)).unsqueeze(-1).clone(),
                "reward": (10.0**t).unsqueeze(-1).clone(),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
                "terminal": terminal,
            },
        },
        batch_size=[num_envs, T],
    )


def _loss(terminal_key: str | None = None):
    """TD3 loss whose twin (target) critics both return ``Q(s, a) = s`` (default keys)."""
    critics = make_critics(obs_dim=1, action_dim=1, hidden=())
    with torch.no_grad():
        for critic in critics:
            layer = critic.module[0]
            layer.weight.copy_(torch.tensor([[1.0, 0.0]]))
            layer.bias.zero_()
    actor = make_actor(obs_dim=1, action_dim=1, hidden=(4,))
    keys = {} if terminal_key is None else {"terminal_key": terminal_key}
    loss = make_td3_loss(actor, critics, gamma=GAMMA, policy_noise=0.0, noise_clip=0.0, **keys)
    make_target_updater(loss)
    return loss


@pytest.fixture(scope="module")
def loss():
    """The TD3 loss reading ``("next", "terminal")``."""
    return _loss()


def _targets(loss, data: TensorDictBase) -> dict[tuple[int, int], float]:
    """Loss TD target of every stored transition, keyed by ``(env, t)`` of its window start."""
    y = compute_td_target(loss, data)
    return {
        (int(e), int(t)): float(v)
        for e, t, v in zip(data["env"].reshape(-1), data["step"].reshape(-1), y, strict=True)
    }


def _extend_all(nstep: int, batches: list[TensorDict], num_envs: int) -> TensorDictBase:
    """Push collector batches through a fresh buffer and return everything it stored."""
    rb = make_replay_buffer(1000, 4, nstep, GAMMA, num_envs, seed=0)
    for batch in batches:
        rb.extend(batch)
    return rb[:]


def _reference(batch: TensorDict, env: int, n: int) -> list[float | None]:
    """Plain-loop Eqs. 17–18 for one env of a batch."""
    return nstep_targets_reference(
        batch["next", "reward"][env, :, 0].tolist(),
        batch["next", "terminal"][env, :, 0].tolist(),
        batch["next", "done"][env, :, 0].tolist(),
        batch["next", "observation"][env, :, 0].tolist(),
        GAMMA,
        n,
    )


def test_reference_hand_numbers():
    """The plain-loop reference gives the hand-computed Eq. 17–18 values."""
    rewards, values = [1.0, 10.0, 100.0, 1000.0], [-64.0, -128.0, -192.0, -256.0]
    no_end = [False] * 4
    full = [1 + 5 - 32, 10 + 50 - 48, 100 + 500 - 64, None]
    assert nstep_targets_reference(rewards, no_end, no_end, values, GAMMA, 2) == full
    ends = [False, True, False, False]
    cut = [6, 10, None, None]  # windows 2 and 3 run past the data
    assert nstep_targets_reference(rewards, ends, ends, values, GAMMA, 3) == cut


def test_n1_is_plain_one_step_td(loss):
    """n = 1 stores the raw transitions and the target is r + γ·(1 − terminal)·Q'(s')."""
    batch = _rollout(1, 5, {(0, 1): TERM, (0, 3): TRUNC})
    data = _extend_all(1, [batch[:, :3], batch[:, 3:]], 1)
    assert data["step"].tolist() == [0, 1, 2, 3]  # step 4 is held back until the next extend
    assert data["steps_to_next_obs"].tolist() == [1, 1, 1, 1]
    assert data["next", "reward"].squeeze(-1).tolist() == [1, 10, 100, 1000]
    assert data["next", "observation"].squeeze(-1).tolist() == [-64, -128, -192, -256]
    assert _targets(loss, data) == {
        (0, 0): 1 - 0.5 * 64,
        (0, 1): 10,
        (0, 2): 100 - 0.5 * 192,
        (0, 3): 1000 - 0.5 * 256,
    }


@pytest.mark.parametrize(
    ("end", "expected"),
    [
        (0, [1, 10 + 50 + 250 - 0.125 * 256, 100 + 500 + 2500 - 0.125 * 320]),
        (1, [1 + 5, 10, 100 + 500 + 2500 - 0.125 * 320]),
        (2, [1 + 5 + 25, 10 + 50, 100]),
        (3, [1 + 5 + 25 - 0.125 * 192, 10 + 50 + 250, 100 + 500]),  # past window 0
    ],
)
def test_termination_inside_window_cuts_sum_without_bootstrap(loss, end, expected):
    """A termination anywhere in the window: sum up to it, no bootstrap (n = 3)."""
    batch = _rollout(1, 6, {(0, end): TERM})
    targets = _targets(loss, _extend_all(3, [batch], 1))
    assert [targets[(0, t)] for t in range(3)] == expected


@pytest.mark.parametrize("end", [0, 1, 2, 3])
def test_termination_at_every_position_of_a_4_step_window(loss, end):
    """Window 0 of n = 4 with a termination at position 0..3 sums r_0..r_end only."""
    batch = _rollout(1, 8, {(0, end): TERM})
    data = _extend_all(4, [batch], 1)
    assert _targets(loss, data)[(0, 0)] == [1, 6, 31, 156][end]
    first = data[data["step"] == 0]
    assert first["steps_to_next_obs"].tolist() == [end + 1]
    assert first["next", "terminal"].tolist() == [[True]]


@pytest.mark.parametrize(("kind", "bootstrap"), [(TRUNC, -0.25 * 128), (TIMEOUT, 0.0)])
def test_truncation_bootstraps_with_gamma_k(loss, kind, bootstrap):
    """A truncation at step 1 (n = 4): 1 + 5 + γ²·V(s'_1); a terminal timeout drops it."""
    batch = _rollout(1, 8, {(0, 1): kind})
    data = _extend_all(4, [batch], 1)
    first = data[data["step"] == 0]
    assert first["steps_to_next_obs"].tolist() == [2]
    assert first["next", "observation"].tolist() == [[-128.0]]  # last real next obs
    assert first["next", "truncated"].tolist() == [[True]]
    targets = _targets(loss, data)
    assert targets[(0, 0)] == 6 + bootstrap
    assert targets[(0, 1)] == 10 + bootstrap * 2  # k = 1: γ·V(s'_1)
    assert targets[(0, 2)] == 100 + 500 + 2500 + 12500 - 0.0625 * 384  # fresh episode


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_matches_reference_for_n(loss, n):
    """n = 1..6, three envs with different episode ends: loss target == Eqs. 17–18 loops."""
    events = {(0, 2): TERM, (0, 7): TRUNC, (1, 5): TIMEOUT, (2, 0): TRUNC, (2, 3): TERM}
    batch = _rollout(3, 12, events)
    targets = _targets(loss, _extend_all(n, [batch], 3))
    assert len(targets) == 3 * (12 - n)
    for env in range(3):
        ref = _reference(batch, env, n)
        for t in range(12 - n):
            assert targets[(env, t)] == pytest.approx(ref[t], rel=1e-6), (env, t)


def test_parallel_envs_with_different_boundaries(loss):
    """Three envs, n = 3: each env's windows are cut by its own episode ends only."""
    batch = _rollout(3, 5, {(0, 1): TERM, (1, 0): TRUNC, (2, 2): TIMEOUT})
    targets = _targets(loss, _extend_all(3, [batch], 3))
    assert targets == {
        (0, 0): 1 + 5,
        (0, 1): 10,
        (1, 0): 1 - 0.5 * 64,
        (1, 1): 10 + 50 + 250 - 0.125 * 256,
        (2, 0): 1 + 5 + 25,
        (2, 1): 10 + 50,
    }


@pytest.mark.parametrize("split", [[4], [3, 5], [1, 2, 3, 4, 5, 6, 7]])
def test_windows_span_consecutive_collector_batches(loss, split):
    """Extending in chunks stores exactly what one extend of the whole rollout stores."""
    batch = _rollout(2, 8, {(0, 4): TERM, (1, 3): TRUNC})
    chunks = [batch[:, a:b] for a, b in zip([0, *split], [*split, 8], strict=True)]
    whole = _targets(loss, _extend_all(3, [batch], 2))
    chunked = _targets(loss, _extend_all(3, chunks, 2))
    assert chunked == whole
    assert len(whole) == 2 * (8 - 3)
    # window 2..4 of env 0 straddles the first split of [4] and ends in a termination
    assert whole[(0, 2)] == 100 + 500 + 2500
    assert whole[(1, 2)] == 100 + 500 - 0.25 * 256


def test_missing_terminal_key_is_an_error():
    """A batch without ("next", "terminal") is refused (the loss would fall back to done)."""
    batch = _rollout(1, 6, {}).exclude(("next", "terminal"))
    with pytest.raises(KeyError, match="terminal"):
        make_nstep_transform(3, GAMMA).inv(batch)


def test_time_major_batch_is_an_error():
    """A [T, num_envs] batch (time first) is refused instead of mixing envs into windows."""
    rb = make_replay_buffer(100, 4, 3, GAMMA, num_envs=2)
    with pytest.raises(ValueError, match="time last"):
        rb.extend(_rollout(2, 6, {}).transpose(0, 1).contiguous())


def test_torchrl_default_done_keys_bootstrap_through_termination():
    """Pitfall pin: default done_keys keep `terminated` at the window start (wrong target).

    If this fails after a TorchRL upgrade, the default behaviour changed: re-check SPEC §5.
    """
    batch = _rollout(1, 6, {(0, 2): TERM})
    naive = MultiStepTransform(4, GAMMA).inv(batch).reshape(-1)
    first = naive[0]
    assert first["steps_to_next_obs"].item() == 3  # the window is cut at the termination ...
    assert first["next", "observation"].item() == -192.0
    assert not first["next", "terminated"].item()  # ... but the flag is read at its start,
    assert first["next", "terminal"].item()  # while non-default keys are gathered at its end
    y = compute_td_target(_loss(terminal_key="terminated"), naive)
    assert y[0].item() == 31 - 0.125 * 192  # bootstrapped through the termination


def test_fixed_done_keys_read_terminal_flags_at_window_end(loss):
    """Our transform (done_keys=["done"]) reads every flag at the window end: no bootstrap."""
    batch = _rollout(1, 6, {(0, 2): TERM})
    fixed = make_nstep_transform(4, GAMMA).inv(batch)
    assert fixed["next", "terminated"][0].item() and fixed["next", "terminal"][0].item()
    assert not fixed["next", "done"][0].item()  # done stays at the window start
    assert compute_td_target(loss, fixed)[0].item() == 31
    y_terminated = compute_td_target(_loss(terminal_key="terminated"), fixed)
    assert y_terminated[0].item() == 31


def test_sampling_is_seeded():
    """Two buffers with the same seed sample the same transitions."""
    batch = _rollout(2, 10, {(0, 4): TERM})
    samples = []
    for _ in range(2):
        rb = make_replay_buffer(100, 8, 2, GAMMA, 2, seed=7)
        rb.extend(batch)
        samples.append(rb.sample()["index"])
    assert torch.equal(samples[0], samples[1])


def _transitions(n: int) -> TensorDict:
    """``n`` distinct transitions with the keys the update reads (values arbitrary)."""
    g = torch.Generator().manual_seed(5)
    return TensorDict(
        {
            "observation": torch.rand(n, 12, generator=g),
            "action": torch.rand(n, 4, generator=g),
            "steps_to_next_obs": torch.full((n, 1), 3),
            "next": {
                "observation": torch.rand(n, 12, generator=g),
                "reward": torch.rand(n, 1, generator=g),
                "terminal": torch.rand(n, 1, generator=g) < 0.5,
            },
        },
        batch_size=[n],
    )


def test_augment_mirrors_states_and_actions_and_keeps_the_rest():
    """prob=1 mirrors s, a and s' of every row; reward, k and flags stay; prob=0 is the identity."""
    from deepsea_rl.td3_parts import mirror_action, mirror_observation

    td = _transitions(6)
    same = augment_by_symmetry(td.clone())
    assert (same == td).all()
    out = augment_by_symmetry(td.clone(), mirror=1.0)
    assert torch.equal(out["observation"], mirror_observation(td["observation"]))
    assert torch.equal(out["next", "observation"], mirror_observation(td["next", "observation"]))
    assert torch.equal(out["action"], mirror_action(td["action"]))
    for key in (("next", "reward"), ("next", "terminal"), "steps_to_next_obs"):
        assert torch.equal(out[key], td[key])


def test_augment_picks_whole_rows_with_the_given_probability_and_seed():
    """Each row is either untouched or fully mirrored; ~prob of them mirrored; seeded."""
    from deepsea_rl.td3_parts import mirror_action

    td = _transitions(4000)
    outs = [
        augment_by_symmetry(td.clone(), 0.3, 0.0, torch.Generator().manual_seed(1))
        for _ in range(2)
    ]
    assert (outs[0] == outs[1]).all()
    moved = (outs[0]["action"] != td["action"]).any(-1)
    assert torch.equal(outs[0]["action"][moved], mirror_action(td["action"][moved]))
    assert torch.equal(
        (outs[0]["observation"] != td["observation"]).any(-1), moved
    )  # the same rows for s, s' and a
    assert torch.equal((outs[0]["next", "observation"] != td["next", "observation"]).any(-1), moved)
    assert 0.27 < moved.float().mean().item() < 0.33


def test_augment_swaps_front_and_rear_tracks_and_composes_with_the_mirror():
    """swap=1: slips and commands L1<->L2, R1<->R2, the rest kept; both maps at once = composed."""
    td = _transitions(5)
    out = augment_by_symmetry(td.clone(), swap=1.0)
    obs, act = td["observation"], td["action"]
    assert torch.equal(out["observation"][:, :8], obs[:, :8])
    assert torch.equal(out["observation"][:, 8:], obs[:, [9, 8, 11, 10]])
    assert torch.equal(
        out["next", "observation"][:, 8:], td["next", "observation"][:, [9, 8, 11, 10]]
    )
    assert torch.equal(out["action"], act[:, [1, 0, 3, 2]])
    both = augment_by_symmetry(td.clone(), mirror=1.0, swap=1.0)
    assert torch.equal(both["action"], act[:, [3, 2, 1, 0]])
    assert torch.equal(both["observation"][:, 8:], obs[:, [11, 10, 9, 8]])


def test_augment_with_obstacle_free_scope_mirrors_only_rows_without_a_detected_obstacle():
    """mirror_scope=obstacle_free: rows whose D_RO reads the detection radius are mirrored, the
    others kept; the track swap ignores the scope; an unknown scope is refused."""
    from deepsea_rl.td3_parts import mirror_action

    td = _transitions(6)
    td["observation"][:, 1] = torch.tensor([1.0, 0.2, 1.0, 0.9, 1.0, -0.5])
    out = augment_by_symmetry(td.clone(), mirror=1.0, mirror_scope="obstacle_free")
    free = torch.tensor([True, False, True, False, True, False])
    assert torch.equal(out["action"][free], mirror_action(td["action"][free]))
    assert torch.equal(out["action"][~free], td["action"][~free])
    assert torch.equal(out["observation"][~free], td["observation"][~free])
    swapped = augment_by_symmetry(td.clone(), swap=1.0, mirror_scope="obstacle_free")
    assert torch.equal(swapped["action"], td["action"][:, [1, 0, 3, 2]])
    with pytest.raises(ValueError, match="mirror_scope must be one of .* got 'left'"):
        augment_by_symmetry(td.clone(), mirror=1.0, mirror_scope="left")
