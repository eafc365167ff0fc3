"""Hydra glue for the environment side: the YAML config groups under ``conf/`` -> ``EnvConfig``.

Config groups (``conf/<group>/<option>.yaml``), each holding exactly the fields of one dataclass
of :mod:`deepsea_rl.config` (``tests/test_env_config.py`` pins the YAML values to the dataclass
defaults, so they cannot drift):

=========  ===================================================  =========================
group      fills                                                options
=========  ===================================================  =========================
``env``    :class:`EnvConfig` top-level fields (``scenario``,   ``dte`` ``roe`` ``ope``
           ``num_envs``, ``max_steps``, ``timeout_is_terminal``, ``free``
           ``detection_radius``) + ``scenarios:`` sub-key
           (:class:`ScenarioConfig`)
``robot``  ``EnvConfig.robot`` (:class:`RobotParams`)            ``pioneer2``
``soil``   ``EnvConfig.soil`` (:class:`SoilParams`)              ``default``
``noise``  ``EnvConfig.noise`` (:class:`NoiseConfig`)            ``default`` ``none``
``reward`` ``EnvConfig.reward`` (:class:`RewardConfig`)          ``paper``
=========  ===================================================  =========================

A primary config (``conf/config.yaml``) uses them with this defaults list (:data:`ENV_DEFAULTS`)::

    defaults:
      - env: dte
      - robot: pioneer2
      - soil: default
      - noise: default
      - reward: paper
      - _self_

and the training code turns the composed config into an :class:`EnvConfig` with
:func:`env_config_from_hydra`. Outside a Hydra app (tests, notebooks),
:func:`compose_env_config` composes the groups without needing ``conf/config.yaml``::

    cfg = compose_env_config(["env=ope", "noise=none", "reward.k1=4"])

Only ``omegaconf`` is imported eagerly (no torch, no hydra).
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from deepsea_rl.config import (
    EnvConfig,
    NoiseConfig,
    RewardConfig,
    RobotParams,
    ScenarioConfig,
    SoilParams,
)

__all__ = [
    "CONF_DIR",
    "ENV_DEFAULTS",
    "GROUP_CLASSES",
    "compose_env_cfg",
    "compose_env_config",
    "env_config_from_hydra",
]

#: ``conf/`` of the source tree (valid for a checkout or an editable install).
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"

#: The defaults list a primary config needs for the environment groups (in this order).
ENV_DEFAULTS: tuple[Any, ...] = (
    {"env": "dte"},
    {"robot": "pioneer2"},
    {"soil": "default"},
    {"noise": "default"},
    {"reward": "paper"},
    "_self_",
)

#: Top-level config group -> dataclass of the ``EnvConfig`` field it fills (``env`` = the root).
GROUP_CLASSES: dict[str, type] = {
    "env": EnvConfig,
    "robot": RobotParams,
    "soil": SoilParams,
    "noise": NoiseConfig,
    "reward": RewardConfig,
}
_SUB_GROUPS = ("robot", "soil", "noise", "reward")
_NESTED = {
    "robot": RobotParams,
    "soil": SoilParams,
    "noise": NoiseConfig,
    "reward": RewardConfig,
    "scenarios": ScenarioConfig,
}


def _plain(node: Any, where: str) -> dict[str, Any]:
    """A resolved plain ``dict`` from an OmegaConf node or mapping; ``ValueError`` otherwise."""
    if hasattr(node, "_metadata"):  # OmegaConf container
        from omegaconf import OmegaConf
        from omegaconf.errors import OmegaConfBaseException

        try:
            node = OmegaConf.to_container(node, resolve=True, throw_on_missing=True)
        except OmegaConfBaseException as err:
            raise ValueError(f"{where}: {err}") from err
    if not isinstance(node, Mapping):
        raise ValueError(f"{where} must be a mapping of config fields, got {node!r}")
    return dict(node)


def _field_defaults(cls: type) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _coerce(cls: type, data: dict[str, Any], where: str) -> dict[str, Any]:
    """YAML/CLI number fix-ups: ``int`` -> ``float`` for float fields; reject bools there.

    ``reward.k1=4`` arrives as the int 4 and becomes 4.0; ``reward.k1=true`` is an error (the
    dataclass checks would accept it as 1). Unknown keys are left for ``EnvConfig.from_dict``,
    which rejects them by name.
    """
    defaults = _field_defaults(cls)
    out = dict(data)
    for key, value in data.items():
        if key not in defaults:
            continue
        default = defaults[key]
        if key in _NESTED and cls is EnvConfig and isinstance(value, Mapping):
            out[key] = _coerce(_NESTED[key], dict(value), f"{where}.{key}")
        elif isinstance(default, float) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{where}.{key} must be a number, got {value!r}")
            out[key] = float(value)
    return out


def env_config_from_hydra(cfg: Any) -> EnvConfig:
    """Assemble an :class:`EnvConfig` from a composed Hydra config.

    Reads ``cfg.env`` (top-level fields and ``scenarios``) and the groups ``cfg.robot``,
    ``cfg.soil``, ``cfg.noise``, ``cfg.reward``; other keys of ``cfg`` (training, logging, ...)
    are ignored. A missing sub-group falls back to the dataclass defaults (= SPEC); a section set
    both inside ``cfg.env`` and as a top-level group is an error. Interpolations are resolved.

    Raises:
        ValueError: no ``env`` group, an unknown key (named), a bad value (named), a section given
            twice, or a non-number where a number belongs.
    """
    if isinstance(cfg, Mapping) or hasattr(cfg, "_metadata"):
        has = lambda key: key in cfg  # noqa: E731
    else:
        raise ValueError(f"cfg must be a Hydra DictConfig or a mapping, got {type(cfg).__name__}")
    if not has("env") or cfg["env"] is None:
        raise ValueError(
            "config has no `env` group; add `- env: dte` (or roe/ope/free) to the defaults list"
        )
    env = _coerce(EnvConfig, _plain(cfg["env"], "cfg.env"), "cfg.env")
    for group in _SUB_GROUPS:
        if not has(group) or cfg[group] is None:
            continue
        if group in env:
            raise ValueError(
                f"`{group}` is set both as cfg.env.{group} and as the cfg.{group} group; "
                "set it in one place"
            )
        env[group] = _coerce(_NESTED[group], _plain(cfg[group], f"cfg.{group}"), f"cfg.{group}")
    try:
        return EnvConfig.from_dict(env)
    except (TypeError, ValueError) as err:
        raise ValueError(f"invalid environment config from Hydra: {err}") from err


def _defaults_yaml(defaults: Iterable[Any]) -> list[str]:
    lines = ["defaults:"]
    for item in defaults:
        if isinstance(item, Mapping):
            for group, option in item.items():
                lines.append(f"  - {group}: {option}")
        else:
            lines.append(f"  - {item}")
    return lines


def compose_env_cfg(
    overrides: Sequence[str] = (),
    *,
    conf_dir: str | Path | None = None,
    defaults: Iterable[Any] = ENV_DEFAULTS,
) -> Any:
    """Compose the environment groups of ``conf_dir`` (default :data:`CONF_DIR`) -> ``DictConfig``.

    Writes a throw-away primary config with ``defaults`` and ``hydra.searchpath`` pointing at
    ``conf_dir`` (so it works whether or not ``conf/config.yaml`` exists) and runs
    ``hydra.compose`` with ``overrides`` (``["env=ope", "reward.k1=4"]``). Must be called outside
    a running Hydra app (there, use :func:`env_config_from_hydra` on the app's ``cfg``).

    Raises:
        ValueError: Hydra rejected an override (unknown group option such as ``env=lunar``, or an
            unknown key such as ``reward.bogus=1`` -- Hydra's message names it; a key added with
            ``+reward.bogus=1`` is rejected later by :func:`env_config_from_hydra`).
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    conf = Path(conf_dir if conf_dir is not None else CONF_DIR).resolve()
    if not (conf / "env").is_dir():
        raise ValueError(f"{conf} has no `env` config group; pass conf_dir=<repo>/conf")
    if GlobalHydra.instance().is_initialized():
        raise RuntimeError(
            "Hydra is already initialised (inside a Hydra app?); call "
            "env_config_from_hydra(cfg) on the composed config instead"
        )
    with tempfile.TemporaryDirectory(prefix="deepsea_env_conf_") as tmp:
        text = _defaults_yaml(defaults) + ["hydra:", "  searchpath:", f"    - file://{conf}"]
        (Path(tmp) / "deepsea_env.yaml").write_text("\n".join(text) + "\n")
        with initialize_config_dir(config_dir=tmp, version_base="1.3"):
            try:
                return compose(config_name="deepsea_env", overrides=list(overrides))
            except (HydraException, OmegaConfBaseException) as err:
                raise ValueError(
                    f"bad environment config override(s) {list(overrides)}: {err}"
                ) from err


def compose_env_config(
    overrides: Sequence[str] = (),
    *,
    conf_dir: str | Path | None = None,
    defaults: Iterable[Any] = ENV_DEFAULTS,
) -> EnvConfig:
    """``env_config_from_hydra(compose_env_cfg(overrides, ...))``: overrides -> EnvConfig."""
    return env_config_from_hydra(compose_env_cfg(overrides, conf_dir=conf_dir, defaults=defaults))
