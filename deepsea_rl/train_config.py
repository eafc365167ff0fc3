"""Typed training settings: the ``algo`` group (``conf/algo/td3.yaml``) and the ``train:`` block
of ``conf/config.yaml``, in the style of :class:`deepsea_rl.config.EnvConfig`.

Each class is a frozen dataclass that validates itself on construction and raises
``ValueError`` naming the offending setting and value (``algo.nstep must be an integer >= 1
..., got 0``). Build them from a composed config section with :meth:`AlgoConfig.from_mapping`
/ :meth:`TrainConfig.from_mapping`, which reject unknown keys by name and name missing ones.

Fields without a default are the ones every config must set (the YAML files do); a field with
a default may be left out, and then takes the value the training code has always used for a
missing key (which is not always the project default in the YAML: e.g. ``fused_adam`` is
``true`` in ``td3.yaml`` but ``False`` when absent).

``algo.exploration_decay`` / ``exploration_decay_every`` (only checked to be numbers here) and
``algo.update_impl`` are range-checked by the factories that use them
(:func:`deepsea_rl.agent.make_exploration_policy`, :func:`deepsea_rl.agent.make_update_fn`),
whose messages name the value.

Only the standard library is imported eagerly (the ``train.validation`` block is parsed by
:class:`deepsea_rl.validation.ValidationSettings`, imported when validation is on).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields
from typing import TYPE_CHECKING, Any, TypeVar

from deepsea_rl.population import AUTO, check_rank_settings
from deepsea_rl.schedule import LR_SCHEDULES

if TYPE_CHECKING:
    from deepsea_rl.validation import ValidationSettings

__all__ = ["ENV_COMPILE_STEPS", "LOSS_FUNCTIONS", "PRECISIONS", "AlgoConfig", "TrainConfig"]

#: ``algo.matmul_precision`` choices (``torch.set_float32_matmul_precision``).
PRECISIONS = ("highest", "high", "medium")
#: ``algo.loss_function`` choices (TorchRL's ``distance_loss``).
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")
#: ``algo.env_compile_step`` choices (``MiningEnv(compile_step=...)``).
ENV_COMPILE_STEPS = (True, False, "auto")
#: ``algo.actor_mirror`` / ``make_actor(mirror=...)`` choices: off, everywhere, obstacle-free only.
MIRROR_MODES = (False, True, "obstacle_free")
#: ``algo.mirror_augment_scope`` choices: mirror any sampled row, or only obstacle-free ones.
MIRROR_SCOPES = ("all", "obstacle_free")
#: ``train.deploy_actor`` choices: the online actor, or the TD3 target actor.
DEPLOY_ACTORS = ("online", "target")
#: ``train.deploy_throttle`` choices: off, full throttle off obstacles, the side-balanced one.
THROTTLE_MODES = (False, True, "balanced")
#: Bearing band ``(lo, hi)`` (rad, on ``|φ_RT|``) of the ``"balanced"`` throttle: each side's two
#: tracks fully balanced while ``|φ_RT| <= lo``, not at all beyond ``hi`` (chosen before the
#: 8-seed probe; docs/experiments.md, "The side-balanced throttle as the deployment mode").
BALANCE_BEARING: tuple[float, float] = (0.1, 0.3)


def is_mirror_mode(value: Any) -> bool:
    """Whether ``value`` is one of :data:`MIRROR_MODES` (a bool or ``"obstacle_free"``)."""
    return isinstance(value, bool) or value == "obstacle_free"


def is_throttle_mode(value: Any) -> bool:
    """Whether ``value`` is one of :data:`THROTTLE_MODES` (a bool or ``"balanced"``)."""
    return isinstance(value, bool) or value == "balanced"


def check_bearing_band(band: Any, what: str = "balance bearing") -> tuple[float, float]:
    """``(lo, hi)`` (rad) if ``band`` is two finite numbers with ``0 <= lo < hi``; else
    ValueError naming ``what`` and the value."""
    ok = isinstance(band, (list, tuple)) and len(band) == 2 and all(_is_num(b) for b in band)
    if not ok or not 0.0 <= band[0] < band[1]:
        raise ValueError(f"{what} must be [lo, hi] with 0 <= lo < hi (rad), got {band!r}")
    return float(band[0]), float(band[1])


_T = TypeVar("_T")


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check_env_scales(scales: Any, num_envs: Any) -> tuple[float, float]:
    """``(lo, hi)`` of ``algo.exploration_env_scales`` for ``num_envs`` envs; ValueError naming
    the bad value (used by :class:`AlgoConfig` and the exploration noise module alike)."""
    ok = isinstance(scales, (list, tuple)) and len(scales) == 2 and all(map(_is_num, scales))
    _need(
        ok and 0 <= scales[0] <= scales[1],
        f"algo.exploration_env_scales must be null or [lo, hi] with 0 <= lo <= hi, got {scales!r}",
    )
    _need(
        _is_int(num_envs) and num_envs >= 2,
        "per-env exploration noise (algo.exploration_env_scales) needs algo.num_envs >= 2, "
        f"got {num_envs!r}",
    )
    return float(scales[0]), float(scales[1])


def check_env_scale_scope(scope: Any) -> str:
    """``algo.exploration_env_scales_scope`` (all or obstacle_free); ValueError naming it."""
    _need(
        scope in MIRROR_SCOPES,
        f"algo.exploration_env_scales_scope must be all or obstacle_free, got {scope!r}",
    )
    return str(scope)


def _need(ok: bool, msg: str) -> None:
    if not ok:
        raise ValueError(msg)


def _from_mapping(cls: type[_T], data: Any, where: str) -> _T:
    """``cls(**data)`` for a config section; unknown and missing keys raise, naming them."""
    if isinstance(data, cls):
        return data
    if hasattr(data, "_metadata"):  # OmegaConf container: plain lists / dicts inside
        from omegaconf import OmegaConf

        data = OmegaConf.to_container(data, resolve=True)
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must be a mapping of {cls.__name__} fields, got {data!r}")
    known = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise ValueError(f"unknown {where} option(s) {unknown}; known: {sorted(known)}")
    required = [
        f.name
        for f in fields(cls)  # type: ignore[arg-type]
        if f.default is MISSING and f.default_factory is MISSING
    ]
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{where} lacks the option(s) {missing}; set them in the config")
    return cls(**data)


@dataclass(frozen=True, kw_only=True)
class AlgoConfig:
    """TD3 + DMSU hyper-parameters and pipeline settings (``conf/algo/td3.yaml``)."""

    # TD3 / DMSU (SPEC §5, Table 4)
    gamma: float
    actor_lr: float
    critic_lr: float
    tau: float
    buffer_size: int
    batch_size: int
    policy_noise: float
    noise_clip: float
    exploration_sigma: float
    exploration_decay: float
    exploration_decay_every: float
    policy_delay: int
    nstep: int
    actor_hidden: tuple[int, ...]
    critic_hidden: tuple[int, ...]
    # pipeline
    num_envs: int
    steps_per_batch: int
    updates_per_frame: float
    warmup_frames: int
    # speed
    device: str
    matmul_precision: str
    # optional keys (defaults: what a config without them has always meant)
    name: str = "td3"
    exploration_sigma_min: float = 0.0
    exploration_env_scales: tuple[float, float] | None = None
    exploration_env_scales_scope: str = "all"
    loss_function: str = "l2"
    critic_layer_norm: bool = False
    actor_tie_sides: bool = False
    actor_mirror: bool | str = False
    mirror_augment: float = 0.0
    track_swap_augment: float = 0.0
    mirror_augment_scope: str = "all"
    per_alpha: float = 0.0
    per_beta: float = 0.4
    per_beta_final: float = 1.0
    sample_chunk: int = 64
    num_threads: int | None = None
    fused_adam: bool = False
    env_compile_step: bool | str = "auto"
    update_impl: str = "fast"
    compile: bool | dict[str, Any] = False
    lr_schedule: str = "constant"
    lr_final_factor: float = 1.0
    schedule_tau: bool = False

    def __post_init__(self) -> None:
        self._check_td3()
        self._check_pipeline()
        self._normalise()

    def _check_td3(self) -> None:
        n = self.nstep
        _need(
            _is_int(n) and n >= 1,
            f"algo.nstep must be an integer >= 1 (1 = plain TD3; the paper uses 1..6), got {n!r}",
        )
        _need(
            _is_num(self.gamma) and 0 < self.gamma <= 1,
            f"algo.gamma must be in (0, 1], got {self.gamma!r}",
        )
        for key in ("batch_size", "buffer_size", "num_envs", "steps_per_batch", "policy_delay"):
            v = getattr(self, key)
            _need(_is_int(v) and v >= 1, f"algo.{key} must be an integer >= 1, got {v!r}")
        _need(
            self.batch_size <= self.buffer_size,
            f"algo.batch_size={self.batch_size} exceeds algo.buffer_size={self.buffer_size}; a "
            "batch cannot be larger than the replay buffer",
        )
        _need(
            _is_int(self.warmup_frames) and self.warmup_frames >= 0,
            f"algo.warmup_frames must be an integer >= 0, got {self.warmup_frames!r}",
        )
        _need(
            _is_num(self.updates_per_frame) and self.updates_per_frame >= 0,
            f"algo.updates_per_frame must be a number >= 0, got {self.updates_per_frame!r}",
        )
        _need(
            _is_num(self.tau) and 0 < self.tau <= 1, f"algo.tau must be in (0, 1], got {self.tau!r}"
        )
        for key in (
            "actor_lr",
            "critic_lr",
            "policy_noise",
            "noise_clip",
            "exploration_sigma",
            "exploration_sigma_min",
        ):
            v = getattr(self, key)
            _need(_is_num(v) and v >= 0, f"algo.{key} must be a number >= 0, got {v!r}")
        for key in ("exploration_decay", "exploration_decay_every"):  # ranges: the noise module
            v = getattr(self, key)
            _need(
                isinstance(v, (int, float)) and not isinstance(v, bool),
                f"algo.{key} must be a number, got {v!r}",
            )
        for key in ("actor_hidden", "critic_hidden"):
            h = getattr(self, key)
            _need(
                isinstance(h, (list, tuple)) and all(_is_int(x) and x >= 1 for x in h),
                f"algo.{key} must be a list of positive integers (layer widths), got {h!r}",
            )
            _need(len(h) >= 1, f"algo.{key} must name at least one hidden layer, got {h!r}")
        _need(
            self.loss_function in LOSS_FUNCTIONS,
            f"algo.loss_function must be one of {LOSS_FUNCTIONS}, got {self.loss_function!r}",
        )
        for key in ("critic_layer_norm", "actor_tie_sides"):
            v = getattr(self, key)
            _need(isinstance(v, bool), f"algo.{key} must be true or false, got {v!r}")
        m = self.actor_mirror
        _need(
            is_mirror_mode(m),
            f"algo.actor_mirror must be true, false or obstacle_free, got {m!r}",
        )
        for key in ("mirror_augment", "track_swap_augment"):
            p = getattr(self, key)
            _need(
                _is_num(p) and 0 <= p <= 1,
                f"algo.{key} must be a probability in [0, 1], got {p!r}",
            )
        _need(
            _is_num(self.per_alpha) and 0 <= self.per_alpha <= 1,
            "algo.per_alpha must be a number in [0, 1] (0 = uniform replay), got "
            f"{self.per_alpha!r}",
        )
        for key in ("per_beta", "per_beta_final"):
            b = getattr(self, key)
            _need(_is_num(b) and 0 <= b <= 1, f"algo.{key} must be a number in [0, 1], got {b!r}")
        if self.exploration_env_scales is not None:
            check_env_scales(self.exploration_env_scales, self.num_envs)
        check_env_scale_scope(self.exploration_env_scales_scope)
        _need(
            self.exploration_env_scales is not None or self.exploration_env_scales_scope == "all",
            "algo.exploration_env_scales_scope="
            f"{self.exploration_env_scales_scope} needs algo.exploration_env_scales=[lo, hi]",
        )
        _need(
            self.mirror_augment_scope in MIRROR_SCOPES,
            "algo.mirror_augment_scope must be all or obstacle_free, got "
            f"{self.mirror_augment_scope!r}",
        )

        _need(
            self.lr_schedule in LR_SCHEDULES,
            f"algo.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}",
        )
        f = self.lr_final_factor
        _need(
            _is_num(f) and 0 <= f <= 1,
            f"algo.lr_final_factor must be a number in [0, 1], got {f!r}",
        )
        _need(
            isinstance(self.schedule_tau, bool),
            f"algo.schedule_tau must be true or false, got {self.schedule_tau!r}",
        )

    def _check_pipeline(self) -> None:
        _need(
            self.matmul_precision in PRECISIONS,
            f"algo.matmul_precision must be one of {PRECISIONS}, got {self.matmul_precision!r}",
        )
        dev = str(self.device)
        _need(
            dev == "cpu" or dev.startswith("cuda"),
            f"algo.device must be cpu or cuda[:i], got {dev!r}",
        )
        threads = self.num_threads
        _need(
            threads is None or (_is_int(threads) and threads >= 1),
            f"algo.num_threads must be null or an integer >= 1, got {threads!r}",
        )
        chunk = self.sample_chunk
        _need(
            _is_int(chunk) and chunk >= 1,
            f"algo.sample_chunk must be an integer >= 1, got {chunk!r}",
        )
        step = self.env_compile_step
        _need(
            isinstance(step, (bool, str)) and step in ENV_COMPILE_STEPS,
            f"algo.env_compile_step must be true, false or auto, got {step!r}",
        )
        _need(
            isinstance(self.fused_adam, bool),
            f"algo.fused_adam must be true or false, got {self.fused_adam!r}",
        )
        _need(
            isinstance(self.compile, (bool, Mapping)),
            "algo.compile must be true, false or a mapping of torch.compile options, got "
            f"{self.compile!r}",
        )
        _need(
            self.lr_schedule == "constant" or not self.compile,
            f"algo.lr_schedule={self.lr_schedule} cannot run with algo.compile (every new rate "
            "would recompile the update); set algo.compile=false or algo.lr_schedule=constant",
        )

    def _normalise(self) -> None:
        """Plain Python types: float rates, tuple widths, ``str`` device, ``dict`` compile."""
        put = object.__setattr__
        for key in (
            "gamma",
            "actor_lr",
            "critic_lr",
            "tau",
            "policy_noise",
            "noise_clip",
            "exploration_sigma",
            "exploration_decay",
            "exploration_decay_every",
            "exploration_sigma_min",
            "updates_per_frame",
            "lr_final_factor",
        ):
            put(self, key, float(getattr(self, key)))
        put(self, "actor_hidden", tuple(int(x) for x in self.actor_hidden))
        put(self, "critic_hidden", tuple(int(x) for x in self.critic_hidden))
        put(self, "device", str(self.device))
        if self.exploration_env_scales is not None:
            scales = tuple(float(x) for x in self.exploration_env_scales)
            put(self, "exploration_env_scales", scales)
        if isinstance(self.compile, Mapping):
            put(self, "compile", dict(self.compile))

    @property
    def frames_per_batch(self) -> int:
        """Env frames per collector batch: ``num_envs * steps_per_batch``."""
        return self.num_envs * self.steps_per_batch

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | AlgoConfig | None) -> AlgoConfig:
        """From the composed ``algo`` section (unknown keys raise, naming them)."""
        return _from_mapping(cls, data, "algo")


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Length, logging, checkpoint and validation schedule of a run (``train:`` block).

    ``validation`` holds the parsed ``train.validation`` block while validation is on
    (``validate_every_frames`` > 0) and is ``None`` when it is off (the block is then not read,
    as before).
    """

    log_every_frames: int
    episodes: int | None = None
    frames: int | None = None
    max_minutes: float | None = None
    rate_window: int = 100
    checkpoint_every_minutes: float | None = None
    checkpoint_every_frames: int | None = None
    save_buffer: bool = True
    trajectory_every: int = 0
    export: bool = True
    progress: bool = True
    validate_every_frames: int | None = None
    deploy_actor: str = "online"
    deploy_mirror: bool | str = False
    deploy_throttle: bool | str = False
    deploy_balance_bearing: tuple[float, float] | list[float] = BALANCE_BEARING
    validation_snapshots: bool = False
    validation: ValidationSettings | Mapping[str, Any] | None = None
    population: int | str = AUTO
    population_jobs: int | None = None
    population_rank: str = "targets"
    population_rank_trials: int = 500
    population_rank_seed: int = 1000003

    def __post_init__(self) -> None:
        self._check_length()
        self._check_schedule()
        if self.validate_every:
            from deepsea_rl.validation import ValidationSettings

            v = self.validation
            if not isinstance(v, ValidationSettings):
                v = ValidationSettings.from_mapping(v)
            object.__setattr__(self, "validation", v)
        else:
            object.__setattr__(self, "validation", None)

    def _check_length(self) -> None:
        ep, fr, mins = self.episodes, self.frames, self.max_minutes
        _need(
            ep is None or (_is_int(ep) and ep >= 1),
            f"train.episodes must be null or >= 1, got {ep!r}",
        )
        _need(
            fr is None or (_is_int(fr) and fr >= 1),
            f"train.frames must be null or >= 1, got {fr!r}",
        )
        _need(
            mins is None or (_is_num(mins) and mins > 0),
            f"train.max_minutes must be null or > 0, got {mins!r}",
        )
        _need(
            ep is not None or fr is not None or mins is not None,
            "set a training length: train.episodes, train.frames or train.max_minutes",
        )
        _need(
            _is_int(self.log_every_frames) and self.log_every_frames >= 1,
            f"train.log_every_frames must be an integer >= 1, got {self.log_every_frames!r}",
        )

    def _check_schedule(self) -> None:
        window = self.rate_window
        _need(
            _is_int(window) and window >= 1,
            f"train.rate_window must be an integer >= 1, got {window!r}",
        )
        every = self.trajectory_every
        _need(
            _is_int(every) and every >= 0,
            f"train.trajectory_every must be an integer >= 0 (0 = off), got {every!r}",
        )
        val = self.validate_every_frames
        _need(
            val is None or (_is_int(val) and val >= 0),
            f"train.validate_every_frames must be null or an integer >= 0 (0 = off), got {val!r}",
        )
        _need(
            self.deploy_actor in DEPLOY_ACTORS,
            f"train.deploy_actor must be online or target, got {self.deploy_actor!r}",
        )
        _need(
            is_mirror_mode(self.deploy_mirror),
            f"train.deploy_mirror must be false, true or obstacle_free, got {self.deploy_mirror!r}",
        )
        for key in ("progress", "save_buffer", "export", "validation_snapshots"):
            v = getattr(self, key)
            _need(isinstance(v, bool), f"train.{key} must be true or false, got {v!r}")
        throttle = self.deploy_throttle
        _need(
            is_throttle_mode(throttle),
            f"train.deploy_throttle must be true, false or balanced, got {throttle!r}",
        )
        check_bearing_band(self.deploy_balance_bearing, "train.deploy_balance_bearing")
        pop, jobs = self.population, self.population_jobs
        _need(
            pop == AUTO or (_is_int(pop) and pop >= 1),
            f"train.population must be auto or an integer >= 1, got {pop!r}",
        )
        _need(
            jobs is None or (_is_int(jobs) and jobs >= 1),
            f"train.population_jobs must be null or an integer >= 1, got {jobs!r}",
        )
        check_rank_settings(
            self.population_rank, self.population_rank_trials, self.population_rank_seed
        )
        ck_frames, ck_min = self.checkpoint_every_frames, self.checkpoint_every_minutes
        _need(
            ck_frames is None or (_is_int(ck_frames) and ck_frames >= 0),
            f"train.checkpoint_every_frames must be null or an integer >= 0, got {ck_frames!r}",
        )
        _need(
            ck_min is None or (_is_num(ck_min) and ck_min >= 0),
            f"train.checkpoint_every_minutes must be null or a number >= 0, got {ck_min!r}",
        )

    @property
    def by_episodes(self) -> bool:
        """Whether the run is measured in episodes (``train.episodes`` set) or in frames."""
        return self.episodes is not None

    @property
    def validate_every(self) -> int:
        """``validate_every_frames`` as an int, 0 = validation off."""
        return int(self.validate_every_frames or 0)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | TrainConfig | None) -> TrainConfig:
        """From the composed ``train`` section (unknown keys raise, naming them)."""
        return _from_mapping(cls, data, "train")
