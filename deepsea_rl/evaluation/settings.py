"""What the protocols run on: protocol names, :class:`EvalSettings`, reading them from config."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from deepsea_rl.config import EnvConfig
from deepsea_rl.env import check_device

__all__ = [
    "PROTOCOLS",
    "PATH_PROTOCOLS",
    "DIRECTIONS_DEG",
    "EvaluationError",
    "EvalSettings",
    "parse_protocols",
    "settings_from_mapping",
]

PROTOCOLS = ("straight", "s_path", "s_tight", "obstacles", "multidir", "repeat")
#: Path-following protocols: each is a ``deepsea_rl.scenarios.TEST_PATHS`` entry of that name.
PATH_PROTOCOLS = ("straight", "s_path", "s_tight")
DIRECTIONS_DEG = (-135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0, 180.0)


class EvaluationError(ValueError):
    """Bad evaluation input (unknown protocol, trials < 1, ...); the message names the value."""


@dataclass
class EvalSettings:
    """What the protocols run on. ``env`` holds the SPEC defaults unless overridden."""

    trials: int = 500
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    device: str = "cpu"
    position_jitter: float = 1.0  # m, start jitter of path / multidir tests (SPEC §6 [R])
    heading_jitter_deg: float = 10.0  # deg
    steps_per_100m: int = 600  # path-following step budget per 100 m of path
    repeat_runs: int = 3
    directions_deg: tuple[float, ...] = DIRECTIONS_DEG
    max_batch: int = 4096  # envs per MiningEnv batch; bigger test sets run in chunks
    # torch.compile the env step (MiningEnv(compile_step=True)): faster on big batches, but
    # not bit-identical to the eager default (fused kernels round differently, ~1e-6 per step)
    env_compile: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.env_compile, bool):
            raise EvaluationError(f"env_compile must be true or false, got {self.env_compile!r}")
        for name in ("trials", "repeat_runs", "max_batch", "steps_per_100m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise EvaluationError(f"{name} must be an integer >= 1, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise EvaluationError(f"seed must be an integer, got {self.seed!r}")
        for name in ("position_jitter", "heading_jitter_deg"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise EvaluationError(f"{name} must be a finite number >= 0, got {value!r}")
        try:
            if isinstance(self.directions_deg, str):
                raise TypeError
            dirs = tuple(float(d) for d in self.directions_deg)
        except (TypeError, ValueError):
            raise EvaluationError(
                f"directions_deg must be a list of angles in degrees, got {self.directions_deg!r}"
            ) from None
        if not all(math.isfinite(d) for d in dirs):
            raise EvaluationError(f"directions_deg must be finite angles, got {list(dirs)}")
        self.directions_deg = dirs
        if not self.directions_deg:
            raise EvaluationError("directions_deg must name at least one direction")
        try:
            check_device(self.device)
        except ValueError as err:
            raise EvaluationError(str(err)) from None
        if not isinstance(self.env, EnvConfig):
            self.env = EnvConfig.from_dict(self.env)


def parse_protocols(value: str | Iterable[str] | None) -> list[str]:
    """``"all"``/``None`` -> every protocol; ``"straight,s_path"`` or a list -> those, in order.

    An empty list or string names no protocol and raises :class:`EvaluationError`.
    """
    if value is None:
        return list(PROTOCOLS)
    if isinstance(value, str):
        items = [v.strip() for v in value.strip().strip("[]").split(",")]
    else:
        try:
            items = [str(v).strip() for v in value]
        except TypeError:
            raise EvaluationError(
                f"protocol must be a name, a list or 'all', got {value!r}"
            ) from None
    items = [v for v in items if v]
    if not items:
        raise EvaluationError(
            f"protocol {value!r} names no protocol; choose from {list(PROTOCOLS)} or 'all'"
        )
    if items == ["all"]:
        return list(PROTOCOLS)
    unknown = [v for v in items if v not in PROTOCOLS]
    if unknown:
        raise EvaluationError(
            f"unknown protocol(s) {unknown}; choose from {list(PROTOCOLS)} or 'all'"
        )
    return list(dict.fromkeys(items))


def settings_from_mapping(cfg: Mapping[str, Any]) -> EvalSettings:
    """:class:`EvalSettings` from the evaluate.yaml keys ``trials seed env test``."""
    from deepsea_rl.hydra_config import env_config_from_hydra

    env_section = dict(cfg.get("env") or {})
    if env_section.get("observed_obstacles", 0) is None:  # null: follow the policy (run.py)
        del env_section["observed_obstacles"]
    try:
        env = env_config_from_hydra({"env": dict(env_section)})
    except ValueError as err:
        raise EvaluationError(str(err)) from None
    test = dict(cfg.get("test") or {})
    known = {f.name for f in dataclasses.fields(EvalSettings)} - {"trials", "seed", "env", "device"}
    unknown = sorted(set(test) - known)
    if unknown:
        raise EvaluationError(f"unknown test option(s) {unknown}; known: {sorted(known)}")
    if isinstance(test.get("directions_deg"), list):
        test["directions_deg"] = tuple(test["directions_deg"])
    trials = cfg.get("trials", 500)
    seed = cfg.get("seed", 0)
    if isinstance(trials, str) and trials.strip().lstrip("-").isdigit():
        trials = int(trials)
    return EvalSettings(
        trials=trials, seed=seed, env=env, device=str(cfg.get("device", "cpu")), **test
    )
