"""Checkpoint format shared by training (writer) and evaluation (reader).

A checkpoint is a ``torch.save`` dict with at least:

- ``format``: ``"deepsea_rl.checkpoint/1"``
- ``actor``: the actor's ``state_dict``
- ``actor_spec``: ``{"obs_dim": 12, "action_dim": 4, "hidden": [256, 256]}``
- ``config``: the resolved run configuration (plain dict)

Training adds its full state (critics, targets, optimizers, counters, RNG, replay buffer path)
under further keys; :func:`load_actor` only needs the ones above.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule

from deepsea_rl.agent import make_actor

__all__ = ["FORMAT", "CheckpointError", "actor_payload", "load_checkpoint", "load_actor"]

FORMAT = "deepsea_rl.checkpoint/1"
REQUIRED = ("format", "actor", "actor_spec", "config")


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
