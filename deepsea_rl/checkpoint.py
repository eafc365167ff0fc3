"""Checkpoint format shared by training (writer) and evaluation (reader).

A checkpoint is a ``torch.save`` dict with at least:

- ``format``: ``"deepsea_rl.checkpoint/1"``
- ``actor``: the actor's ``state_dict``
- ``actor_spec``: ``{"obs_dim": 12, "action_dim": 4, "hidden": [256, 256]}``
- ``config``: the resolved run configuration (plain dict)

Training (:mod:`deepsea_rl.training`) adds top-level ``frames``, ``updates``, ``episodes`` (ints)
and, in a full (resumable) checkpoint, ``training``: a dict with

- ``loss``: the TD3 loss ``state_dict`` (actor, twin critics, target actor, target critics);
- ``actor_optimizer`` / ``critic_optimizer``: Adam ``state_dict``s;
- ``exploration``: the exploration-noise module ``state_dict`` (its env-step counter);
- ``counters``: ``frames``, ``updates``, ``episodes``, ``batches``, ``update_debt``,
  ``train_seconds``;
- ``rng``: ``torch`` (CPU generator state), ``env`` (the env's ``torch.Generator``), ``buffer``
  (the replay sampler's generator), ``cuda`` (when used);
- ``replay_buffer``: the replay buffer's ``state_dict`` (storage included) or ``None``;
- ``episodes``: completed-episode summaries (dict of 1-D tensors);
- ``critic_spec``: ``{"hidden": [...]}``.

:func:`load_actor` only needs the four required keys, so evaluation reads any of them.
:func:`save_checkpoint` writes atomically; :func:`resolve_checkpoint_path` accepts a file or a
run directory; :func:`load_training_checkpoint` also checks the ``training`` part.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule

from deepsea_rl.agent import make_actor

__all__ = [
    "FORMAT",
    "TRAINING_KEYS",
    "CheckpointError",
    "actor_payload",
    "check_config_compatible",
    "load_actor",
    "load_checkpoint",
    "load_training_checkpoint",
    "resolve_checkpoint_path",
    "save_checkpoint",
]

FORMAT = "deepsea_rl.checkpoint/1"
REQUIRED = ("format", "actor", "actor_spec", "config")
#: Keys of ``checkpoint["training"]`` that resuming needs.
TRAINING_KEYS = (
    "loss",
    "actor_optimizer",
    "critic_optimizer",
    "exploration",
    "counters",
    "rng",
    "replay_buffer",
    "episodes",
)
#: Checkpoint names looked for inside a run directory, newest wins.
RUN_DIR_CANDIDATES = ("checkpoints/final.pt", "checkpoints/last.pt", "final.pt", "last.pt")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, of another format or incompatible."""


def actor_payload(
    actor: TensorDictModule,
    hidden: list[int] | tuple[int, ...],
    config: dict,
    obs_dim: int = 12,
    action_dim: int = 4,
) -> dict[str, Any]:
    """The minimal checkpoint dict for ``actor`` (extend it with training state)."""
    return {
        "format": FORMAT,
        "actor": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        "actor_spec": {"obs_dim": obs_dim, "action_dim": action_dim, "hidden": list(hidden)},
        "config": config,
    }


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load and validate a checkpoint dict; raise :class:`CheckpointError` naming the problem."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist or is not a file")
    try:
        data = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # torch raises many types for corrupt files
        raise CheckpointError(
            f"checkpoint {str(path)!r} could not be read ({type(exc).__name__}: "
            f"{exc}); is it a deepsea_rl checkpoint?"
        ) from None
    if not isinstance(data, dict):
        raise CheckpointError(
            f"checkpoint {str(path)!r} holds a {type(data).__name__}, "
            "not a deepsea_rl checkpoint dict"
        )
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(
            f"checkpoint {str(path)!r} lacks {missing}; not a deepsea_rl checkpoint"
        )
    if data["format"] != FORMAT:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format {data['format']!r}, expected {FORMAT!r}"
        )
    return data


def load_actor(path: str | Path, map_location: str | torch.device = "cpu") -> TensorDictModule:
    """Rebuild the deterministic actor of a checkpoint (``observation -> action``), in eval mode."""
    data = load_checkpoint(path, map_location)
    spec = data["actor_spec"]
    if spec.get("obs_dim") != 12 or spec.get("action_dim") != 4:
        raise CheckpointError(
            f"checkpoint {str(path)!r} actor has obs_dim={spec.get('obs_dim')} "
            f"action_dim={spec.get('action_dim')}; this env needs 12 and 4"
        )
    actor = make_actor(spec["obs_dim"], spec["action_dim"], tuple(spec["hidden"]))
    try:
        actor.load_state_dict(data["actor"])
    except RuntimeError as exc:
        raise CheckpointError(
            f"checkpoint {str(path)!r} actor weights do not match its actor_spec {spec}: {exc}"
        ) from None
    return actor.eval()


def save_checkpoint(payload: Mapping[str, Any], path: str | Path) -> Path:
    """``torch.save`` ``payload`` to ``path`` atomically (temp file + rename); returns the path."""
    path = Path(path)
    missing = [k for k in REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        torch.save(dict(payload), tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def resolve_checkpoint_path(path: str | Path) -> Path:
    """A checkpoint file, or the newest of ``checkpoints/{final,last}.pt`` in a run directory."""
    path = Path(path).expanduser()
    if path.is_file():
        return path
    if path.is_dir():
        found = [path / c for c in RUN_DIR_CANDIDATES if (path / c).is_file()]
        if not found:
            raise CheckpointError(
                f"run directory {str(path)!r} holds no checkpoint (looked for "
                f"{', '.join(RUN_DIR_CANDIDATES)})"
            )
        return max(found, key=lambda p: p.stat().st_mtime_ns)
    raise CheckpointError(f"checkpoint {str(path)!r} does not exist (neither a file nor a run dir)")


def load_training_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[Path, dict[str, Any]]:
    """``(file, data)`` of a resumable checkpoint (file or run dir); ``CheckpointError`` if not."""
    file = resolve_checkpoint_path(path)
    data = load_checkpoint(file, map_location)
    training = data.get("training")
    if not isinstance(training, dict):
        raise CheckpointError(
            f"checkpoint {str(file)!r} holds only an actor (no training state); it can be "
            "evaluated but not resumed"
        )
    missing = [k for k in TRAINING_KEYS if k not in training]
    if missing:
        raise CheckpointError(
            f"checkpoint {str(file)!r} training state lacks {missing}; cannot resume from it"
        )
    return file, data


def _flat(config: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(config, Mapping):
        out: dict[str, Any] = {}
        for k, v in config.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    if isinstance(config, (list, tuple)):
        return {prefix[:-1]: list(config)}
    return {prefix[:-1]: config}


def check_config_compatible(
    saved: Mapping[str, Any], current: Mapping[str, Any], keys: tuple[str, ...], path: str | Path
) -> None:
    """Raise :class:`CheckpointError` listing every dotted key in ``keys`` that differs.

    ``saved`` / ``current`` are plain nested config dicts; a key missing from one side counts as
    a difference.
    """
    a, b = _flat(saved), _flat(current)
    diffs = []
    for key in keys:
        sub_a = {k: v for k, v in a.items() if k == key or k.startswith(key + ".")}
        sub_b = {k: v for k, v in b.items() if k == key or k.startswith(key + ".")}
        for k in sorted(set(sub_a) | set(sub_b)):
            if sub_a.get(k, "<missing>") != sub_b.get(k, "<missing>"):
                diffs.append(
                    f"{k}: checkpoint {sub_a.get(k, '<missing>')!r} != config "
                    f"{sub_b.get(k, '<missing>')!r}"
                )
    if diffs:
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not match this run's config ("
            + "; ".join(diffs)
            + "); resume with the same overrides as the original run"
        )
