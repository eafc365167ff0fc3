"""Hydra config groups of the environment (conf/env, robot, soil, noise, reward) -> EnvConfig."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepsea_rl.config import (
    SCENARIOS,
    EnvConfig,
    NoiseConfig,
    RewardConfig,
    RobotParams,
    ScenarioConfig,
    SoilParams,
)
from deepsea_rl.env import MiningEnv
from deepsea_rl.hydra_config import (
    CONF_DIR,
    ENV_DEFAULTS,
    compose_env_cfg,
    compose_env_config,
    env_config_from_hydra,
)

torch.set_num_threads(1)

GROUPS = {  # group -> {option: dataclass}
    "env": {name: EnvConfig for name in SCENARIOS},
    "robot": {"pioneer2": RobotParams},
    "soil": {"default": SoilParams},
    "noise": {"default": NoiseConfig, "none": NoiseConfig},
    "reward": {"paper": RewardConfig},
}
# where an option deliberately differs from the dataclass defaults
EXPECTED_DIFF = {("noise", "none"): {"enabled": False}}


def _plain_defaults(cls: type) -> dict:
    """Dataclass defaults as YAML would spell them (tuples -> lists, nested -> dicts)."""

    def listify(value):
        if isinstance(value, dict):
            return {k: listify(v) for k, v in value.items()}
        if isinstance(value, tuple):
            return [listify(v) for v in value]
        return value

    return listify(dataclasses.asdict(cls()))


def _assert_same(yaml_value, default, where: str) -> None:
    assert yaml_value == default, f"{where}: YAML {yaml_value!r} != dataclass {default!r}"
    # 7000 vs 7000.0 compare equal; the YAML must also spell the dataclass's type
    assert type(yaml_value) is type(default), f"{where}: YAML type {type(yaml_value).__name__}"


ALL_OPTIONS = [(g, p.stem) for g in GROUPS for p in sorted((CONF_DIR / g).glob("*.yaml"))]


def test_group_options_exist():
    for group, options in GROUPS.items():
        found = {p.stem for p in (CONF_DIR / group).glob("*.yaml")}
        assert set(options) <= found, f"conf/{group} lacks {sorted(set(options) - found)}"


@pytest.mark.parametrize("group,option", ALL_OPTIONS)
def test_every_option_composes(group, option):
    """Any option in these groups (also ones added later) yields a valid EnvConfig."""
    assert isinstance(compose_env_config([f"{group}={option}"]), EnvConfig)


@pytest.mark.parametrize("group,option", [(g, o) for g, opts in GROUPS.items() for o in opts])
def test_yaml_defaults_equal_dataclass_defaults(group, option):
    raw = yaml.safe_load((CONF_DIR / group / f"{option}.yaml").read_text())
    cls = GROUPS[group][option]
    expected = _plain_defaults(cls)
    if group == "env":
        for section in ("robot", "soil", "noise", "reward"):  # separate groups, not in env/
            expected.pop(section)
        assert raw["scenario"] == option, "env/<name>.yaml must set scenario: <name>"
        expected["scenario"] = option
        assert set(raw["scenarios"]) == set(expected["scenarios"]), "scenarios keys"
        for key, value in expected.pop("scenarios").items():
            _assert_same(raw["scenarios"][key], value, f"env/{option}.scenarios.{key}")
        raw = {k: v for k, v in raw.items() if k != "scenarios"}
    expected.update(EXPECTED_DIFF.get((group, option), {}))
    assert set(raw) == set(expected), f"{group}/{option}: keys differ from {cls.__name__}"
    for key, value in expected.items():
        _assert_same(raw[key], value, f"{group}/{option}.{key}")


def test_default_composition_is_the_dataclass_default():
    assert compose_env_config().to_dict() == EnvConfig().to_dict()
    assert isinstance(ScenarioConfig().obstacle_radius, tuple)


def test_overrides_reach_env_config():
    cfg = compose_env_config(["env=dte", "noise.mu=0.0", "reward.k1=4"])
    assert cfg.scenario == "dte"
    assert cfg.noise.mu == 0.0 and cfg.noise.enabled is True
    assert cfg.reward.k1 == 4.0 and type(cfg.reward.k1) is float  # int from the CLI -> float
    assert cfg.reward.k2 == RewardConfig().k2
    cfg = compose_env_config(
        [
            "env=roe",
            "noise=none",
            "env.max_steps=50",
            "env.timeout_is_terminal=false",
            "env.scenarios.num_obstacles=2",
            "env.scenarios.obstacle_radius=[3,10]",
        ]
    )
    assert (cfg.scenario, cfg.max_steps, cfg.timeout_is_terminal) == ("roe", 50, False)
    assert cfg.noise.enabled is False
    assert cfg.scenarios.num_obstacles == 2 and cfg.scenarios.obstacle_radius == (3.0, 10.0)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_each_scenario_builds_a_mining_env(scenario):
    cfg = compose_env_config([f"env={scenario}", "env.num_envs=3"])
    assert cfg.scenario == scenario and cfg.num_envs == 3
    env = MiningEnv(cfg, seed=0)
    td = env.reset()
    assert td["observation"].shape == (3, 12)
    assert bool(td["observation"].abs().le(1).all())
    kinds = set(td["scenario"].flatten().tolist())
    allowed = {"free": {0}, "roe": {1}, "ope": {2}, "dte": {1, 2}}[scenario]
    assert kinds <= allowed


def test_unknown_key_is_named():
    with pytest.raises(ValueError, match="bogus"):  # Hydra's struct check, as a ValueError
        compose_env_config(["reward.bogus=1"])
    with pytest.raises(ValueError, match="bogus"):  # added with +: EnvConfig rejects it
        compose_env_config(["+reward.bogus=1"])
    with pytest.raises(ValueError, match="bogus"):
        compose_env_config(["+env.scenarios.bogus=1"])


def test_bad_values_are_named():
    with pytest.raises(ValueError, match="eps3"):
        compose_env_config(["reward.eps3=-1"])
    with pytest.raises(ValueError, match="num_envs"):
        compose_env_config(["env.num_envs=0"])
    with pytest.raises(ValueError, match="lunar"):
        compose_env_config(["env.scenario=lunar"])
    with pytest.raises(ValueError, match="lunar"):  # unknown env group option
        compose_env_config(["env=lunar"])
    with pytest.raises(ValueError, match="k1"):  # a bool is not a number
        compose_env_config(["reward.k1=true"])
    with pytest.raises(ValueError, match="obstacle_radius"):
        compose_env_config(["env.scenarios.obstacle_radius=[9,2]"])


def test_env_config_from_hydra_on_mappings():
    cfg = OmegaConf.create(
        {
            "radius": 25,
            "env": {"scenario": "ope", "num_envs": 2, "detection_radius": "${radius}"},
            "reward": {"k1": 3},
            "train": {"lr": "${oops}"},  # unrelated keys are neither read nor resolved
        }
    )
    out = env_config_from_hydra(cfg)
    assert (out.scenario, out.num_envs, out.detection_radius) == ("ope", 2, 25.0)
    assert out.reward.k1 == 3.0 and out.noise == NoiseConfig()
    with pytest.raises(ValueError, match="env"):
        env_config_from_hydra(OmegaConf.create({"reward": {}}))
    with pytest.raises(ValueError, match="both"):
        env_config_from_hydra({"env": {"noise": {"mu": 0.1}}, "noise": {"mu": 0.2}})
    with pytest.raises(ValueError, match="detection_radius"):
        env_config_from_hydra(OmegaConf.create({"env": {"detection_radius": "???"}}))


def test_recommended_primary_config(tmp_path: Path):
    """conf/config.yaml with ENV_DEFAULTS (the list given to the training config) composes."""
    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf, ignore=shutil.ignore_patterns("config.yaml"))
    lines = ["defaults:"]
    for item in ENV_DEFAULTS:
        lines += (
            [f"  - {k}: {v}" for k, v in item.items()]
            if isinstance(item, dict)
            else [f"  - {item}"]
        )
    (conf / "config.yaml").write_text("\n".join(lines + ["seed: 24", ""]))
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=["env=free", "reward.eps3=2.5"])
    assert cfg.seed == 24
    out = env_config_from_hydra(cfg)
    assert out.scenario == "free" and out.reward.eps3 == 2.5
    assert compose_env_cfg(conf_dir=conf).env.scenario == "dte"
