"""TD3 + Dynamic Multi-Step Update training loop (SPEC §5) on the batched ``MiningEnv``.

Pipeline (small factories, in the spirit of TorchRL's ``sota-implementations/td3``)::

    MiningEnv [num_envs]  --Collector(exploration policy, frames_per_batch = num_envs * T)-->
    batch [num_envs, T]   --rb.extend (n-step DMSU transform)-->  replay buffer
    rb.sample             --TD3Loss.value_loss / actor_loss-->   two Adams + Polyak targets

- the first ``algo.warmup_frames`` env frames use uniform random actions in ``[-1, 1]`` and no
  updates; afterwards every collected frame owes ``algo.updates_per_frame`` TD3 updates (paid
  after each collector batch; the actor moves every ``algo.policy_delay``-th update);
- the exploration σ decays with the env frames (``σ0 · 0.9^(t/5000)``);
- training stops after ``train.episodes`` completed episodes or ``train.frames`` env frames
  (whichever is set; both: the first reached), or after ``train.max_minutes``, or on
  SIGINT/SIGTERM (a checkpoint is written first);
- a run directory receives ``resolved_config.yaml``, logs (``<logger.exp_name>/scalars/*.csv``
  for the CSV logger), ``checkpoints/{last,final}.pt`` (+ actor-only snapshots
  ``checkpoints/actor_<frames>.pt``), ``episodes/`` (memory-mapped TensorDict of completed
  episodes), ``trajectories/`` (optional), ``actor_exported.pt2`` and ``summary.json``.

Entry points: :func:`train` (takes the composed Hydra config; ``train.py`` is the Hydra app) and
:func:`build` (the pieces, for notebooks and benchmarks). :func:`validate_config` turns the
``algo`` / ``train`` sections into the typed :class:`~deepsea_rl.train_config.AlgoConfig` /
:class:`~deepsea_rl.train_config.TrainConfig` the trainer reads.
"""

from __future__ import annotations

import copy
import json
import signal
import time
import warnings
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector

from deepsea_rl.agent import (
    ExponentialGaussianModule,
    actor_update_due,
    make_actor,
    make_critics,
    make_exploration_policy,
    make_optimizers,
    make_target_updater,
    make_td3_loss,
    make_update_fn,
    mirror_actor,
    target_actor_state,
    throttle_actor,
    unthrottle_actor,
)
from deepsea_rl.checkpoint import (
    CheckpointError,
    actor_payload,
    check_config_compatible,
    load_training_checkpoint,
    save_checkpoint,
)
from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv
from deepsea_rl.evaluation.metrics import OUTCOMES as OUTCOME_NAMES
from deepsea_rl.evaluation.metrics import classify_outcome
from deepsea_rl.keys import DONE, TERMINAL
from deepsea_rl.logging_utils import PhaseTimer, close_logger, make_logger
from deepsea_rl.observation import observation_dim, observed_obstacles_of
from deepsea_rl.population import AUTO, resolve_size, train_population
from deepsea_rl.replay import (
    augment_by_symmetry,
    is_prioritized,
    make_replay_buffer,
    sample_fields,
    sampler_generator,
    set_priority_beta,
    update_priorities,
)
from deepsea_rl.schedule import schedule_factor
from deepsea_rl.train_config import DEPLOY_ACTORS, AlgoConfig, TrainConfig

__all__ = [
    "BUFFER_KEYS",
    "OUTCOMES",
    "Components",
    "Counters",
    "EpisodeTracker",
    "build",
    "make_collector",
    "train",
    "validate_config",
]

#: Outcome codes of an episode summary (``outcome`` field): the evaluation's rule and codes
#: (success 0, collision 1, timeout 2; an ended episode is never "unfinished").
OUTCOMES = OUTCOME_NAMES
#: What the replay buffer stores of a collector batch (the rest is logged, not learned from).
BUFFER_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", DONE),
    ("next", TERMINAL),
)
#: Config keys that a resumed run must share with its checkpoint.
RESUME_KEYS = (
    "algo.actor_hidden",
    "algo.critic_hidden",
    "algo.nstep",
    "algo.gamma",
    "algo.critic_layer_norm",
    "algo.actor_tie_sides",
    "algo.actor_mirror",
    "algo.buffer_size",
    "algo.num_envs",
)

# We sample ``k * batch_size`` rows at once on purpose (one call for k updates).
warnings.filterwarnings("ignore", message="Got conflicting batch_sizes in constructor")
# ``${deepsea_trunc:text,n}``: conf/config.yaml cuts multirun sub-dir names with it.
OmegaConf.register_new_resolver("deepsea_trunc", lambda s, n: str(s)[: int(n)], replace=True)


# ---------------------------------------------------------------------------- validation
def validate_config(cfg: Mapping[str, Any]) -> tuple[AlgoConfig, TrainConfig]:
    """The typed ``(algo, train)`` settings of a composed config (plain nested dict).

    Raises ``ValueError`` naming the first bad setting: :class:`AlgoConfig` and
    :class:`TrainConfig` (:mod:`deepsea_rl.train_config`) check their sections, unknown keys
    included; this adds what spans sections or the machine (CUDA, ``env.num_envs``, ``seed``).
    """
    algo = AlgoConfig.from_mapping(cfg.get("algo"))
    if algo.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"algo.device={algo.device} but CUDA is not available")
    env = cfg.get("env")
    env_n = env.get("num_envs") if isinstance(env, Mapping) else None
    if env_n not in (None, algo.num_envs):
        raise ValueError(
            f"env.num_envs={env_n} differs from algo.num_envs={algo.num_envs}; set the number "
            "of training envs with algo.num_envs"
        )
    train_cfg = TrainConfig.from_mapping(cfg.get("train"))
    seed = cfg.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    return algo, train_cfg


# ---------------------------------------------------------------------------- components
@dataclass
class Counters:
    """Progress counters (saved in checkpoints; a resumed run continues them)."""

    frames: int = 0
    updates: int = 0
    episodes: int = 0
    batches: int = 0
    update_debt: float = 0.0
    train_seconds: float = 0.0
    best_score: float = float("-inf")  # validation score of checkpoints/best.pt
    best_frames: int = -1  # env frames at which best.pt was validated (-1: none yet)


@dataclass
class Components:
    """Everything :func:`build` makes (no collector: it is made once the state is restored).

    ``exploration`` is the noise module of ``policy`` (its ``step(frames)`` advances σ; its
    ``state_dict`` is checkpointed); ``algo`` the typed settings they were built from.
    """

    env: MiningEnv
    actor: Any
    policy: Any
    loss: Any
    target_updater: Any
    actor_optimizer: torch.optim.Optimizer
    critic_optimizer: torch.optim.Optimizer
    replay_buffer: Any
    update_fn: Any
    env_config: EnvConfig
    device: torch.device
    exploration: ExponentialGaussianModule
    algo: AlgoConfig
    extra: dict = field(default_factory=dict)


def _env_config(cfg: Mapping[str, Any]) -> EnvConfig:
    from deepsea_rl.hydra_config import env_config_from_hydra

    env_cfg = env_config_from_hydra(cfg)
    env_cfg.num_envs = int(cfg["algo"]["num_envs"])
    return env_cfg


def _make_learner(
    algo: AlgoConfig, device: torch.device, obs_dim: int = 12
) -> tuple[Any, Any, Any]:
    """``(actor, TD3 loss, exploration policy)`` on ``device`` (draws the initial weights) for
    observations of width ``obs_dim`` (12, more with ``env.observed_obstacles > 1``)."""
    actor = make_actor(
        obs_dim,
        hidden=algo.actor_hidden,
        tie_sides=algo.actor_tie_sides,
        mirror=algo.actor_mirror,
    ).to(device)
    critics = make_critics(obs_dim, hidden=algo.critic_hidden, layer_norm=algo.critic_layer_norm)
    critics = [c.to(device) for c in critics]
    loss = make_td3_loss(
        actor,
        critics,
        gamma=algo.gamma,
        policy_noise=algo.policy_noise,
        noise_clip=algo.noise_clip,
        loss_function=algo.loss_function,
    )
    policy = make_exploration_policy(
        actor,
        sigma_init=algo.exploration_sigma,
        decay_base=algo.exploration_decay,
        decay_every=algo.exploration_decay_every,
        sigma_min=algo.exploration_sigma_min,
        env_scales=algo.exploration_env_scales,
        num_envs=algo.num_envs,
        env_scale_scope=algo.exploration_env_scales_scope,
    ).to(device)
    return actor, loss, policy


def build(cfg: Mapping[str, Any]) -> Components:
    """Env, actor, exploration policy, TD3 loss, optimizers, replay buffer and update function.

    Seeds torch with ``cfg.seed`` first (network init), the env with ``seed`` and the replay
    sampler with ``seed + 1``. ``cfg["algo"]`` is read as an :class:`AlgoConfig`.
    """
    algo = AlgoConfig.from_mapping(cfg["algo"])
    seed = int(cfg["seed"])
    device = torch.device(algo.device)
    torch.manual_seed(seed)
    env_cfg = _env_config(cfg)
    env = MiningEnv(env_cfg, seed=seed, device=device, compile_step=algo.env_compile_step)
    actor, loss, policy = _make_learner(algo, device, env.observation_dim)
    updater = make_target_updater(loss, tau=algo.tau)
    actor_opt, critic_opt = make_optimizers(
        loss, algo.actor_lr, algo.critic_lr, fused=algo.fused_adam
    )
    rb = make_replay_buffer(
        algo.buffer_size,
        algo.batch_size,
        algo.nstep,
        algo.gamma,
        algo.num_envs,
        device=device,
        seed=seed + 1,
        per_alpha=algo.per_alpha,
        per_beta=algo.per_beta,
    )
    update_fn = make_update_fn(
        loss, actor_opt, critic_opt, updater, compile=algo.compile, impl=algo.update_impl
    )
    return Components(
        env=env,
        actor=actor,
        policy=policy,
        loss=loss,
        target_updater=updater,
        actor_optimizer=actor_opt,
        critic_optimizer=critic_opt,
        replay_buffer=rb,
        update_fn=update_fn,
        env_config=env_cfg,
        device=device,
        exploration=policy[1],  # make_exploration_policy: (actor, noise module)
        algo=algo,
    )


def make_collector(comp: Components, cfg: Mapping[str, Any], frames_done: int) -> Collector:
    """TorchRL ``Collector`` over the exploration policy; random actions until the warm-up ends."""
    algo = AlgoConfig.from_mapping(cfg["algo"])
    fpb = algo.frames_per_batch
    warm = max(0, algo.warmup_frames - frames_done)
    warm = -(-warm // fpb) * fpb  # whole batches (the collector would round up and warn)
    return Collector(
        comp.env,
        comp.policy,
        frames_per_batch=fpb,
        total_frames=-1,
        init_random_frames=warm if warm > 0 else None,
        device=comp.device,
        auto_register_policy_transforms=False,
    )


# ---------------------------------------------------------------------------- episodes
class EpisodeTracker:
    """Per-env running sums over collector batches -> completed-episode summaries.

    Reads ``("next", ...)`` ``reward``, ``done``, ``speed``, ``target_distance``, ``scenario``
    and the ``events`` flags at done steps. :meth:`table` is a ``TensorDict`` of all completed
    episodes with ``return``, ``length``, ``outcome`` (index into :data:`OUTCOMES`),
    ``scenario``, ``mean_speed``, ``final_distance``, ``env`` and ``end_frame``.
    """

    FIELDS = {
        "return": torch.float32,
        "length": torch.int64,
        "outcome": torch.int64,
        "scenario": torch.int64,
        "mean_speed": torch.float32,
        "final_distance": torch.float32,
        "env": torch.int64,
        "end_frame": torch.int64,
    }

    def __init__(self, num_envs: int, window: int = 100, trajectory_every: int = 0) -> None:
        self.num_envs = num_envs
        self.window = deque(maxlen=window)  # (outcome, return, length, speed) of recent episodes
        self._ret = torch.zeros(num_envs, dtype=torch.float64)
        self._len = torch.zeros(num_envs, dtype=torch.int64)
        self._speed = torch.zeros(num_envs, dtype=torch.float64)
        self._chunks: list[dict[str, torch.Tensor]] = []
        self.count = 0
        self.trajectory_every = int(trajectory_every)
        self._traj: list[TensorDictBase] = []
        self._env0_episodes = 0
        self.trajectories: list[tuple[int, TensorDictBase]] = []  # (episode index, steps)

    def reset_partial(self) -> None:
        """Forget the running (unfinished) episodes, e.g. after the envs were reset."""
        self._ret.zero_()
        self._len.zero_()
        self._speed.zero_()
        self._traj = []

    def update(self, batch: TensorDictBase, frames_before: int) -> list[dict[str, torch.Tensor]]:
        """Consume a ``[num_envs, T]`` batch; returns the summaries of episodes ended in it."""
        nxt = batch.get("next")
        reward = nxt.get("reward")[..., 0].to("cpu", torch.float64)
        done = nxt.get(DONE)[..., 0].to("cpu")
        speed = nxt.get("speed")[..., 0].to("cpu", torch.float64)
        dist = nxt.get("target_distance")[..., 0].to("cpu")
        scen = nxt.get("scenario")[..., 0].to("cpu")
        ev = nxt.get("events")
        goal = ev.get("goal")[..., 0].to("cpu")
        coll = ev.get("collision")[..., 0].to("cpu")
        tout = ev.get("timeout")[..., 0].to("cpu")
        n, T = reward.shape
        ended = []
        for t in range(T):
            self._ret += reward[:, t]
            self._len += 1
            self._speed += speed[:, t]
            d = done[:, t]
            if self.trajectory_every:
                self._record_traj(batch, t, bool(d[0]))
            if not bool(d.any()):
                continue
            idx = d.nonzero().squeeze(-1)
            outcome = classify_outcome(goal[idx, t], coll[idx, t], tout[idx, t])
            rec = {
                "return": self._ret[idx].float(),
                "length": self._len[idx].clone(),
                "outcome": outcome,
                "scenario": scen[idx, t].long(),
                "mean_speed": (self._speed[idx] / self._len[idx]).float(),
                "final_distance": dist[idx, t].float(),
                "env": idx.clone(),
                "end_frame": frames_before + (t + 1) * n - (n - 1 - idx),
            }
            ended.append(rec)
            self._chunks.append(rec)
            self.count += idx.numel()
            for j in range(idx.numel()):
                self.window.append(
                    (
                        int(outcome[j]),
                        float(rec["return"][j]),
                        int(rec["length"][j]),
                        float(rec["mean_speed"][j]),
                    )
                )
            self._ret[idx] = 0
            self._len[idx] = 0
            self._speed[idx] = 0
        return ended

    def _record_traj(self, batch: TensorDictBase, t: int, done0: bool) -> None:
        step = batch[0, t]
        self._traj.append(
            TensorDict(
                {
                    "pose": step.get(("next", "pose")),
                    "action": step.get("action"),
                    "reward": step.get(("next", "reward")),
                    "speed": step.get(("next", "speed")),
                    "target": step.get(("next", "target")),
                    "target_distance": step.get(("next", "target_distance")),
                    "obstacle_distance": step.get(("next", "obstacle_distance")),
                },
                [],
            ).cpu()
        )
        if done0:
            if self._env0_episodes % self.trajectory_every == 0:
                self.trajectories.append((self.count, torch.stack(self._traj)))
            self._env0_episodes += 1
            self._traj = []

    def rates(self) -> dict[str, float]:
        """Window statistics: success / collision / timeout rates, mean return, length, speed."""
        if not self.window:
            return {}
        w = list(self.window)
        k = len(w)
        return {
            "success_rate": sum(o == 0 for o, *_ in w) / k,
            "collision_rate": sum(o == 1 for o, *_ in w) / k,
            "timeout_rate": sum(o == 2 for o, *_ in w) / k,
            "episode_return_window": sum(r for _, r, _, _ in w) / k,
            "episode_length_window": sum(n for _, _, n, _ in w) / k,
            "mean_speed_window": sum(s for *_, s in w) / k,
        }

    def table(self) -> TensorDict:
        """All completed episodes as a 1-D ``TensorDict`` (chronological within each batch)."""
        if self._chunks:
            data = {k: torch.cat([c[k] for c in self._chunks]) for k in self.FIELDS}
        else:
            data = {k: torch.zeros(0, dtype=dt) for k, dt in self.FIELDS.items()}
        n = data["return"].shape[0]
        return TensorDict(data, batch_size=[n])

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Completed episodes (the running partial sums are not kept)."""
        return dict(self.table().items())

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore completed episodes and the rate window from :meth:`state_dict`."""
        if not state or len(state["return"]) == 0:
            return
        rec = {k: torch.as_tensor(state[k]) for k in self.FIELDS}
        self._chunks = [rec]
        self.count = int(rec["return"].shape[0])
        for j in range(max(0, self.count - self.window.maxlen), self.count):
            self.window.append(
                (
                    int(rec["outcome"][j]),
                    float(rec["return"][j]),
                    int(rec["length"][j]),
                    float(rec["mean_speed"][j]),
                )
            )


# ---------------------------------------------------------------------------- training
class _StopRequest:
    """SIGINT/SIGTERM handler: the first signal asks the loop to checkpoint and stop."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def __call__(self, signum: int, frame: Any) -> None:
        if self.signum is not None:  # second signal: give up at once
            raise KeyboardInterrupt
        self.signum = signum

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self)
            except ValueError:  # not the main thread (e.g. some launchers): no handler
                pass

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


def _run_dir(run_dir: str | Path | None) -> Path:
    if run_dir is not None:
        return Path(run_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except Exception:
        return Path.cwd()


def _plain_cfg(cfg: Any) -> dict[str, Any]:
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return json.loads(json.dumps(cfg))


@dataclass
class _FrameSchedule:
    """Due once the env-frame counter reaches the next multiple of ``every`` (0: never)."""

    every: int
    next: int = 0

    @classmethod
    def after(cls, every: int, frames: int) -> _FrameSchedule:
        """The schedule whose first event is the first multiple of ``every`` above ``frames``."""
        schedule = cls(int(every or 0))
        schedule.advance(frames)
        return schedule

    def due(self, frames: int) -> bool:
        return self.every > 0 and frames >= self.next

    def advance(self, frames: int) -> None:
        """Move the next event past ``frames`` (after it was handled)."""
        if self.every > 0:
            self.next = (frames // self.every + 1) * self.every


@dataclass
class _CheckpointSchedule:
    """Periodic ``last.pt``: every ``train.checkpoint_every_frames`` and/or ``_minutes``."""

    frames: _FrameSchedule
    minutes: float | None
    last: float  # time.perf_counter() of the last checkpoint (or of the start)

    def due(self, frames: int) -> bool:
        if self.frames.due(frames):
            return True
        return bool(self.minutes) and time.perf_counter() - self.last >= 60 * self.minutes

    def written(self, frames: int) -> None:
        self.last = time.perf_counter()
        self.frames.advance(frames)


@dataclass(frozen=True)
class _RunStart:
    """Counters and clock when :meth:`_Trainer.run` started (for rates and the wall time)."""

    frames: int
    updates: int
    time: float


class _Trainer:
    def __init__(
        self, cfg: dict[str, Any], run_dir: Path, algo: AlgoConfig, train_cfg: TrainConfig
    ) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.algo, self.train = algo, train_cfg
        if algo.lr_schedule != "constant" and train_cfg.frames is None:
            raise ValueError(
                f"algo.lr_schedule={algo.lr_schedule} decays over train.frames, which is null; "
                "set train.frames (the schedule's length in env frames) or "
                "algo.lr_schedule=constant"
            )
        self.comp = build(cfg)
        self.counters = Counters()
        self.tracker = EpisodeTracker(
            algo.num_envs, train_cfg.rate_window, train_cfg.trajectory_every
        )
        # the actor that validation scores and that best.pt / final.pt / snapshots / export hold
        self._deployed = (
            copy.deepcopy(self.comp.actor) if train_cfg.deploy_actor == "target" else None
        )
        # train.deploy_mirror: what validation scores and the files hold is the chosen actor
        # seen through the mirror (a view sharing its weights; training is untouched)
        # (an actor trained with algo.actor_mirror is already equivariant off obstacles, so the
        # deployment mirror would change nothing there: it is not applied twice)
        self._deploy_mirror = False if algo.actor_mirror else train_cfg.deploy_mirror
        base = self.comp.actor if self._deployed is None else self._deployed
        self._deployed_view = mirror_actor(base, self._deploy_mirror)
        # train.deploy_throttle: ... and driven at full throttle while no obstacle is detected
        self._deployed_view = throttle_actor(
            self._deployed_view, train_cfg.deploy_throttle, train_cfg.deploy_balance_bearing
        )
        self.resumed_from: str | None = None
        if cfg.get("resume"):
            self._resume(cfg["resume"])
        self.stats = self._zero_stats()
        self.timer = PhaseTimer()
        self.saved_trajectories = 0
        self.validate_every = train_cfg.validate_every
        self.validation_set = None
        self._last_val_frames = -1
        if self.validate_every:
            from deepsea_rl.validation import build_validation_set

            self.validation_set = build_validation_set(train_cfg.validation, self.comp.env_config)
        self.rate_factor = 1.0

    # -------------------------------------------------------------- state
    def deployed_actor(self) -> torch.nn.Module:
        """The actor a user gets (``train.deploy_actor``): the online actor, or a copy holding
        the TD3 target actor's weights (its Polyak average, rate ``algo.tau``), refreshed now;
        with ``train.deploy_mirror`` made left-right equivariant (:func:`mirror_actor`) and with
        ``train.deploy_throttle`` at full throttle off obstacles (:func:`throttle_actor`)."""
        if self._deployed is not None:
            self._deployed.load_state_dict(target_actor_state(self.comp.loss))
        return self._deployed_view

    def _zero_stats(self) -> dict[str, Any]:
        z = torch.zeros((), device=self.comp.device)
        return {
            "loss_qvalue": z.clone(),
            "loss_actor": z.clone(),
            "q_value": z.clone(),
            "target_value": z.clone(),
            "n": 0,
            "n_actor": 0,
            "frames": 0,
            "updates": 0,
            "returns": [],
            "lengths": [],
        }

    def _rng_state(self) -> dict[str, Any]:
        rb_rng = sampler_generator(self.comp.replay_buffer)
        state = {
            "torch": torch.get_rng_state(),
            "env": self.comp.env.generator.get_state(),
            "buffer": rb_rng.get_state() if rb_rng is not None else None,
        }
        if self.comp.device.type == "cuda":
            state["cuda"] = torch.cuda.get_rng_state(self.comp.device)
        return state

    def payload(self, full: bool = True, which: str | None = None) -> dict[str, Any]:
        """Checkpoint dict (``deepsea_rl.checkpoint/1``); ``full=False``: actor-only snapshot.

        ``which`` (``"online"`` / ``"target"``, actor-only snapshots) picks the actor to hold;
        ``None`` holds the deployed one (``train.deploy_actor``).
        """
        c = self.comp
        which = which or self.train.deploy_actor
        if which == self.train.deploy_actor:
            actor = self.deployed_actor()
        elif which == "online":
            actor = mirror_actor(c.actor, self._deploy_mirror)
        elif which == "target":
            actor = copy.deepcopy(c.actor)
            actor.load_state_dict(target_actor_state(c.loss))
            actor = mirror_actor(actor, self._deploy_mirror)
        else:
            raise ValueError(f"payload(which=...) must be online or target, got {which!r}")
        data = actor_payload(  # the file holds the unthrottled weights and actor_spec.throttle
            unthrottle_actor(actor),
            list(self.algo.actor_hidden),
            self.cfg,
            obs_dim=observation_dim(self.comp.env_config.observed_obstacles),
            tie_sides=self.algo.actor_tie_sides,
            mirror=self._deploy_mirror or self.algo.actor_mirror,
            throttle=self.train.deploy_throttle,
            balance_bearing=self.train.deploy_balance_bearing,
        )
        data.update(
            deployed_actor=which,
            frames=self.counters.frames,
            updates=self.counters.updates,
            episodes=self.counters.episodes,
        )
        if not full:
            return data
        rb_state = c.replay_buffer.state_dict() if self.train.save_buffer else None
        data["training"] = {
            "loss": c.loss.state_dict(),
            "actor_optimizer": c.actor_optimizer.state_dict(),
            "critic_optimizer": c.critic_optimizer.state_dict(),
            "exploration": c.exploration.state_dict(),
            "counters": asdict(self.counters),
            "rng": self._rng_state(),
            "replay_buffer": rb_state,
            "episodes": self.tracker.state_dict(),
            "critic_spec": {"hidden": list(self.algo.critic_hidden)},
        }
        return data

    def _resume(self, resume: str | Path) -> None:
        unsafe = self.cfg.get("allow_unsafe", False)
        if not isinstance(unsafe, bool):
            raise ValueError(f"allow_unsafe must be true or false, got {unsafe!r}")
        file, data = load_training_checkpoint(
            resume, map_location=self.comp.device, allow_unsafe=unsafe
        )
        check_config_compatible(data["config"], self.cfg, RESUME_KEYS, file)
        saved_width = data["actor_spec"].get("obs_dim", observation_dim(1))
        width = observation_dim(self.comp.env_config.observed_obstacles)
        if saved_width != width:  # older checkpoints lack env.observed_obstacles: 12 wide
            raise CheckpointError(
                f"checkpoint {str(file)!r} was trained on a {saved_width}-value observation, this "
                f"run's env.observed_obstacles={self.comp.env_config.observed_obstacles} gives "
                f"{width}; resume with env.observed_obstacles="
                f"{observed_obstacles_of(saved_width)}"
            )
        for group in ("env", "robot", "soil", "noise", "reward"):
            try:
                check_config_compatible(data["config"], self.cfg, (group,), file)
            except CheckpointError as diff:
                warnings.warn(f"resuming with a different `{group}` config: {diff}", stacklevel=2)
        self._restore(data["training"], file)
        self.resumed_from = str(file)

    def _restore(self, tr: Mapping[str, Any], file: Path) -> None:
        """Load a checkpoint's ``training`` part into the components, counters and RNGs."""
        c = self.comp
        what = "?"
        try:
            what = "loss (actor / critics / targets)"
            c.loss.load_state_dict(tr["loss"])
            what = "actor optimizer"
            c.actor_optimizer.load_state_dict(tr["actor_optimizer"])
            what = "critic optimizer"
            c.critic_optimizer.load_state_dict(tr["critic_optimizer"])
            what = "exploration module"
            c.exploration.load_state_dict(tr["exploration"])
            what = "replay buffer"
            if tr["replay_buffer"] is not None:
                c.replay_buffer.load_state_dict(tr["replay_buffer"])
            what = "counters"
            self.counters = Counters(**tr["counters"])
            what = "episode table"
            self.tracker.load_state_dict(tr["episodes"])
            what = "RNG states"
            rng = tr["rng"]
            torch.set_rng_state(rng["torch"].cpu())
            c.env.generator.set_state(rng["env"].cpu())
            rb_rng = sampler_generator(c.replay_buffer)  # after load_state_dict: may be new
            if rng.get("buffer") is not None and rb_rng is not None:
                rb_rng.set_state(rng["buffer"].cpu())
            if "cuda" in rng and c.device.type == "cuda":
                torch.cuda.set_rng_state(rng["cuda"].cpu(), c.device)
        except (RuntimeError, KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"checkpoint {str(file)!r}: cannot restore the {what} "
                f"({type(exc).__name__}: {str(exc).splitlines()[0][:300]})"
            ) from None

    # -------------------------------------------------------------- loop pieces
    def _done(self, t_start: float) -> str | None:
        t, c = self.train, self.counters
        if t.episodes is not None and c.episodes >= t.episodes:
            return "episodes"
        if t.frames is not None and c.frames >= t.frames:
            return "frames"
        if t.max_minutes is not None and time.perf_counter() - t_start >= 60 * t.max_minutes:
            return "max_minutes"
        return None

    def _collected(self, data: TensorDictBase, stop: _StopRequest) -> tuple[int, int]:
        """Account for one collector batch, store it, pay the updates it owes.

        Returns ``(env frames, episodes completed)`` of the batch.
        """
        c = self.comp
        n_frames = data.numel()
        frames_before = self.counters.frames
        self.counters.frames += n_frames
        self.counters.batches += 1
        self.stats["frames"] += n_frames
        c.exploration.step(n_frames)
        with self.timer("episodes"):
            ended = self.tracker.update(data, frames_before)
        for rec in ended:
            self.stats["returns"].extend(rec["return"].tolist())
            self.stats["lengths"].extend(rec["length"].tolist())
        n_done = sum(len(r["return"]) for r in ended)
        self.counters.episodes += n_done
        with self.timer("buffer"):
            c.replay_buffer.extend(data.select(*BUFFER_KEYS))
        warm = self.counters.frames <= self.algo.warmup_frames
        if not warm and len(c.replay_buffer) >= self.algo.batch_size:
            self._apply_rate_schedule()
            self.counters.update_debt += n_frames * self.algo.updates_per_frame
            n_up = int(self.counters.update_debt)
            self.counters.update_debt -= n_up
            self._updates(n_up, stop)
        return n_frames, n_done

    def _apply_rate_schedule(self) -> None:
        """Set the learning rates (and, with ``algo.schedule_tau``, the Polyak rate) for the
        frames collected so far (:func:`deepsea_rl.schedule.schedule_factor`)."""
        a = self.algo
        if a.lr_schedule == "constant":
            return
        f = schedule_factor(
            a.lr_schedule, self.counters.frames, self.train.frames, a.lr_final_factor
        )
        self.rate_factor = f
        c = self.comp
        for opt, base in ((c.actor_optimizer, a.actor_lr), (c.critic_optimizer, a.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = base * f
        if a.schedule_tau:
            tau = a.tau * f
            c.target_updater.eps = 1.0 - tau
            if hasattr(c.update_fn, "polyak_weight"):  # FastTD3Update caches 1 - eps
                c.update_fn.polyak_weight = tau

    def _apply_priority_beta(self) -> None:
        """Prioritized replay: β linear from ``algo.per_beta`` to ``algo.per_beta_final`` over
        ``train.frames`` (held at ``per_beta`` when the run has no frame budget)."""
        a, rb = self.algo, self.comp.replay_buffer
        if not is_prioritized(rb):
            return
        beta = a.per_beta
        if self.train.frames:
            p = min(max(self.counters.frames / self.train.frames, 0.0), 1.0)
            beta = a.per_beta + (a.per_beta_final - a.per_beta) * p
        set_priority_beta(rb, beta)

    def _sample(self, n: int) -> TensorDictBase:
        """``n`` training rows from the replay buffer, with the symmetry augmentations applied."""
        a, rb = self.algo, self.comp.replay_buffer
        return augment_by_symmetry(
            sample_fields(rb, n),
            a.mirror_augment,
            a.track_swap_augment,
            sampler_generator(rb),
            a.mirror_augment_scope,
        )

    def _prioritized_updates(self, n_updates: int, stop: _StopRequest) -> None:
        """The update loop with prioritized replay: each update samples its own batch (with the
        priorities the previous one wrote) and writes its rows' new priorities back."""
        c, bs = self.comp, self.algo.batch_size
        self._apply_priority_beta()
        while n_updates > 0 and stop.signum is None:
            with self.timer("buffer"):
                batch = self._sample(bs)
            with self.timer("update"):
                update_actor = actor_update_due(self.counters.updates, self.algo.policy_delay)
                out = c.update_fn(batch, update_actor)
                self._add_update_stats(*out, update_actor)
                self.counters.updates += 1
            with self.timer("buffer"):
                update_priorities(c.replay_buffer, batch)
            n_updates -= 1
        self.counters.update_debt += n_updates  # unpaid after a stop request: paid on resume

    def _updates(self, n_updates: int, stop: _StopRequest) -> None:
        if is_prioritized(self.comp.replay_buffer):
            self._prioritized_updates(n_updates, stop)
            return
        c, bs = self.comp, self.algo.batch_size
        chunk = max(1, self.algo.sample_chunk)
        unpack = getattr(c.update_fn, "unpack", None)
        while n_updates > 0 and stop.signum is None:
            k = min(chunk, n_updates)
            with self.timer("buffer"):
                big = self._sample(k * bs).reshape(k, bs)
                # FastTD3Update: unpack the chunk once, index plain tensors per update.
                tensors = unpack(big) if unpack is not None else None
            with self.timer("update"):
                for i in range(k):
                    update_actor = actor_update_due(self.counters.updates, self.algo.policy_delay)
                    if tensors is None:
                        out = c.update_fn(big[i], update_actor)
                    else:
                        batch_i = [None if x is None else x[i] for x in tensors]
                        out = c.update_fn.step(*batch_i, update_actor)
                    self._add_update_stats(*out, update_actor)
                    self.counters.updates += 1
            n_updates -= k
        self.counters.update_debt += n_updates  # unpaid after a stop request: paid on resume

    def _add_update_stats(
        self,
        loss_q: torch.Tensor,
        loss_a: torch.Tensor,
        q: torch.Tensor,
        target: torch.Tensor,
        update_actor: bool,
    ) -> None:
        st = self.stats
        st["loss_qvalue"] += loss_q
        st["q_value"] += q
        st["target_value"] += target
        st["n"] += 1
        if update_actor:
            st["loss_actor"] += loss_a
            st["n_actor"] += 1
        st["updates"] += 1

    def _log(self, logger: Any, bar: Any) -> dict[str, float]:
        st, c = self.stats, self.counters
        phases, wall = self.timer.pop()
        m: dict[str, float] = {
            "train/frames": c.frames,
            "train/updates": c.updates,
            "train/episodes": c.episodes,
            "explore/sigma": float(self.comp.exploration.sigma),
        }
        if self.algo.lr_schedule != "constant":
            m["train/rate_factor"] = self.rate_factor
        if st["returns"]:
            m["train/episode_return"] = sum(st["returns"]) / len(st["returns"])
            m["train/episode_length"] = sum(st["lengths"]) / len(st["lengths"])
        m.update({f"train/{k}": v for k, v in self.tracker.rates().items()})
        if st["n"]:
            m["loss/qvalue"] = float(st["loss_qvalue"]) / st["n"]
            m["q/value"] = float(st["q_value"]) / st["n"]
            m["q/target"] = float(st["target_value"]) / st["n"]
        if st["n_actor"]:
            m["loss/actor"] = float(st["loss_actor"]) / st["n_actor"]
        for name, sec in phases.items():
            m[f"time/{name}_s"] = sec
        m["time/interval_s"] = wall
        m["perf/frames_per_s"] = st["frames"] / wall if wall > 0 else 0.0
        m["perf/updates_per_s"] = st["updates"] / wall if wall > 0 else 0.0
        if phases.get("update"):
            m["perf/update_ms"] = 1e3 * phases["update"] / max(st["updates"], 1)
        if logger is not None:
            for k, v in m.items():
                logger.log_scalar(k, float(v), step=c.frames)
        if bar is not None:
            post = {"fps": f"{m['perf/frames_per_s']:.0f}", "ups": f"{m['perf/updates_per_s']:.0f}"}
            if "train/success_rate" in m:
                post["succ"] = f"{m['train/success_rate']:.2f}"
                post["ret"] = f"{m['train/episode_return_window']:.0f}"
            bar.set_postfix(post, refresh=False)
        self.stats = self._zero_stats()
        return m

    def _write_episodes(self) -> None:
        self.tracker.table().memmap(self.run_dir / "episodes", existsok=True)
        if self.tracker.trajectories:
            root = self.run_dir / "trajectories"
            for idx, traj in self.tracker.trajectories:
                traj.memmap(root / f"episode_{idx:07d}", existsok=True)
            self.saved_trajectories += len(self.tracker.trajectories)
            self.tracker.trajectories = []

    def _checkpoint(self, final: bool = False) -> Path:
        ck = self.run_dir / "checkpoints"
        self._write_episodes()
        name = "final.pt" if final else "last.pt"
        # last.pt keeps its predecessor as last.prev.pt: resume falls back to it if last.pt is bad
        path = save_checkpoint(self.payload(full=True), ck / name, keep_previous=not final)
        if not final:
            save_checkpoint(self.payload(full=False), ck / f"actor_{self.counters.frames:010d}.pt")
        return path

    def _validate(self, logger: Any) -> dict[str, float]:
        """Validation run; logs ``val/*``, appends ``validation.csv``, keeps ``best.pt``."""
        from deepsea_rl.validation import run_validation

        c = self.counters
        m = run_validation(self.deployed_actor(), self.validation_set)
        self._last_val_frames = c.frames
        row = {"frames": c.frames, "updates": c.updates, "episodes": c.episodes, **m}
        path = self.run_dir / "validation.csv"
        new = not path.exists()
        with path.open("a") as f:
            if new:
                f.write(",".join(row) + "\n")
            f.write(",".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in row.values()))
            f.write("\n")
        if logger is not None:
            for k, v in m.items():
                if k != "wall_s":  # the phase timer logs it as time/validate_s
                    logger.log_scalar(f"val/{k}", float(v), step=c.frames)
        deployed = None  # the deployed actor's snapshot with its validation row, built once
        if self.train.validation_snapshots or m["score"] > c.best_score:
            deployed = self.payload(full=False)
            deployed["validation"] = {k: float(v) for k, v in m.items()}
        if self.train.validation_snapshots:  # both actors, to re-select or compare later
            for which in DEPLOY_ACTORS:
                if which == self.train.deploy_actor:
                    data = deployed
                else:
                    data = self.payload(full=False, which=which)
                name = f"{c.frames:010d}_{which}.pt"
                save_checkpoint(data, self.run_dir / "checkpoints" / "validation" / name)
        if m["score"] > c.best_score:
            c.best_score, c.best_frames = float(m["score"]), int(c.frames)
            save_checkpoint(deployed, self.run_dir / "checkpoints" / "best.pt")
        return m

    # -------------------------------------------------------------- main loop
    def run(self) -> dict[str, Any]:
        """Train until a stop condition, then checkpoint, validate, export and summarise."""
        cfg = self.cfg
        (self.run_dir / "resolved_config.yaml").write_text(OmegaConf.to_yaml(cfg))
        logger = make_logger(cfg.get("logger"), self.run_dir, _exp_name(cfg), cfg)
        collector = make_collector(self.comp, cfg, self.counters.frames)
        stop = _StopRequest()
        stop.install()
        bar = self._progress_bar()
        start = _RunStart(self.counters.frames, self.counters.updates, time.perf_counter())
        try:
            reason, last_metrics = self._loop(iter(collector), stop, logger, bar, start.time)
        finally:
            stop.restore()
            collector.shutdown()
            if bar is not None:
                bar.close()
        return self._finish(stop, reason, last_metrics, logger, start)

    def _progress_bar(self) -> Any:
        """A tqdm bar in episodes (``train.episodes`` set) or frames; ``None`` without progress."""
        t = self.train
        if not t.progress:
            return None
        from tqdm.auto import tqdm

        return tqdm(
            total=t.episodes if t.by_episodes else t.frames,
            initial=self.counters.episodes if t.by_episodes else self.counters.frames,
            unit="ep" if t.by_episodes else "frame",
            dynamic_ncols=True,
            mininterval=2.0,
            desc=f"train {self.cfg['env'].get('scenario', '')} n={self.algo.nstep}",
        )

    def _loop(
        self, batches: Any, stop: _StopRequest, logger: Any, bar: Any, t_start: float
    ) -> tuple[str | None, dict[str, float]]:
        """Collect, learn, log, validate and checkpoint until a limit or a stop request.

        Returns ``(reason, metrics of the last log)``; ``reason`` is ``None`` after a signal.
        """
        t, frames = self.train, self.counters.frames
        log = _FrameSchedule.after(t.log_every_frames, frames)
        val = _FrameSchedule.after(self.validate_every, frames)
        ck = _CheckpointSchedule(
            _FrameSchedule.after(t.checkpoint_every_frames or 0, frames),
            t.checkpoint_every_minutes,
            last=t_start,
        )
        reason, last_metrics = None, {}
        while True:
            reason = self._done(t_start)
            if reason or stop.signum is not None:
                break
            with self.timer("collect"):
                data = next(batches)
            n_frames, n_done = self._collected(data, stop)
            if bar is not None:
                bar.update(n_done if t.by_episodes else n_frames)
            frames = self.counters.frames
            if log.due(frames):
                last_metrics = self._log(logger, bar)
                log.advance(frames)
            if val.due(frames):
                with self.timer("validate"):
                    self._validate(logger)
                val.advance(frames)
            if ck.due(frames):
                self._checkpoint()
                ck.written(frames)
        if self.stats["frames"]:
            last_metrics = self._log(logger, bar)
        return reason, last_metrics

    def _finish(
        self,
        stop: _StopRequest,
        reason: str | None,
        last_metrics: Mapping[str, float],
        logger: Any,
        start: _RunStart,
    ) -> dict[str, Any]:
        """Final checkpoint (``last.pt`` after a signal), validation, export, ``summary.json``."""
        elapsed = time.perf_counter() - start.time
        self.counters.train_seconds += elapsed
        interrupted = stop.signum is not None
        if interrupted:
            reason = signal.Signals(stop.signum).name
            ck_path = self._checkpoint(final=False)
        else:
            ck_path = self._checkpoint(final=True)
            validated = self._last_val_frames >= 0 or self.counters.best_frames >= 0
            if validated and self._last_val_frames != self.counters.frames:
                self._validate(logger)  # the final actor competes for best.pt too (runs
                # shorter than one validation interval are not validated at all)
        if reason == "max_minutes":
            self._warn_if_short()
        exported = None
        if self.train.export and not interrupted:
            from deepsea_rl.export import export_actor

            exported = str(export_actor(self.deployed_actor(), self.run_dir / "actor_exported.pt2"))
        summary = {
            "run_dir": str(self.run_dir),
            "stop_reason": reason,
            "interrupted": interrupted,
            "signal": stop.signum,
            "checkpoint": str(ck_path),
            "exported_actor": exported,
            "resumed_from": self.resumed_from,
            **self._summary_numbers(elapsed, start),
            **{k: v for k, v in last_metrics.items() if k.startswith("train/")},
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        if logger is not None:
            close_logger(logger)
        return summary

    def _warn_if_short(self) -> None:
        """Warn that ``train.max_minutes`` ended the run before its frame or episode target.

        Called only for ``stop_reason == "max_minutes"``, which :meth:`_done` gives only while
        no set target is reached; a run by minutes alone has no target to warn about.
        """
        t, c = self.train, self.counters
        if t.frames is not None:
            done, target, unit = c.frames, t.frames, "frames (train.frames)"
        elif t.episodes is not None:
            done, target, unit = c.episodes, t.episodes, "episodes (train.episodes)"
        else:
            return
        warnings.warn(
            f"stopped at train.max_minutes={t.max_minutes:g} after {done} of {target} {unit}: "
            "the time cap came first (on a slower machine the default run can end short). "
            f"Finish it with `python train.py resume={self.run_dir} <same overrides>`, or set "
            "train.max_minutes=null (or higher) for full-length runs.",
            stacklevel=2,
        )

    def _summary_numbers(self, elapsed: float, start: _RunStart) -> dict[str, Any]:
        """best.pt, the counters and the run's rates for ``summary.json``."""
        c = self.counters
        best = c.best_frames >= 0
        return {
            "best_checkpoint": str(self.run_dir / "checkpoints" / "best.pt") if best else None,
            **asdict(c),
            "best_score": c.best_score if best else None,
            "elapsed_s": elapsed,
            "frames_per_s": (c.frames - start.frames) / elapsed if elapsed > 0 else 0.0,
            "updates_per_s": (c.updates - start.updates) / elapsed if elapsed > 0 else 0.0,
        }


def _exp_name(cfg: Mapping[str, Any]) -> str:
    env = cfg["env"].get("scenario", "env")
    return f"td3_{env}_n{cfg['algo']['nstep']}_s{cfg['seed']}"


def _single_hydra_run() -> bool:
    """Whether this process is ``train.py`` running one job (Hydra's RUN mode, not ``-m``)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.RUN


def train(cfg: Any, run_dir: str | Path | None = None) -> dict[str, Any]:
    """Run one training job from a composed config (``conf/config.yaml``); returns a summary.

    ``run_dir`` defaults to Hydra's output dir (or the cwd outside Hydra). With
    ``train.population`` > 1 it trains that many runs side by side instead
    (:func:`deepsea_rl.population.train_population`); ``auto`` (the default) is 2 for a single
    ``train.py`` run on a machine with two cores and 1 here when called from Python or in a
    sweep job (:func:`deepsea_rl.population.resolve_size`). Sets
    ``torch.set_num_threads(algo.num_threads)`` and ``torch.set_float32_matmul_precision(
    algo.matmul_precision)`` for the run and restores both afterwards. Raises ``ValueError`` for
    a bad setting and :class:`~deepsea_rl.checkpoint.CheckpointError` for a bad ``resume=``.
    """
    plain = _plain_cfg(cfg)
    algo, train_cfg = validate_config(plain)
    size, why = resolve_size(plain, single_run=_single_hydra_run())
    if train_cfg.population == AUTO:
        print(why, flush=True)
    plain["train"]["population"] = size  # the run's saved config holds the number
    if size > 1:  # several independent runs, one kept (population_rank)
        return train_population(plain, run_dir)
    out = _run_dir(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    old_threads = torch.get_num_threads()
    old_prec = torch.get_float32_matmul_precision()
    try:
        if algo.num_threads:
            torch.set_num_threads(algo.num_threads)
        torch.set_float32_matmul_precision(algo.matmul_precision)
        trainer = _Trainer(plain, out, algo, train_cfg)
        return trainer.run()
    finally:
        torch.set_num_threads(old_threads)
        torch.set_float32_matmul_precision(old_prec)
