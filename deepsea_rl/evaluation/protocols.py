"""The fixed test sets of SPEC §6 and running a protocol on a policy.

Each protocol draws a fixed test set of layouts from a generator seeded with a stable hash of
``(seed, protocol)`` (so selecting a subset of protocols changes nothing) and seeds the env
noise from it too; :func:`run_protocol` plays it as one batch (:mod:`.episodes`) and summarises
it (:mod:`.summary`) into a :class:`ProtocolResult`.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn

from deepsea_rl.evaluation import metrics as M
from deepsea_rl.evaluation.episodes import chunked_rollout
from deepsea_rl.evaluation.settings import (
    PATH_PROTOCOLS,
    PROTOCOLS,
    EvalSettings,
    EvaluationError,
    parse_protocols,
)
from deepsea_rl.evaluation.summary import repeat_summary, summarise, trial_metrics
from deepsea_rl.scenarios import (
    Layout,
    path_layouts,
    sample_directional_layouts,
    sample_layouts,
)

__all__ = [
    "ProtocolResult",
    "protocol_seed",
    "protocol_layouts",
    "reference_path",
    "run_protocol",
    "evaluate",
    "load_rollout",
]


@dataclass
class ProtocolResult:
    """One protocol's outcome.

    ``steps``: TensorDict ``[B, T]`` of per-step records (``valid`` marks the trial's steps);
    ``layout``: the :class:`Layout` ``[B]`` played; ``trials``: per-trial columns (numpy, ``[B]``);
    ``summary``: JSON-able metrics; ``wall_time_s``: rollout + metrics time.
    """

    name: str
    layout: Layout
    steps: TensorDict
    trials: dict[str, np.ndarray]
    summary: dict[str, Any]
    wall_time_s: float

    def as_tensordict(self) -> TensorDict:
        """``{"steps": [B, T], "layout": [B], "trial": [B]}`` (what ``rollouts/<name>/`` holds)."""
        b = self.layout.batch_size[0]
        trial = {}
        for key, col in self.trials.items():
            if col.dtype.kind in "biuf":
                trial[key] = torch.as_tensor(col)
        return TensorDict(
            {
                "steps": self.steps,
                "layout": self.layout.to_tensordict(),
                "trial": TensorDict(trial, batch_size=[b]),
            },
            batch_size=[b],
        )

    def save(self, directory: str | Path) -> Path:
        """Write :meth:`as_tensordict` as a memory-mapped TensorDict under ``directory``."""
        directory = Path(directory)
        directory.parent.mkdir(parents=True, exist_ok=True)
        self.as_tensordict().memmap_(prefix=str(directory))
        return directory


def protocol_seed(seed: int, name: str) -> int:
    """Stable 31-bit seed of protocol ``name`` under evaluation ``seed``."""
    digest = hashlib.sha256(f"deepsea_rl.evaluation:{int(seed)}:{name}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def _generator(seed: int, name: str) -> torch.Generator:
    return torch.Generator(device="cpu").manual_seed(protocol_seed(seed, name))


def protocol_layouts(name: str, settings: EvalSettings) -> Layout:
    """The fixed test set of protocol ``name`` (CPU; deterministic in ``seed`` and ``trials``)."""
    s, cfg = settings, settings.env
    if name in PATH_PROTOCOLS:
        return path_layouts(
            name,
            s.trials,
            _generator(s.seed, name),
            steps_per_100m=s.steps_per_100m,
            position_jitter=s.position_jitter,
            heading_jitter_deg=s.heading_jitter_deg,
        )
    if name == "obstacles":
        return sample_layouts(
            "ope", s.trials, _generator(s.seed, name), cfg.scenarios, cfg.robot, cfg.max_steps
        )
    if name == "multidir":
        dirs = torch.tensor(s.directions_deg, dtype=torch.float32)
        bearing = dirs.repeat_interleave(s.trials)
        return sample_directional_layouts(
            bearing,
            len(s.directions_deg) * s.trials,
            _generator(s.seed, name),
            cfg.scenarios,
            cfg.robot,
            cfg.max_steps,
            position_jitter=s.position_jitter,
            heading_jitter_deg=s.heading_jitter_deg,
        )
    if name == "repeat":
        first = protocol_layouts("obstacles", settings)[:1]
        return torch.cat([first] * s.repeat_runs)
    raise EvaluationError(f"unknown protocol {name!r}; choose from {list(PROTOCOLS)}")


def reference_path(name: str) -> torch.Tensor:
    """Reference polyline (m) of a path protocol (the dense S curves, not the 10 m chords)."""
    if name == "straight":
        return M.straight_path()
    if name in PATH_PROTOCOLS:
        return M.dense_reference(name)
    raise EvaluationError(
        f"protocol {name!r} has no reference path; choose from {list(PATH_PROTOCOLS)}"
    )


def _check_observation_width(policy: nn.Module, settings: EvalSettings) -> None:
    """A loaded policy that says how many obstacles it observes (``policy_info`` key
    ``observed_obstacles``, from its checkpoint) must match ``settings.env.observed_obstacles``."""
    info = getattr(policy, "policy_info", None) or {}
    wanted = info.get("observed_obstacles") if isinstance(info, dict) else None
    if isinstance(wanted, int) and wanted != settings.env.observed_obstacles:
        raise EvaluationError(
            f"the policy observes {wanted} obstacle(s) but settings.env.observed_obstacles="
            f"{settings.env.observed_obstacles}; build the settings with "
            f"EvalSettings(env=EnvConfig(observed_obstacles={wanted}))"
        )


def run_protocol(
    name: str,
    policy: nn.Module,
    settings: EvalSettings | None = None,
    progress_factory: Callable[[str, int, int], Callable[[int, int], None]] | None = None,
) -> ProtocolResult:
    """Run protocol ``name`` on ``policy``; see the module docstring.

    ``progress_factory(name, n_envs, max_steps)`` may return a ``progress(step, n_alive)``
    callback for the rollout.
    """
    settings = settings or EvalSettings()
    if name not in PROTOCOLS:
        raise EvaluationError(f"unknown protocol {name!r}; choose from {list(PROTOCOLS)}")
    _check_observation_width(policy, settings)
    t0 = time.perf_counter()
    layout = protocol_layouts(name, settings)
    env_seed = protocol_seed(settings.seed, name) ^ 0x5EED
    progress = None
    if progress_factory is not None:
        progress = progress_factory(name, int(layout.batch_size[0]), int(layout.max_steps.max()))
    steps = chunked_rollout(policy, layout.to(settings.device), settings, env_seed, progress)
    steps = steps.to("cpu")
    reference = reference_path(name) if name in PATH_PROTOCOLS else None
    trials = trial_metrics(steps, layout, reference, settings.env.robot.control_dt)
    if name == "multidir":
        trials = {
            "direction_deg": np.repeat(np.asarray(settings.directions_deg), settings.trials),
            **trials,
        }
    trials = {"trial": np.arange(layout.batch_size[0]), **trials}
    if name == "repeat":
        summary = repeat_summary(steps, trials, settings)
    else:
        summary = summarise(name, trials, settings)
    summary["steps_rolled_out"] = int(steps.batch_size[1])
    wall = time.perf_counter() - t0
    summary["wall_time_s"] = round(wall, 3)
    return ProtocolResult(name, layout, steps, trials, summary, wall)


def evaluate(
    policy: nn.Module,
    protocols: str | Iterable[str] | None = None,
    settings: EvalSettings | None = None,
    progress_factory: Callable[[str, int, int], Callable[[int, int], None]] | None = None,
) -> dict[str, ProtocolResult]:
    """Run several protocols (default: all) -> ``{name: ProtocolResult}`` in the given order.

    A loaded policy that says how many obstacles it observes (``policy_info`` key
    ``observed_obstacles``, from its checkpoint) must match ``settings.env.observed_obstacles``.
    """
    settings = settings or EvalSettings()
    return {  # run_protocol checks the observation width before the first rollout
        name: run_protocol(name, policy, settings, progress_factory)
        for name in parse_protocols(protocols)
    }


def load_rollout(directory: str | Path) -> TensorDict:
    """Load ``rollouts/<protocol>/`` (memory-mapped): ``{"steps", "layout", "trial"}``."""
    directory = Path(directory)
    if not (directory / "meta.json").is_file():
        raise EvaluationError(f"{str(directory)!r} is not a saved rollout TensorDict")
    return TensorDict.load_memmap(str(directory))
