"""Prioritized experience replay (``algo.per_alpha > 0``): the sampler, the buffer and the loop.

Hand-computed expectations of Schaul et al. (2016) with TorchRL's conventions: stored value
``(p + eps)^alpha``, new rows at the largest priority seen, weights ``(P_i / P_min)^-beta``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict
from tiny import TINY_AGENT

from deepsea_rl.replay import (
    PrioritySampler,
    is_prioritized,
    make_replay_buffer,
    sample_fields,
    set_priority_beta,
    update_priorities,
)
from deepsea_rl.train_config import AlgoConfig

CONF = Path(__file__).resolve().parent.parent / "conf"
ALPHA = 0.5


def _collector_batch(num_envs: int = 2, steps: int = 10, seed: int = 0) -> TensorDict:
    """A ``[num_envs, steps]`` collector batch with no episode end."""
    g = torch.Generator().manual_seed(seed)
    shape = (num_envs, steps)
    flag = torch.zeros(*shape, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": torch.randn(*shape, 12, generator=g),
            "action": torch.randn(*shape, 4, generator=g),
            "next": {
                "observation": torch.randn(*shape, 12, generator=g),
                "reward": torch.randn(*shape, 1, generator=g),
                "done": flag,
                "terminated": flag.clone(),
                "truncated": flag.clone(),
                "terminal": flag.clone(),
            },
        },
        batch_size=shape,
    )


def _buffer(alpha: float = ALPHA, beta: float = 1.0, seed: int = 3):
    """A prioritized buffer (n = 1) holding 18 rows (each env's last step waits for the next
    batch, as the n-step transform holds it back)."""
    rb = make_replay_buffer(100, 8, 1, 0.9, num_envs=2, seed=seed, per_alpha=alpha, per_beta=beta)
    rb.extend(_collector_batch())
    return rb


def test_zero_alpha_is_the_uniform_buffer():
    """per_alpha = 0 (the default) builds the uniform buffer of Table 4."""
    rb = make_replay_buffer(100, 8, 1, 0.9, num_envs=2, seed=3)
    assert not is_prioritized(rb)
    assert is_prioritized(_buffer())


def test_new_rows_get_the_largest_priority_seen():
    """Rows start at (1 + eps)^alpha; after a priority of 9 new rows get (9 + eps)^alpha = 3."""
    rb = _buffer()
    values = rb._sampler._values
    assert len(rb) == 18
    torch.testing.assert_close(values[:18], torch.ones(18))
    assert torch.equal(values[18:], torch.zeros(82))
    rb.update_priority(torch.tensor([0, 1]), torch.tensor([9.0, 4.0]))
    torch.testing.assert_close(values[:2], torch.tensor([3.0, 2.0]))
    rb.extend(_collector_batch(seed=1))
    assert len(rb) == 38
    torch.testing.assert_close(values[18:38], torch.full((20,), 3.0))


def test_weights_are_hand_computed():
    """Stored values 1, 2, 3 (p = 1, 4, 9, alpha = 0.5), beta = 1: weights 1, 1/2, 1/3."""
    rb = _buffer()
    rb.update_priority(torch.arange(18), torch.ones(18))
    rb.update_priority(torch.tensor([4, 7]), torch.tensor([4.0, 9.0]))
    batch = sample_fields(rb, 4000)
    w = {1.0: 1.0, 2.0: 0.5, 3.0: 1 / 3}
    values = rb._sampler._values[batch["index"]]
    expected = torch.tensor([w[round(float(v), 4)] for v in values])
    torch.testing.assert_close(batch["priority_weight"], expected)


def test_sampling_frequency_follows_the_priorities():
    """P(row) = value / sum: rows 4 and 7 (values 2, 3 among 16 ones) at 2/21 and 3/21."""
    rb = _buffer()
    rb.update_priority(torch.arange(18), torch.ones(18))
    rb.update_priority(torch.tensor([4, 7]), torch.tensor([4.0, 9.0]))
    index = sample_fields(rb, 42000)["index"]
    counts = torch.bincount(index, minlength=18).double() / index.numel()
    assert counts.numel() == 18  # only stored rows are drawn
    assert abs(counts[4] - 2 / 21) < 0.006 and abs(counts[7] - 3 / 21) < 0.006
    assert abs(counts[0] - 1 / 21) < 0.004


def test_beta_zero_gives_unit_weights_and_beta_is_settable():
    """beta = 0: every weight is 1 (no correction); set_priority_beta refuses beta > 1."""
    rb = _buffer()
    rb.update_priority(torch.tensor([2]), torch.tensor([100.0]))
    set_priority_beta(rb, 0.0)
    assert torch.equal(sample_fields(rb, 64)["priority_weight"], torch.ones(64))
    with pytest.raises(ValueError, match="beta must be in"):
        set_priority_beta(rb, 1.5)


def test_update_priorities_reads_td_error_and_index():
    """``update_priorities`` writes ``batch["td_error"]`` to the sampled rows."""
    rb = _buffer()
    batch = sample_fields(rb, 8)
    batch.set("td_error", torch.full((8,), 16.0))
    update_priorities(rb, batch)
    torch.testing.assert_close(rb._sampler._values[batch["index"]], torch.full((8,), 4.0))


def test_same_seed_same_draws_and_state_round_trip():
    """The buffer's generator makes draws repeatable; ``state_dict`` restores the priorities."""
    a, b = _buffer(seed=5), _buffer(seed=5)
    for rb in (a, b):
        rb.update_priority(torch.arange(18), torch.arange(18.0))
    assert torch.equal(sample_fields(a, 32)["index"], sample_fields(b, 32)["index"])
    c = make_replay_buffer(100, 8, 1, 0.9, num_envs=2, seed=9, per_alpha=ALPHA)
    c.load_state_dict(a.state_dict())
    assert torch.equal(c._sampler._values, a._sampler._values)
    assert torch.equal(sample_fields(a, 32)["index"], sample_fields(c, 32)["index"])


def test_bad_priorities_and_settings_are_refused():
    """Negative / non-finite priorities and out-of-range alpha, beta name the bad value."""
    rb = _buffer()
    with pytest.raises(ValueError, match="finite and >= 0"):
        rb.update_priority(torch.tensor([0]), torch.tensor([-1.0]))
    with pytest.raises(ValueError, match="finite and >= 0"):
        rb.update_priority(torch.tensor([0]), torch.tensor([float("nan")]))
    with pytest.raises(ValueError, match="per_alpha and per_beta"):
        make_replay_buffer(100, 8, 1, 0.9, num_envs=2, per_alpha=1.5)
    with pytest.raises(ValueError, match="alpha in"):
        PrioritySampler(10, alpha=0.0, beta=0.4)


@pytest.mark.parametrize(
    ("key", "value"),
    [("per_alpha", -0.1), ("per_alpha", 2), ("per_beta", 1.2), ("per_beta_final", "x")],
)
def test_config_refuses_bad_per_settings(key, value):
    """``algo.per_*`` outside [0, 1] is a ValueError that names the key and the value."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config")
    algo = OmegaConf.to_container(cfg.algo, resolve=True)
    algo[key] = value
    with pytest.raises(ValueError, match=rf"algo\.{key} must be .* got {value!r}"):
        AlgoConfig.from_mapping(algo)


def _tiny_run(tmp_path: Path, name: str, *extra: str):
    from deepsea_rl.checkpoint import load_checkpoint
    from deepsea_rl.logging_utils import read_scalars
    from deepsea_rl.training import train

    over = [
        *TINY_AGENT,
        "algo.warmup_frames=64",
        "train.frames=192",
        "train.log_every_frames=64",
        "train.progress=false",
        "train.export=false",
        "train.validate_every_frames=0",
        *extra,
    ]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=over)
    train(cfg, run_dir=tmp_path / name)
    scalars = {
        k: v
        for k, v in read_scalars(tmp_path / name).items()
        if not k.startswith(("time/", "perf/")) and not k.endswith("wall_s")
    }
    return scalars, load_checkpoint(tmp_path / name / "checkpoints" / "final.pt")


def test_tiny_prioritized_run_is_deterministic_and_writes_priorities(tmp_path):
    """Two runs of one seed with per_alpha = 0.6 agree; the priorities left the start value."""
    per = ("algo.per_alpha=0.6", "algo.per_beta=0.4")
    s1, c1 = _tiny_run(tmp_path, "a", *per)
    s2, c2 = _tiny_run(tmp_path, "b", *per)
    assert s1 and s1 == s2
    for k, v in c1["training"]["loss"].items():
        assert torch.equal(v, c2["training"]["loss"][k]), k
    values = c1["training"]["replay_buffer"]["_sampler"]["values"]
    n = int((values > 0).sum())
    assert n > 0 and values[:n].unique().numel() > 10  # updated rows differ from the new ones
    s_uniform, _ = _tiny_run(tmp_path, "u")
    assert s_uniform["loss/qvalue"] != s1["loss/qvalue"]


def test_prioritized_run_anneals_beta_to_its_final_value(tmp_path):
    """β goes linearly from per_beta to per_beta_final over train.frames (1.0 at the end)."""
    _, ckpt = _tiny_run(tmp_path, "a", "algo.per_alpha=0.6", "algo.per_beta=0.2")
    beta = ckpt["training"]["replay_buffer"]["_sampler"]["beta"]
    assert beta == pytest.approx(1.0)


def test_sampler_dumps_and_loads_its_priorities(tmp_path):
    """``dumps`` / ``loads`` (TorchRL's on-disk buffer format) keep priorities, max and beta."""
    rb = _buffer()
    rb.update_priority(torch.arange(18), torch.arange(18.0))
    set_priority_beta(rb, 0.7)
    rb._sampler.dumps(str(tmp_path))
    other = PrioritySampler(100, alpha=0.2, beta=0.1)
    other.loads(str(tmp_path))
    assert torch.equal(other._values, rb._sampler._values)
    assert (other.alpha, other.beta, other._max_priority) == (ALPHA, 0.7, 17.0)
