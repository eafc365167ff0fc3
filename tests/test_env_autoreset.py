"""``MiningEnv``'s by-row auto-reset (``fast_autoreset=True``, the default) against TorchRL's.

``step_and_maybe_reset`` (what collectors and ``rollout`` call) resets the finished rows by
row instead of through TorchRL's full-batch ``reset`` and ``where`` merge. It must be the same
thing, bit for bit: the same random draws in the same order and the same values in every key
of both the step output and the next root, with any batch size and env option.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv
from deepsea_rl.scenarios import sample_layouts


def _env(fast: bool, scenario: str = "dte", n: int = 37, **cfg) -> MiningEnv:
    cfg = {"scenario": scenario, "num_envs": n, "max_steps": 30, **cfg}
    return MiningEnv(EnvConfig.from_dict(cfg), seed=3, fast_autoreset=fast)


def _roll(env: MiningEnv, steps: int = 120) -> tuple[TensorDict, TensorDict]:
    """``steps`` random-action ``step_and_maybe_reset`` calls: (step outputs, next roots)."""
    n = env.batch_size[0]
    g = torch.Generator().manual_seed(1)
    td = env.reset()
    outs, roots = [], []
    for _ in range(steps):
        td["action"] = torch.rand(n, 4, generator=g) * 2 - 1
        out, td = env.step_and_maybe_reset(td)
        outs.append(out.clone())
        roots.append(td.clone())
    return torch.stack(outs), torch.stack(roots)


def _assert_same(a: TensorDict, b: TensorDict) -> None:
    keys_a = set(a.keys(include_nested=True, leaves_only=True))
    assert keys_a == set(b.keys(include_nested=True, leaves_only=True))
    for key in keys_a:
        assert torch.equal(a.get(key), b.get(key)), key


@pytest.mark.parametrize(
    ("scenario", "n", "cfg"),
    [
        ("dte", 37, {}),
        ("ope", 64, {}),
        ("roe", 70, {}),
        ("dte", 1, {}),
        ("dte", 33, {"noise": {"enabled": False}, "soil": {"random_resistance": False}}),
        ("dte", 20, {"observed_obstacles": 2, "path_goal_distance": True}),
        ("ope", 16, {"timeout_is_terminal": False}),
    ],
)
def test_by_row_autoreset_equals_torchrl_bit_for_bit(scenario, n, cfg):
    """Step outputs and next roots equal TorchRL's auto-reset in every key, every step."""
    out_fast, root_fast = _roll(_env(True, scenario, n, **cfg))
    out_ref, root_ref = _roll(_env(False, scenario, n, **cfg))
    assert int(out_ref["next", "done"].sum()) >= n  # every env reset at least once
    _assert_same(out_fast, out_ref)
    _assert_same(root_fast, root_ref)


def test_by_row_autoreset_on_a_fixed_layout():
    """With a fixed layout (the evaluation protocols) the reset rows restart it, as TorchRL's."""
    g = torch.Generator().manual_seed(4)
    lay = sample_layouts("ope", 12, g)
    lay.max_steps[:] = torch.randint(3, 20, (12,), generator=g)
    envs = [
        MiningEnv(EnvConfig(num_envs=12), seed=2, fixed_layout=lay, fast_autoreset=fast)
        for fast in (True, False)
    ]
    (out_a, root_a), (out_b, root_b) = (_roll(e, 60) for e in envs)
    _assert_same(out_a, out_b)
    _assert_same(root_a, root_b)


def test_a_reset_row_starts_at_rest():
    """A reset row's root is a fresh episode (step 0, at rest, not done); when every row
    resets, keys the reset does not write (the action) stay, as TorchRL's update keeps them."""
    env = _env(True, "dte", 6, max_steps=2)
    td = env.reset()
    for _ in range(2):
        td["action"] = torch.full((6, 4), 0.5)
        out, td = env.step_and_maybe_reset(td)
    assert bool(out["next", "truncated"].all())  # every row timed out at step 2
    assert (td["step_count"] == 0).all() and (td["speed"] == 0).all()
    assert not td["done"].any() and not td["terminal"].any()
    assert torch.equal(td["pose"], env.layout.start)
    assert torch.equal(td["action"], torch.full((6, 4), 0.5))
    assert not torch.equal(out["next", "observation"], td["observation"])


def test_a_partial_reset_zeroes_the_unwritten_keys_of_its_rows():
    """In a partial reset, the reset rows' action is 0 (TorchRL's ``where`` pads it), the
    others keep theirs."""
    g = torch.Generator().manual_seed(0)
    lay = sample_layouts("ope", 4, g)
    lay.max_steps[:] = torch.tensor([1, 5, 1, 5])
    for fast in (True, False):
        env = MiningEnv(EnvConfig(num_envs=4), seed=0, fixed_layout=lay, fast_autoreset=fast)
        td = env.reset()
        td["action"] = torch.full((4, 4), 0.5)
        _, td = env.step_and_maybe_reset(td)
        assert td["action"][:, 0].tolist() == [0.0, 0.5, 0.0, 0.5], fast
        assert td["step_count"].squeeze(-1).tolist() == [0, 1, 0, 1], fast


def test_the_step_output_is_not_touched_by_the_reset():
    """The reset writes a new root; the step's ``next`` (what the buffer stores) keeps the end."""
    env = _env(True, "dte", 4, max_steps=3)
    td = env.reset()
    for _ in range(3):
        td["action"] = torch.ones(4, 4)
        out, td = env.step_and_maybe_reset(td)
    assert (out["next", "step_count"] == 3).all()
    assert (td["step_count"] == 0).all()


def test_collector_batches_are_the_same_with_either_reset():
    """A Collector batch with auto-resets is identical with TorchRL's reset path."""
    batches = []
    for fast in (True, False):
        torch.manual_seed(0)
        env = _env(fast, "dte", 8, max_steps=15)
        collector = Collector(env, policy=None, frames_per_batch=8 * 40, total_frames=8 * 40)
        batches.append(next(iter(collector)))
        collector.shutdown()
    assert int(batches[0]["next", "done"].sum()) >= 16
    _assert_same(batches[0], batches[1])


def test_fast_autoreset_must_be_a_bool():
    """A non-bool ``fast_autoreset`` is a clear error naming the value."""
    with pytest.raises(ValueError, match="fast_autoreset must be True or False, got 'yes'"):
        MiningEnv(EnvConfig(num_envs=2), fast_autoreset="yes")


def test_collector_batches_label_each_step_with_its_own_episodes_scenario():
    """The ``scenario`` stored for a step is that of the step's episode, also when a later
    reset in the same batch starts another kind of episode in the row (no aliasing)."""
    torch.manual_seed(0)
    env = _env(True, "dte", 8, max_steps=15)
    collector = Collector(env, policy=None, frames_per_batch=8 * 40, total_frames=8 * 40)
    batch = next(iter(collector))
    collector.shutdown()
    scen, nxt = batch["scenario"].squeeze(-1), batch["next", "scenario"].squeeze(-1)
    assert torch.equal(scen, nxt)  # a step never changes its episode's scenario
    first = batch["step_count"].squeeze(-1) == 0
    changes = scen[:, 1:] != scen[:, :-1]
    assert bool((~changes | first[:, 1:]).all())  # the kind changes only at a new episode
    assert bool(changes.any())  # and it does change somewhere (DTE mixes ROE and OPE)
