"""Export the deterministic actor for use outside the Python training code.

:func:`export_actor` writes the actor network (``observation [B, 12] -> action [B, 4]``, or
``[B, 12 + 2 (k - 1)]`` for an actor trained with ``env.observed_obstacles=k``; batch size
dynamic) as a ``torch.export`` program (``.pt2``, loadable with ``torch.export.load`` from
Python, or AOTInductor/ExecuTorch pipelines) and optionally as TorchScript (``.ts``, loadable
from C++ with ``torch::jit::load``). :func:`load_exported_actor` loads either back as a plain
``nn.Module`` taking and returning tensors.

``torch.export.load`` unpickles some archive members with the full pickle loader, so
:func:`load_exported_actor` first checks (:func:`check_exported_archive`) that every pickled
member of a ``.pt2`` loads with ``torch.load(weights_only=True)`` and that it holds no custom or
opaque objects; ``allow_unsafe=True`` skips that check (**runs any code the file holds**).

Command line::

    python -m deepsea_rl.export CHECKPOINT_OR_RUN_DIR OUT.pt2 [--torchscript OUT.ts]
        [--allow-unsafe]   # UNSAFE: read an old-format checkpoint with the full pickle loader
"""

from __future__ import annotations

import argparse
import io
import json
import zipfile
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from deepsea_rl.checkpoint import CheckpointError, load_actor, resolve_policy_checkpoint

__all__ = ["actor_network", "check_exported_archive", "export_actor", "load_exported_actor"]

#: Small text members of a ``.pt2`` archive (no pickle).
_PT2_TEXT_MEMBERS = (
    "archive_format",
    "archive_version",
    "byteorder",
    "version",
    "serialization_id",
)


def actor_network(actor: TensorDictModule | nn.Module) -> nn.Module:
    """The tensor-in tensor-out network inside a TensorDict actor (itself for a plain module)."""
    module = actor.module if isinstance(actor, TensorDictModule) else actor
    if not isinstance(module, nn.Module):
        raise TypeError(f"expected an actor module, got {type(actor).__name__}")
    return module


def export_actor(
    actor: TensorDictModule | nn.Module,
    path: str | Path,
    obs_dim: int | None = None,
    torchscript_path: str | Path | None = None,
) -> Path:
    """Write ``actor`` as a ``torch.export`` program to ``path`` (``.pt2``); returns the path.

    ``obs_dim``: the observation width; ``None`` takes the first linear layer's input width
    (12, or 12 + 2 (k - 1) for an actor trained with ``env.observed_obstacles = k``).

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
    if obs_dim is None:
        first = next((m for m in net.modules() if isinstance(m, nn.Linear)), None)
        obs_dim = 12 if first is None else first.in_features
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


def _raw_payloads(archive: zipfile.ZipFile, names: list[str], path: Path) -> set[str]:
    """Members that the ``*_config.json`` files of a ``.pt2`` declare as raw tensor bytes."""
    raw: set[str] = set()
    for name in names:
        folder, _, base = name.rpartition("/")
        if not base.endswith("_config.json") or not folder.endswith(("weights", "constants")):
            continue
        try:
            config = json.loads(archive.read(name)).get("config", {})
        except (ValueError, AttributeError):
            raise CheckpointError(
                f"exported program {str(path)!r}: unreadable member {name!r}"
            ) from None
        for fqn, meta in config.items():
            file = str(meta.get("path_name", ""))
            if file.startswith(("custom_obj", "opaque_obj")):
                raise CheckpointError(
                    f"exported program {str(path)!r} holds a pickled custom object ({fqn!r}, "
                    f"{file}); pass allow_unsafe=true only if you trust the file (UNSAFE)"
                )
            if not meta.get("use_pickle", False):
                raw.add(f"{folder}/{file}")
    return raw


def _unsafe_member_reason(data: bytes, exc: Exception) -> str:
    """What a refused archive member needs: the globals its pickle names, else the error."""
    try:
        found = torch.serialization.get_unsafe_globals_in_checkpoint(io.BytesIO(data))
    except Exception:  # not a zip-format torch.save blob
        found = []
    if found:
        return ", ".join(found)
    msg = str(exc)
    if "GLOBAL " in msg:
        return msg.split("GLOBAL ", 1)[1].split(" ", 1)[0]
    return msg.splitlines()[0][:120] if msg else type(exc).__name__


def check_exported_archive(path: str | Path) -> None:
    """Refuse a ``.pt2`` whose pickled members need more than ``weights_only=True`` loading.

    ``torch.export.load`` falls back to the full pickle loader for some members (sample inputs,
    pickled weights and constants) and unpickles custom objects; this check loads every member
    that is neither JSON, a small text field nor a raw tensor payload with
    ``torch.load(weights_only=True)`` first. Raises :class:`CheckpointError` naming the file
    and the member.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            names = [n for n in archive.namelist() if not n.endswith("/")]
            raw = _raw_payloads(archive, names, path)
            for name in names:
                base = name.rpartition("/")[2]
                if name in raw or base.endswith(".json") or base in _PT2_TEXT_MEMBERS:
                    continue
                data = archive.read(name)
                if not data:
                    continue
                try:
                    torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
                except Exception as exc:
                    why = _unsafe_member_reason(data, exc)
                    raise CheckpointError(
                        f"exported program {str(path)!r}: member {name!r} does not load with "
                        f"weights_only=True ({why}); pass allow_unsafe=true only if you trust "
                        "the file (UNSAFE: runs any code it holds)"
                    ) from None
    except (zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(
            f"exported program {str(path)!r} is not a readable .pt2 archive "
            f"({type(exc).__name__}; truncated?)"
        ) from None


def load_exported_actor(path: str | Path, allow_unsafe: bool = False) -> nn.Module:
    """Load a ``.pt2`` (``torch.export``) or ``.ts`` (TorchScript) actor as an ``nn.Module``.

    A ``.pt2`` is checked with :func:`check_exported_archive` first unless ``allow_unsafe``.
    The module returned for a ``.pt2`` refuses ``train()`` / ``eval()`` (its graph is fixed).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"exported actor {str(path)!r} does not exist")
    if path.suffix == ".pt2":
        if not allow_unsafe:
            check_exported_archive(path)
        return torch.export.load(str(path)).module()
    return torch.jit.load(str(path), map_location="cpu").eval()


def main(argv: list[str] | None = None) -> None:
    """CLI: export the actor of a checkpoint (or a run dir's newest checkpoint)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="checkpoint file or training run directory")
    parser.add_argument("out", help="output .pt2 file")
    parser.add_argument("--torchscript", default=None, help="also write TorchScript here (.ts)")
    parser.add_argument(
        "--allow-unsafe",
        action="store_true",
        help="UNSAFE: read an old-format checkpoint with the full pickle loader (runs any code "
        "the file holds; only for files from a source you trust)",
    )
    args = parser.parse_args(argv)
    try:
        file = resolve_policy_checkpoint(args.checkpoint)
        actor = load_actor(file, allow_unsafe=args.allow_unsafe)
    except CheckpointError as err:
        raise SystemExit(f"error: {err}") from None
    out = export_actor(actor, args.out, torchscript_path=args.torchscript)
    print(f"exported the actor of {file} to {out}")


if __name__ == "__main__":
    main()
