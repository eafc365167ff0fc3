"""Validation while training: the deterministic actor on a fixed, held-out set of layouts.

The validation set mixes up to five groups in **one** :class:`~deepsea_rl.env.MiningEnv` batch:
ROE and OPE layouts (SPEC §4) and the ``straight``, ``s_path`` and ``s_tight`` test paths
(SPEC §6; ``s_tight`` has 0 rows unless ``train.validation.s_tight`` is set). Its layouts and
noise are drawn from generators seeded by a hash of ``("deepsea_rl.validation", seed,
group)``, a namespace that ``evaluate.py``'s test protocols (``deepsea_rl.evaluation``) never
use, so picking a checkpoint by validation does not peek at the test set.

Per group the run reports ``success``, ``collision``, ``timeout`` (rates), ``speed`` (mean
forward speed, m/s) and, for the paths, ``deviation`` (mean distance to the reference, m).

The checkpoint score (``best.pt`` keeps the highest; ties keep the earlier one) is

    score = mean_g success_g  -  mean_{roe, ope} collision_g  +  0.1 * mean_{paths} speed_g
            -  w * mean_{paths} deviation_g

(success in [0, 1] per group, averaged over the groups that have rows; speed and deviation
over ``straight`` and ``s_path`` only, so ``s_tight`` counts through its success alone; ``w``
is ``train.validation.deviation_weight``, 1/m): completion first, collisions count twice as bad
as a timeout, and between equally successful actors the faster one (and, with ``w > 0``, the
more precise one) wins.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from deepsea_rl.config import EnvConfig
from deepsea_rl.evaluation import reference_path, rollout, trial_metrics
from deepsea_rl.scenarios import Layout, path_layouts, sample_layouts

__all__ = [
    "GROUPS",
    "ValidationSet",
    "ValidationSettings",
    "build_validation_set",
    "run_validation",
    "validation_score",
]

#: Validation groups, in batch order.
GROUPS = ("roe", "ope", "straight", "s_path", "s_tight")
OBSTACLE_GROUPS = ("roe", "ope")
#: Path groups whose speed and deviation enter the score.
PATH_GROUPS = ("straight", "s_path")


@dataclass
class ValidationSettings:
    """Rows per group (0 drops the group) and the seed of the validation set."""

    roe: int = 384
    ope: int = 384
    straight: int = 16
    s_path: int = 16
    s_tight: int = 0
    seed: int = 1000003
    deviation_weight: float = 0.0  # w of the score, per m of mean path deviation

    def __post_init__(self) -> None:
        for name in GROUPS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"train.validation.{name} must be an integer >= 0, got {value!r}")
        if sum(getattr(self, g) for g in GROUPS) == 0:
            raise ValueError("train.validation: every group has 0 rows; set at least one > 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"train.validation.seed must be an integer, got {self.seed!r}")
        w = self.deviation_weight
        if isinstance(w, bool) or not isinstance(w, int | float) or not 0 <= w < math.inf:
            raise ValueError(
                f"train.validation.deviation_weight must be a finite number >= 0, got {w!r}"
            )

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None) -> ValidationSettings:
        """From the ``train.validation`` config block (unknown keys raise, naming them)."""
        cfg = dict(cfg or {})
        known = [*GROUPS, "seed", "deviation_weight"]
        unknown = sorted(set(cfg) - set(known))
        if unknown:
            raise ValueError(f"train.validation: unknown key(s) {unknown}; known: {known}")
        return cls(**cfg)


@dataclass
class ValidationSet:
    """The fixed layouts ``[B]`` and which rows belong to which group."""

    layout: Layout
    groups: dict[str, slice]
    env_config: EnvConfig
    seed: int
    references: dict[str, torch.Tensor] = field(default_factory=dict)
    deviation_weight: float = 0.0  # the score's w (1/m), from ValidationSettings


def _seed(seed: int, group: str) -> int:
    digest = hashlib.sha256(f"deepsea_rl.validation:{int(seed)}:{group}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def _pad(layout: Layout, p: int, k: int) -> Layout:
    """Pad waypoints to ``p`` (repeating the last one) and obstacles to ``k`` (masked out)."""
    b = layout.batch_size[0]
    wp, obs, mask = layout.waypoints, layout.obstacles, layout.obstacle_mask
    if wp.shape[1] < p:
        wp = torch.cat([wp, wp[:, -1:].expand(b, p - wp.shape[1], 2)], dim=1)
    if obs.shape[1] < k:
        obs = torch.cat([obs, obs.new_zeros(b, k - obs.shape[1], 3)], dim=1)
        mask = torch.cat([mask, mask.new_zeros(b, k - mask.shape[1])], dim=1)
    return Layout(
        start=layout.start,
        waypoints=wp.clone(),
        num_waypoints=layout.num_waypoints,
        obstacles=obs.clone(),
        obstacle_mask=mask.clone(),
        max_steps=layout.max_steps,
        kind=layout.kind,
        batch_size=[b],
    )


def build_validation_set(
    settings: ValidationSettings | Mapping[str, Any] | None, env_config: EnvConfig
) -> ValidationSet:
    """Draw the validation layouts (CPU, deterministic in ``settings.seed`` and the row counts)."""
    if not isinstance(settings, ValidationSettings):
        settings = ValidationSettings.from_mapping(settings)
    parts: list[Layout] = []
    groups: dict[str, slice] = {}
    refs: dict[str, torch.Tensor] = {}
    lo = 0
    for name in GROUPS:
        n = getattr(settings, name)
        if n == 0:
            continue
        gen = torch.Generator().manual_seed(_seed(settings.seed, name))
        if name in OBSTACLE_GROUPS:
            try:
                lay = sample_layouts(
                    name, n, gen, env_config.scenarios, env_config.robot, env_config.max_steps
                )
            except ValueError as err:
                raise ValueError(
                    f"train.validation.{name}={n}: cannot draw {name} layouts from this env "
                    f"config ({err}); set train.validation.{name}=0 or "
                    "train.validate_every_frames=null"
                ) from None
        else:
            lay = path_layouts(name, n, gen)
            refs[name] = reference_path(name)
        parts.append(lay)
        groups[name] = slice(lo, lo + n)
        lo += n
    p = max(x.waypoints.shape[1] for x in parts)
    k = max(x.obstacles.shape[1] for x in parts)
    layout = torch.cat([_pad(x, p, k) for x in parts])
    noise_seed = _seed(settings.seed, "noise")
    return ValidationSet(
        layout, groups, env_config, noise_seed, refs, float(settings.deviation_weight)
    )


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


@torch.no_grad()
def run_validation(actor: nn.Module, vset: ValidationSet) -> dict[str, float]:
    """Roll ``actor`` out deterministically on ``vset``; flat metrics ``"<group>/<name>"``.

    Adds ``"score"`` (:func:`validation_score`) and ``"wall_s"`` (seconds). Uses its own env and
    generators: the training RNG streams are not touched.
    """
    t0 = time.perf_counter()
    device = next(iter(actor.parameters()), torch.empty(0)).device
    actor.rowwise = True  # the training actor is an MLP: the rollout may act on live rows only
    steps = rollout(
        actor, vset.layout.to(device), vset.env_config, seed=vset.seed, device=device
    ).to("cpu")
    dt = vset.env_config.robot.control_dt
    out: dict[str, float] = {}
    for name, rows in vset.groups.items():
        cols = trial_metrics(steps[rows], vset.layout[rows], vset.references.get(name), dt)
        out[f"{name}/success"] = _mean(cols["success"])
        out[f"{name}/collision"] = _mean(cols["collision"])
        out[f"{name}/timeout"] = _mean(cols["timeout"])
        out[f"{name}/speed"] = _mean(cols["average_speed"])
        if "deviation" in cols:
            out[f"{name}/deviation"] = _mean(cols["deviation"])
    out["score"] = validation_score(out, vset.deviation_weight)
    out["wall_s"] = time.perf_counter() - t0  # wall-clock: in validation.csv, not in the logger
    return out


def validation_score(metrics: Mapping[str, float], deviation_weight: float = 0.0) -> float:
    """The ``best.pt`` score of the module docstring, over the groups present in ``metrics``
    (``deviation_weight``: its ``w``, 1/m)."""
    groups = [g for g in GROUPS if f"{g}/success" in metrics]
    success = sum(metrics[f"{g}/success"] for g in groups) / len(groups)
    obst = [g for g in OBSTACLE_GROUPS if g in groups]
    paths = [g for g in PATH_GROUPS if g in groups]
    collision = sum(metrics[f"{g}/collision"] for g in obst) / len(obst) if obst else 0.0
    speeds = [metrics[f"{g}/speed"] for g in paths if math.isfinite(metrics[f"{g}/speed"])]
    speed = sum(speeds) / len(speeds) if speeds else 0.0
    score = success - collision + 0.1 * speed
    if deviation_weight:
        devs = [metrics.get(f"{g}/deviation", math.nan) for g in paths]
        devs = [d for d in devs if math.isfinite(d)]
        score -= deviation_weight * (sum(devs) / len(devs) if devs else 0.0)
    return float(score)
