"""Exported actor (torch.export .pt2 and TorchScript .ts) loads back and matches the module."""

from __future__ import annotations

import pytest
import torch

from deepsea_rl.agent import make_actor
from deepsea_rl.checkpoint import actor_payload, load_actor, save_checkpoint
from deepsea_rl.export import export_actor, load_exported_actor, main

torch.set_num_threads(1)


@pytest.fixture
def actor():
    """A randomly initialised actor with small hidden layers."""
    torch.manual_seed(3)
    return make_actor(hidden=(32, 32)).eval()


@pytest.mark.parametrize("batch", [1, 7, 300])
def test_pt2_and_torchscript_match_module(actor, tmp_path, batch):
    """Both exports give the module's actions for any batch size (dynamic batch dim)."""
    pt2 = export_actor(actor, tmp_path / "actor.pt2", torchscript_path=tmp_path / "actor.ts")
    obs = torch.rand(batch, 12) * 2 - 1
    with torch.no_grad():
        expected = actor.module(obs)
        for path in (pt2, tmp_path / "actor.ts"):
            got = load_exported_actor(path)(obs)
            assert got.shape == (batch, 4)
            torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)


def test_cli_exports_checkpoint_actor(actor, tmp_path):
    """`python -m deepsea_rl.export CKPT OUT.pt2` exports the checkpoint's actor."""
    ckpt = save_checkpoint(actor_payload(actor, [32, 32], {"seed": 0}), tmp_path / "c.pt")
    main([str(ckpt), str(tmp_path / "out.pt2")])
    obs = torch.rand(4, 12) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(
            load_exported_actor(tmp_path / "out.pt2")(obs), load_actor(ckpt).module(obs)
        )


def test_export_rejects_wrong_suffix(actor, tmp_path):
    """A torch.export program must be written as .pt2."""
    with pytest.raises(ValueError, match=r"\.pt2"):
        export_actor(actor, tmp_path / "actor.onnx")
