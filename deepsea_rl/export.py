"""Export the deterministic actor for use outside the Python training code.

:func:`export_actor` writes the actor network (``observation [B, 12] -> action [B, 4]``, batch
size dynamic) as a ``torch.export`` program (``.pt2``, loadable with ``torch.export.load`` from
Python, or AOTInductor/ExecuTorch pipelines) and optionally as TorchScript (``.ts``, loadable
from C++ with ``torch::jit::load``). :func:`load_exported_actor` loads either back as a plain
``nn.Module`` taking and returning tensors.

Command line::

    python -m deepsea_rl.export CHECKPOINT_OR_RUN_DIR OUT.pt2 [--torchscript OUT.ts]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from deepsea_rl.checkpoint import CheckpointError, load_actor, resolve_checkpoint_path

__all__ = ["actor_network", "export_actor", "load_exported_actor"]


def actor_network(actor: TensorDictModule | nn.Module) -> nn.Module:
    """The tensor-in tensor-out network inside a TensorDict actor (itself for a plain module)."""
    module = actor.module if isinstance(actor, TensorDictModule) else actor
    if not isinstance(module, nn.Module):
        raise TypeError(f"expected an actor module, got {type(actor).__name__}")
    return module


def export_actor(
    actor: TensorDictModule | nn.Module,
    path: str | Path,
    obs_dim: int = 12,
    torchscript_path: str | Path | None = None,
) -> Path:
    """Write ``actor`` as a ``torch.export`` program to ``path`` (``.pt2``); returns the path.

    The export is traced on CPU with a dynamic batch dimension. With ``torchscript_path`` it is
    also written as a traced TorchScript module.
    """
    path = Path(path)
    if path.suffix != ".pt2":
        raise ValueError(f"torch.export programs are saved as .pt2, got {str(path)!r}")
    import copy

    net = copy.deepcopy(actor_network(actor)).cpu().eval()
    for p in net.parameters():
        p.requires_grad_(False)
    example = torch.zeros(2, obs_dim)
    batch = torch.export.Dim("batch", min=1)
    program = torch.export.export(net, (example,), dynamic_shapes=({0: batch},))
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.export.save(program, str(path))
    if torchscript_path is not None:
        with torch.no_grad():
            traced = torch.jit.trace(net, example)
        torch.jit.save(traced, str(torchscript_path))
    return path


def load_exported_actor(path: str | Path) -> nn.Module:
    """Load a ``.pt2`` (``torch.export``) or ``.ts`` (TorchScript) actor as an ``nn.Module``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"exported actor {str(path)!r} does not exist")
    if path.suffix == ".pt2":
        return torch.export.load(str(path)).module()
    return torch.jit.load(str(path), map_location="cpu").eval()


def main(argv: list[str] | None = None) -> None:
    """CLI: export the actor of a checkpoint (or a run dir's newest checkpoint)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="checkpoint file or training run directory")
    parser.add_argument("out", help="output .pt2 file")
    parser.add_argument("--torchscript", default=None, help="also write TorchScript here (.ts)")
    args = parser.parse_args(argv)
    try:
        file = resolve_checkpoint_path(args.checkpoint)
        actor = load_actor(file)
    except CheckpointError as err:
        raise SystemExit(f"error: {err}") from None
    out = export_actor(actor, args.out, torchscript_path=args.torchscript)
    print(f"exported the actor of {file} to {out}")


if __name__ == "__main__":
    main()
