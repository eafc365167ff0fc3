"""Typed training settings (deepsea_rl.train_config): YAML keys = fields, messages, defaults."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from deepsea_rl.train_config import AlgoConfig, TrainConfig
from deepsea_rl.training import validate_config
from deepsea_rl.validation import ValidationSettings

CONF = Path(__file__).resolve().parent.parent / "conf"


def _yaml(path: Path) -> dict:
    data = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    data.pop("defaults", None)
    return data


ALGO = _yaml(CONF / "algo" / "td3.yaml")
TRAIN = _yaml(CONF / "config.yaml")["train"]


def _fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _required(cls: type) -> set[str]:
    return {
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }


def _cfg(**sections) -> dict:
    """A plain composed-like config: td3.yaml, the train block, seed and env.num_envs."""
    cfg = {"seed": 24, "algo": dict(ALGO), "train": dict(TRAIN), "env": {"num_envs": 64}}
    for name, values in sections.items():
        cfg[name] = {**cfg[name], **values} if isinstance(values, dict) else values
    return cfg


def test_yaml_keys_are_the_dataclass_fields():
    """conf/algo/*.yaml and the train: block of conf/config.yaml hold exactly the fields."""
    assert set(ALGO) == _fields(AlgoConfig)
    assert set(_yaml(CONF / "algo" / "td3_paper.yaml")) <= _fields(AlgoConfig)
    assert set(TRAIN) == _fields(TrainConfig)
    assert _required(AlgoConfig) <= set(ALGO) and _required(TrainConfig) == {"log_every_frames"}


def test_project_defaults_build_typed_settings():
    """td3.yaml / config.yaml give plain typed values; the validation block is parsed."""
    algo = AlgoConfig.from_mapping(ALGO)
    assert algo.nstep == 5 and algo.batch_size == 512 and algo.policy_delay == 2
    assert algo.actor_hidden == (128, 128) and algo.critic_hidden == (128, 128)
    assert isinstance(algo.exploration_decay_every, float) and algo.gamma == 0.99
    assert algo.fused_adam is True and algo.num_threads == 1 and algo.update_impl == "fast"
    assert (algo.actor_lr, algo.critic_lr, algo.tau) == (3e-4, 3e-4, 5e-3)
    assert (algo.lr_schedule, algo.lr_final_factor, algo.schedule_tau) == ("cosine", 0.1, True)
    assert algo.frames_per_batch == 64 * 8
    train = TrainConfig.from_mapping(TRAIN)
    assert train.frames == 800000 and train.episodes is None and not train.by_episodes
    assert train.validate_every == 100000
    assert (train.deploy_actor, train.deploy_mirror) == ("online", "obstacle_free")
    assert train.deploy_throttle == "balanced" and train.deploy_balance_bearing == [0.1, 0.3]
    assert train.validation == ValidationSettings(
        roe=384, ope=384, straight=16, s_path=16, deviation_weight=0.1
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        algo.nstep = 3  # type: ignore[misc]


def test_paper_preset_restates_table_4():
    """algo=td3_paper over td3.yaml gives Table 4 where the default differs (γ, rates, schedule)."""
    algo = AlgoConfig.from_mapping({**ALGO, **_yaml(CONF / "algo" / "td3_paper.yaml")})
    assert (algo.gamma, algo.actor_lr, algo.critic_lr, algo.tau) == (0.95, 1e-4, 1e-4, 5e-4)
    assert (algo.buffer_size, algo.batch_size, algo.exploration_sigma_min) == (32000, 512, 0.0)
    assert algo.lr_schedule == "constant" and algo.critic_layer_norm is False


def test_omegaconf_sections_are_accepted():
    """An OmegaConf section (ListConfig widths) reads like the plain dict."""
    algo = AlgoConfig.from_mapping(OmegaConf.create(ALGO))
    assert algo == AlgoConfig.from_mapping(ALGO)
    assert AlgoConfig.from_mapping(algo) is algo


def test_left_out_optional_keys_keep_their_old_meaning():
    """A section without the optional keys means what the training code always read for it."""
    algo = AlgoConfig.from_mapping({k: ALGO[k] for k in _required(AlgoConfig)})
    assert (algo.name, algo.loss_function, algo.sample_chunk) == ("td3", "l2", 64)
    assert (algo.exploration_sigma_min, algo.num_threads, algo.fused_adam) == (0.0, None, False)
    assert (algo.critic_layer_norm, algo.actor_tie_sides) == (False, False)
    assert (algo.env_compile_step, algo.update_impl, algo.compile) == ("auto", "fast", False)
    train = TrainConfig.from_mapping({"log_every_frames": 10, "frames": 50})
    assert (train.rate_window, train.trajectory_every, train.validate_every) == (100, 0, 0)
    assert (train.progress, train.save_buffer, train.export) == (True, True, True)
    assert train.checkpoint_every_frames is None and train.checkpoint_every_minutes is None
    assert train.validation is None and train.validation_snapshots is False
    old_block = {"log_every_frames": 10, "frames": 50, "validate_every_frames": 10}
    old_block["validation"] = {"roe": 1, "ope": 1, "straight": 1, "s_path": 1}
    assert TrainConfig.from_mapping(old_block).validation.deviation_weight == 0.0  # old score


def test_unknown_and_missing_keys_are_named():
    with pytest.raises(ValueError, match=r"unknown algo option\(s\) \['bogus'\]; known: \["):
        AlgoConfig.from_mapping({**ALGO, "bogus": 1})
    with pytest.raises(ValueError, match=r"unknown train option\(s\) \['bogus', 'zzz'\]"):
        TrainConfig.from_mapping({**TRAIN, "zzz": 1, "bogus": 2})
    with pytest.raises(ValueError, match=r"algo lacks the option\(s\) \['gamma'\]"):
        AlgoConfig.from_mapping({k: v for k, v in ALGO.items() if k != "gamma"})
    with pytest.raises(ValueError, match=r"train lacks the option\(s\) \['log_every_frames'\]"):
        TrainConfig.from_mapping({"frames": 10})
    with pytest.raises(ValueError, match=r"algo must be a mapping of AlgoConfig fields, got 3"):
        AlgoConfig.from_mapping(3)
    with pytest.raises(ValueError, match=r"unknown algo option\(s\) \['bogus'\]"):
        validate_config(_cfg(algo={"bogus": 1}))


@pytest.mark.parametrize(
    ("section", "values", "message"),
    [
        (
            "algo",
            {"nstep": 0},
            "algo.nstep must be an integer >= 1 (1 = plain TD3; the paper uses 1..6), got 0",
        ),
        ("algo", {"gamma": 1.5}, "algo.gamma must be in (0, 1], got 1.5"),
        ("algo", {"batch_size": 0}, "algo.batch_size must be an integer >= 1, got 0"),
        (
            "algo",
            {"batch_size": 64, "buffer_size": 32},
            "algo.batch_size=64 exceeds algo.buffer_size=32; a batch cannot be larger than the "
            "replay buffer",
        ),
        ("algo", {"critic_lr": float("inf")}, "algo.critic_lr must be a number >= 0, got inf"),
        ("algo", {"actor_hidden": []}, "algo.actor_hidden must name at least one hidden layer"),
        (
            "algo",
            {"critic_hidden": "abc"},
            "algo.critic_hidden must be a list of positive integers (layer widths), got 'abc'",
        ),
        ("algo", {"device": "tpu"}, "algo.device must be cpu or cuda[:i], got 'tpu'"),
        ("algo", {"loss_function": "l7"}, "algo.loss_function must be one of"),
        ("algo", {"num_threads": 0}, "algo.num_threads must be null or an integer >= 1, got 0"),
        (
            "algo",
            {"env_compile_step": "maybe"},
            "algo.env_compile_step must be true, false or auto, got 'maybe'",
        ),
        ("algo", {"actor_tie_sides": "yes"}, "algo.actor_tie_sides must be true or false"),
        (
            "algo",
            {"actor_mirror": 1},
            "algo.actor_mirror must be true, false or obstacle_free, got 1",
        ),
        (
            "algo",
            {"mirror_augment": 1.5},
            "algo.mirror_augment must be a probability in [0, 1], got 1.5",
        ),
        (
            "algo",
            {"track_swap_augment": -0.1},
            "algo.track_swap_augment must be a probability in [0, 1], got -0.1",
        ),
        (
            "algo",
            {"mirror_augment_scope": "left"},
            "algo.mirror_augment_scope must be all or obstacle_free, got 'left'",
        ),
        (
            "algo",
            {"exploration_env_scales": [0.5]},
            "algo.exploration_env_scales must be null or [lo, hi] with 0 <= lo <= hi",
        ),
        (
            "algo",
            {"exploration_env_scales_scope": "near"},
            "algo.exploration_env_scales_scope must be all or obstacle_free, got 'near'",
        ),
        (
            "algo",
            {"exploration_env_scales_scope": "obstacle_free"},
            "algo.exploration_env_scales_scope=obstacle_free needs algo.exploration_env_scales",
        ),
        (
            "train",
            {"validation": {"s_tight": -2}},
            "train.validation.s_tight must be an integer >= 0, got -2",
        ),
        ("algo", {"compile": "yes"}, "algo.compile must be true, false or a mapping"),
        ("algo", {"exploration_decay": "x"}, "algo.exploration_decay must be a number, got 'x'"),
        ("train", {"frames": 0}, "train.frames must be null or >= 1, got 0"),
        (
            "train",
            {"frames": None, "max_minutes": None},
            "set a training length: train.episodes, train.frames or train.max_minutes",
        ),
        ("train", {"log_every_frames": 0}, "train.log_every_frames must be an integer >= 1"),
        ("train", {"progress": "maybe"}, "train.progress must be true or false, got 'maybe'"),
        (
            "train",
            {"validation_snapshots": "yes"},
            "train.validation_snapshots must be true or false, got 'yes'",
        ),
        (
            "train",
            {"deploy_actor": "ema"},
            "train.deploy_actor must be online or target, got 'ema'",
        ),
        (
            "train",
            {"checkpoint_every_minutes": float("nan")},
            "train.checkpoint_every_minutes must be null or a number >= 0, got nan",
        ),
        (
            "train",
            {"validation": {"roe": -1}},
            "train.validation.roe must be an integer >= 0, got -1",
        ),
        (
            "env",
            {"num_envs": 8},
            "env.num_envs=8 differs from algo.num_envs=64; set the number of training envs "
            "with algo.num_envs",
        ),
        ("seed", 1.5, "seed must be an integer, got 1.5"),
    ],
)
def test_bad_values_name_the_setting(section, values, message):
    """validate_config (what train() runs first) raises the one-line message naming it."""
    with pytest.raises(ValueError) as info:
        validate_config(_cfg(**{section: values}))
    assert message in str(info.value)


def test_validation_block_is_read_only_while_validation_is_on():
    """validate_every_frames null / 0: the block is not parsed (a bad one passes, as before)."""
    for off in (None, 0):
        train = TrainConfig.from_mapping(
            {**TRAIN, "validate_every_frames": off, "validation": {"roe": 0, "ope": 0, "s": 1}}
        )
        assert train.validation is None and train.validate_every == 0
    with pytest.raises(ValueError, match=r"train\.validation: unknown key\(s\) \['s'\]"):
        TrainConfig.from_mapping({**TRAIN, "validation": {"s": 1}})


def test_validate_config_returns_the_typed_sections():
    algo, train = validate_config(_cfg(algo={"nstep": 3}, train={"episodes": 10}))
    assert isinstance(algo, AlgoConfig) and isinstance(train, TrainConfig)
    assert algo.nstep == 3 and train.episodes == 10 and train.by_episodes
