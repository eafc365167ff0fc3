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
:func:`build` (the pieces, for notebooks and benchmarks).
"""

from __future__ import annotations

import json
import math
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
    make_actor,
    make_critics,
    make_exploration_policy,
    make_optimizers,
    make_target_updater,
    make_td3_loss,
    make_update_fn,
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
from deepsea_rl.logging_utils import PhaseTimer, close_logger, make_logger
from deepsea_rl.replay import make_replay_buffer, sample_fields

__all__ = [
    "BUFFER_KEYS",
    "OUTCOMES",
    "Components",
    "Counters",
    "EpisodeTracker",
    "build",
    "train",
    "validate_config",
]

#: Outcome codes of an episode summary (``outcome`` field).
OUTCOMES = ("goal", "collision", "timeout")
#: What the replay buffer stores of a collector batch (the rest is logged, not learned from).
BUFFER_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminal"),
)
#: Config keys that a resumed run must share with its checkpoint.
RESUME_KEYS = (
    "algo.actor_hidden",
    "algo.critic_hidden",
    "algo.nstep",
    "algo.gamma",
    "algo.critic_layer_norm",
    "algo.actor_tie_sides",
    "algo.buffer_size",
    "algo.num_envs",
)
PRECISIONS = ("highest", "high", "medium")

# We sample ``k * batch_size`` rows at once on purpose (one call for k updates).
warnings.filterwarnings("ignore", message="Got conflicting batch_sizes in constructor")
# ``${deepsea_trunc:text,n}``: conf/config.yaml cuts multirun sub-dir names with it.
OmegaConf.register_new_resolver("deepsea_trunc", lambda s, n: str(s)[: int(n)], replace=True)


# ---------------------------------------------------------------------------- validation
def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def validate_config(cfg: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` naming the first bad training setting of a composed config."""
    a, t = cfg["algo"], cfg["train"]

    def need(ok: bool, msg: str) -> None:
        if not ok:
            raise ValueError(msg)

    n = a["nstep"]
    need(
        _is_int(n) and n >= 1,
        f"algo.nstep must be an integer >= 1 (1 = plain TD3; the paper uses 1..6), got {n!r}",
    )
    need(
        _is_num(a["gamma"]) and 0 < a["gamma"] <= 1,
        f"algo.gamma must be in (0, 1], got {a['gamma']!r}",
    )
    for key in ("batch_size", "buffer_size", "num_envs", "steps_per_batch", "policy_delay"):
        need(_is_int(a[key]) and a[key] >= 1, f"algo.{key} must be an integer >= 1, got {a[key]!r}")
    need(
        a["batch_size"] <= a["buffer_size"],
        f"algo.batch_size={a['batch_size']} exceeds algo.buffer_size={a['buffer_size']}; a batch "
        "cannot be larger than the replay buffer",
    )
    need(
        _is_int(a["warmup_frames"]) and a["warmup_frames"] >= 0,
        f"algo.warmup_frames must be an integer >= 0, got {a['warmup_frames']!r}",
    )
    need(
        _is_num(a["updates_per_frame"]) and a["updates_per_frame"] >= 0,
        f"algo.updates_per_frame must be a number >= 0, got {a['updates_per_frame']!r}",
    )
    need(_is_num(a["tau"]) and 0 < a["tau"] <= 1, f"algo.tau must be in (0, 1], got {a['tau']!r}")
    for key in (
        "actor_lr",
        "critic_lr",
        "policy_noise",
        "noise_clip",
        "exploration_sigma",
        "exploration_sigma_min",
    ):
        if key not in a:
            continue
        need(_is_num(a[key]) and a[key] >= 0, f"algo.{key} must be a number >= 0, got {a[key]!r}")
    for key in ("actor_hidden", "critic_hidden"):
        h = a[key]
        need(
            isinstance(h, (list, tuple)) and all(_is_int(x) and x >= 1 for x in h),
            f"algo.{key} must be a list of positive integers (layer widths), got {h!r}",
        )
    need(
        a["matmul_precision"] in PRECISIONS,
        f"algo.matmul_precision must be one of {PRECISIONS}, got {a['matmul_precision']!r}",
    )
    dev = str(a["device"])
    need(
        dev == "cpu" or dev.startswith("cuda"), f"algo.device must be cpu or cuda[:i], got {dev!r}"
    )
    if dev.startswith("cuda"):
        need(torch.cuda.is_available(), f"algo.device={dev} but CUDA is not available")
    env_n = cfg["env"].get("num_envs") if "env" in cfg else None
    need(
        env_n in (None, a["num_envs"]),
        f"env.num_envs={env_n} differs from algo.num_envs={a['num_envs']}; set the number of "
        "training envs with algo.num_envs",
    )
    ep, fr, mins = t.get("episodes"), t.get("frames"), t.get("max_minutes")
    need(
        ep is None or (_is_int(ep) and ep >= 1), f"train.episodes must be null or >= 1, got {ep!r}"
    )
    need(fr is None or (_is_int(fr) and fr >= 1), f"train.frames must be null or >= 1, got {fr!r}")
    need(
        mins is None or (_is_num(mins) and mins > 0),
        f"train.max_minutes must be null or > 0, got {mins!r}",
    )
    need(
        ep is not None or fr is not None or mins is not None,
        "set a training length: train.episodes, train.frames or train.max_minutes",
    )
    need(
        _is_int(t["log_every_frames"]) and t["log_every_frames"] >= 1,
        f"train.log_every_frames must be an integer >= 1, got {t['log_every_frames']!r}",
    )
    need(_is_int(cfg["seed"]), f"seed must be an integer, got {cfg['seed']!r}")
    _validate_more(a, t, need)


LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")


def _validate_more(a: Mapping[str, Any], t: Mapping[str, Any], need: Any) -> None:
    """The remaining algo / train keys (widths, loss, threads, chunks, validation, flags)."""
    for key in ("actor_hidden", "critic_hidden"):
        need(len(a[key]) >= 1, f"algo.{key} must name at least one hidden layer, got {a[key]!r}")
    loss = a.get("loss_function", "l2")
    need(
        loss in LOSS_FUNCTIONS,
        f"algo.loss_function must be one of {LOSS_FUNCTIONS}, got {loss!r}",
    )
    threads = a.get("num_threads")
    need(
        threads is None or (_is_int(threads) and threads >= 1),
        f"algo.num_threads must be null or an integer >= 1, got {threads!r}",
    )
    chunk = a.get("sample_chunk", 64)
    need(_is_int(chunk) and chunk >= 1, f"algo.sample_chunk must be an integer >= 1, got {chunk!r}")
    window = t.get("rate_window", 100)
    need(
        _is_int(window) and window >= 1,
        f"train.rate_window must be an integer >= 1, got {window!r}",
    )
    every = t.get("trajectory_every", 0)
    need(
        _is_int(every) and every >= 0,
        f"train.trajectory_every must be an integer >= 0 (0 = off), got {every!r}",
    )
    val = t.get("validate_every_frames")
    need(
        val is None or (_is_int(val) and val >= 0),
        f"train.validate_every_frames must be null or an integer >= 0 (0 = off), got {val!r}",
    )
    for key in ("progress", "save_buffer", "export"):
        v = t.get(key, True)
        need(isinstance(v, bool), f"train.{key} must be true or false, got {v!r}")
    ck_frames, ck_min = t.get("checkpoint_every_frames"), t.get("checkpoint_every_minutes")
    need(
        ck_frames is None or (_is_int(ck_frames) and ck_frames >= 0),
        f"train.checkpoint_every_frames must be null or an integer >= 0, got {ck_frames!r}",
    )
    need(
        ck_min is None or (_is_num(ck_min) and ck_min >= 0),
        f"train.checkpoint_every_minutes must be null or a number >= 0, got {ck_min!r}",
    )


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
    """Everything :func:`build` makes (no collector: it is made once the state is restored)."""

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
    extra: dict = field(default_factory=dict)


def _env_config(cfg: Mapping[str, Any]) -> EnvConfig:
    from deepsea_rl.hydra_config import env_config_from_hydra

    env_cfg = env_config_from_hydra(cfg)
    env_cfg.num_envs = int(cfg["algo"]["num_envs"])
    return env_cfg


def build(cfg: Mapping[str, Any]) -> Components:
    """Env, actor, exploration policy, TD3 loss, optimizers, replay buffer and update function.

    Seeds torch with ``cfg.seed`` first (network init), the env with ``seed`` and the replay
    sampler with ``seed + 1``.
    """
    a = cfg["algo"]
    seed = int(cfg["seed"])
    device = torch.device(str(a["device"]))
    torch.manual_seed(seed)
    env_cfg = _env_config(cfg)
    compile_step = a.get("env_compile_step", "auto")
    if compile_step not in (True, False, "auto"):
        raise ValueError(f"algo.env_compile_step must be true, false or auto, got {compile_step!r}")
    env = MiningEnv(env_cfg, seed=seed, device=device, compile_step=compile_step)
    actor = make_actor(
        hidden=tuple(a["actor_hidden"]), tie_sides=bool(a.get("actor_tie_sides", False))
    ).to(device)
    critics = make_critics(
        hidden=tuple(a["critic_hidden"]), layer_norm=bool(a.get("critic_layer_norm", False))
    )
    critics = [c.to(device) for c in critics]
    loss = make_td3_loss(
        actor,
        critics,
        gamma=float(a["gamma"]),
        policy_noise=float(a["policy_noise"]),
        noise_clip=float(a["noise_clip"]),
        loss_function=str(a.get("loss_function", "l2")),
    )
    policy = make_exploration_policy(
        actor,
        sigma_init=float(a["exploration_sigma"]),
        decay_base=float(a["exploration_decay"]),
        decay_every=float(a["exploration_decay_every"]),
        sigma_min=float(a.get("exploration_sigma_min", 0.0)),
    ).to(device)
    updater = make_target_updater(loss, tau=float(a["tau"]))
    actor_opt, critic_opt = make_optimizers(
        loss, float(a["actor_lr"]), float(a["critic_lr"]), fused=bool(a.get("fused_adam", False))
    )
    rb = make_replay_buffer(
        int(a["buffer_size"]),
        int(a["batch_size"]),
        int(a["nstep"]),
        float(a["gamma"]),
        int(a["num_envs"]),
        device=device,
        seed=seed + 1,
    )
    compile_opt = a.get("compile", False)
    if isinstance(compile_opt, Mapping):
        compile_opt = dict(compile_opt)
    update_fn = make_update_fn(
        loss,
        actor_opt,
        critic_opt,
        updater,
        compile=compile_opt,
        impl=str(a.get("update_impl", "fast")),
    )
    return Components(
        env, actor, policy, loss, updater, actor_opt, critic_opt, rb, update_fn, env_cfg, device
    )


def make_collector(comp: Components, cfg: Mapping[str, Any], frames_done: int) -> Collector:
    """TorchRL ``Collector`` over the exploration policy; random actions until the warm-up ends."""
    a = cfg["algo"]
    fpb = int(a["num_envs"]) * int(a["steps_per_batch"])
    warm = max(0, int(a["warmup_frames"]) - frames_done)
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
        done = nxt.get("done")[..., 0].to("cpu")
        speed = nxt.get("speed")[..., 0].to("cpu", torch.float64)
        dist = nxt.get("target_distance")[..., 0].to("cpu")
        scen = nxt.get("scenario")[..., 0].to("cpu")
        ev = nxt.get("events")
        goal = ev.get("goal")[..., 0].to("cpu")
        coll = ev.get("collision")[..., 0].to("cpu")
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
            outcome = torch.full((idx.numel(),), 2, dtype=torch.int64)
            outcome[coll[idx, t]] = 1
            outcome[goal[idx, t]] = 0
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


class _Trainer:
    def __init__(self, cfg: dict[str, Any], run_dir: Path) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        a, t = cfg["algo"], cfg["train"]
        self.a, self.t = a, t
        self.comp = build(cfg)
        self.counters = Counters()
        self.tracker = EpisodeTracker(
            int(a["num_envs"]), int(t.get("rate_window", 100)), int(t.get("trajectory_every", 0))
        )
        self.resumed_from: str | None = None
        if cfg.get("resume"):
            self._resume(cfg["resume"])
        self.stats = self._zero_stats()
        self.timer = PhaseTimer()
        self.saved_trajectories = 0
        every = t.get("validate_every_frames")
        self.validate_every = int(every) if every else 0
        self.validation_set = None
        self._last_val_frames = -1
        if self.validate_every:
            from deepsea_rl.validation import build_validation_set

            self.validation_set = build_validation_set(t.get("validation"), self.comp.env_config)

    # -------------------------------------------------------------- state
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
        rb_rng = self.comp.replay_buffer._rng
        state = {
            "torch": torch.get_rng_state(),
            "env": self.comp.env._generator.get_state(),
            "buffer": rb_rng.get_state() if rb_rng is not None else None,
        }
        if self.comp.device.type == "cuda":
            state["cuda"] = torch.cuda.get_rng_state(self.comp.device)
        return state

    def payload(self, full: bool = True) -> dict[str, Any]:
        """Checkpoint dict (``deepsea_rl.checkpoint/1``); ``full=False``: actor-only snapshot."""
        c = self.comp
        data = actor_payload(
            c.actor,
            list(self.a["actor_hidden"]),
            self.cfg,
            tie_sides=bool(self.a.get("actor_tie_sides", False)),
        )
        data.update(
            frames=self.counters.frames,
            updates=self.counters.updates,
            episodes=self.counters.episodes,
        )
        if not full:
            return data
        rb_state = c.replay_buffer.state_dict() if self.t.get("save_buffer", True) else None
        data["training"] = {
            "loss": c.loss.state_dict(),
            "actor_optimizer": c.actor_optimizer.state_dict(),
            "critic_optimizer": c.critic_optimizer.state_dict(),
            "exploration": c.policy[1].state_dict(),
            "counters": asdict(self.counters),
            "rng": self._rng_state(),
            "replay_buffer": rb_state,
            "episodes": self.tracker.state_dict(),
            "critic_spec": {"hidden": list(self.a["critic_hidden"])},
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
        for group in ("env", "robot", "soil", "noise", "reward"):
            try:
                check_config_compatible(data["config"], self.cfg, (group,), file)
            except CheckpointError as diff:
                warnings.warn(f"resuming with a different `{group}` config: {diff}", stacklevel=2)
        tr = data["training"]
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
            c.policy[1].load_state_dict(tr["exploration"])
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
            c.env._generator.set_state(rng["env"].cpu())
            if rng.get("buffer") is not None and c.replay_buffer._rng is not None:
                c.replay_buffer._rng.set_state(rng["buffer"].cpu())
            if "cuda" in rng and c.device.type == "cuda":
                torch.cuda.set_rng_state(rng["cuda"].cpu(), c.device)
        except (RuntimeError, KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"checkpoint {str(file)!r}: cannot restore the {what} "
                f"({type(exc).__name__}: {str(exc).splitlines()[0][:300]})"
            ) from None
        self.resumed_from = str(file)

    # -------------------------------------------------------------- loop pieces
    def _done(self, t_start: float) -> str | None:
        t, c = self.t, self.counters
        if t.get("episodes") is not None and c.episodes >= t["episodes"]:
            return "episodes"
        if t.get("frames") is not None and c.frames >= t["frames"]:
            return "frames"
        mins = t.get("max_minutes")
        if mins is not None and time.perf_counter() - t_start >= 60 * mins:
            return "max_minutes"
        return None

    def _updates(self, n_updates: int, stop: _StopRequest) -> None:
        c, a = self.comp, self.a
        bs, delay = int(a["batch_size"]), int(a["policy_delay"])
        chunk = max(1, int(a.get("sample_chunk", 64)))
        st = self.stats
        unpack = getattr(c.update_fn, "unpack", None)
        while n_updates > 0 and stop.signum is None:
            k = min(chunk, n_updates)
            with self.timer("buffer"):
                big = sample_fields(c.replay_buffer, k * bs).reshape(k, bs)
                # FastTD3Update: unpack the chunk once, index plain tensors per update.
                tensors = unpack(big) if unpack is not None else None
            with self.timer("update"):
                for i in range(k):
                    update_actor = (self.counters.updates + 1) % delay == 0
                    if tensors is None:
                        lq, la, q, tv = c.update_fn(big[i], update_actor)
                    else:
                        batch_i = [None if x is None else x[i] for x in tensors]
                        lq, la, q, tv = c.update_fn.step(*batch_i, update_actor)
                    st["loss_qvalue"] += lq
                    st["q_value"] += q
                    st["target_value"] += tv
                    st["n"] += 1
                    if update_actor:
                        st["loss_actor"] += la
                        st["n_actor"] += 1
                    self.counters.updates += 1
                    st["updates"] += 1
            n_updates -= k
        self.counters.update_debt += n_updates  # unpaid after a stop request: paid on resume

    def _log(self, logger: Any, bar: Any) -> dict[str, float]:
        st, c = self.stats, self.counters
        phases, wall = self.timer.pop()
        m: dict[str, float] = {
            "train/frames": c.frames,
            "train/updates": c.updates,
            "train/episodes": c.episodes,
            "explore/sigma": float(self.comp.policy[1].sigma),
        }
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
        m = run_validation(self.comp.actor, self.validation_set)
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
        if m["score"] > c.best_score:
            c.best_score, c.best_frames = float(m["score"]), int(c.frames)
            data = self.payload(full=False)
            data["validation"] = {k: float(v) for k, v in m.items()}
            save_checkpoint(data, self.run_dir / "checkpoints" / "best.pt")
        return m

    # -------------------------------------------------------------- main loop
    def run(self) -> dict[str, Any]:
        cfg, a, t, c = self.cfg, self.a, self.t, self.comp
        # periodic checkpoints: every train.checkpoint_every_frames and/or _minutes (null/0 = off)
        ck_min, ck_frames = t.get("checkpoint_every_minutes"), t.get("checkpoint_every_frames")
        (self.run_dir / "resolved_config.yaml").write_text(OmegaConf.to_yaml(cfg))
        logger = make_logger(cfg.get("logger"), self.run_dir, _exp_name(cfg), cfg)
        collector = make_collector(c, cfg, self.counters.frames)
        stop = _StopRequest()
        stop.install()
        bar = None
        if t.get("progress", True):
            from tqdm.auto import tqdm

            by_ep = t.get("episodes") is not None
            bar = tqdm(
                total=t["episodes"] if by_ep else t.get("frames"),
                initial=self.counters.episodes if by_ep else self.counters.frames,
                unit="ep" if by_ep else "frame",
                dynamic_ncols=True,
                mininterval=2.0,
                desc=f"train {cfg['env'].get('scenario', '')} n={a['nstep']}",
            )
        warmup, upf = int(a["warmup_frames"]), float(a["updates_per_frame"])
        log_every = int(t["log_every_frames"])
        next_ck = (self.counters.frames // ck_frames + 1) * ck_frames if ck_frames else None
        frames0, updates0 = self.counters.frames, self.counters.updates
        t_start = time.perf_counter()
        last_ck = t_start
        next_log = (self.counters.frames // log_every + 1) * log_every
        val_every = max(self.validate_every, 1)
        next_val = (self.counters.frames // val_every + 1) * val_every
        reason = None
        last_metrics: dict[str, float] = {}
        it = iter(collector)
        try:
            while True:
                reason = self._done(t_start)
                if reason or stop.signum is not None:
                    break
                with self.timer("collect"):
                    data = next(it)
                n_frames = data.numel()
                frames_before = self.counters.frames
                self.counters.frames += n_frames
                self.counters.batches += 1
                self.stats["frames"] += n_frames
                c.policy[1].step(n_frames)
                with self.timer("episodes"):
                    ended = self.tracker.update(data, frames_before)
                for rec in ended:
                    self.stats["returns"].extend(rec["return"].tolist())
                    self.stats["lengths"].extend(rec["length"].tolist())
                n_done = sum(len(r["return"]) for r in ended)
                self.counters.episodes += n_done
                with self.timer("buffer"):
                    c.replay_buffer.extend(data.select(*BUFFER_KEYS))
                if self.counters.frames > warmup and len(c.replay_buffer) >= int(a["batch_size"]):
                    self.counters.update_debt += n_frames * upf
                    n_up = int(self.counters.update_debt)
                    self.counters.update_debt -= n_up
                    self._updates(n_up, stop)
                if bar is not None:
                    bar.update(n_done if t.get("episodes") is not None else n_frames)
                if self.counters.frames >= next_log:
                    last_metrics = self._log(logger, bar)
                    next_log = (self.counters.frames // log_every + 1) * log_every
                if self.validate_every and self.counters.frames >= next_val:
                    with self.timer("validate"):
                        self._validate(logger)
                    next_val = (self.counters.frames // val_every + 1) * val_every
                due_frames = next_ck is not None and self.counters.frames >= next_ck
                if due_frames or (ck_min and time.perf_counter() - last_ck >= 60 * ck_min):
                    self._checkpoint()
                    last_ck = time.perf_counter()
                    if ck_frames:
                        next_ck = (self.counters.frames // ck_frames + 1) * ck_frames
            if self.stats["frames"]:
                last_metrics = self._log(logger, bar)
        finally:
            stop.restore()
            collector.shutdown()
            if bar is not None:
                bar.close()
        elapsed = time.perf_counter() - t_start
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
        exported = None
        if t.get("export", True) and not interrupted:
            from deepsea_rl.export import export_actor

            exported = str(export_actor(c.actor, self.run_dir / "actor_exported.pt2"))
        summary = {
            "run_dir": str(self.run_dir),
            "stop_reason": reason,
            "interrupted": interrupted,
            "signal": stop.signum,
            "checkpoint": str(ck_path),
            "exported_actor": exported,
            "resumed_from": self.resumed_from,
            "best_checkpoint": str(self.run_dir / "checkpoints" / "best.pt")
            if self.counters.best_frames >= 0
            else None,
            **asdict(self.counters),
            "best_score": self.counters.best_score if self.counters.best_frames >= 0 else None,
            "elapsed_s": elapsed,
            "frames_per_s": (self.counters.frames - frames0) / elapsed if elapsed > 0 else 0.0,
            "updates_per_s": (self.counters.updates - updates0) / elapsed if elapsed > 0 else 0.0,
            **{k: v for k, v in last_metrics.items() if k.startswith("train/")},
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        if logger is not None:
            close_logger(logger)
        return summary


def _exp_name(cfg: Mapping[str, Any]) -> str:
    env = cfg["env"].get("scenario", "env")
    return f"td3_{env}_n{cfg['algo']['nstep']}_s{cfg['seed']}"


def train(cfg: Any, run_dir: str | Path | None = None) -> dict[str, Any]:
    """Run one training job from a composed config (``conf/config.yaml``); returns a summary.

    ``run_dir`` defaults to Hydra's output dir (or the cwd outside Hydra). Sets
    ``torch.set_num_threads(algo.num_threads)`` and ``torch.set_float32_matmul_precision(
    algo.matmul_precision)`` for the run and restores both afterwards. Raises ``ValueError`` for
    a bad setting and :class:`~deepsea_rl.checkpoint.CheckpointError` for a bad ``resume=``.
    """
    plain = _plain_cfg(cfg)
    validate_config(plain)
    out = _run_dir(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    a = plain["algo"]
    old_threads = torch.get_num_threads()
    old_prec = torch.get_float32_matmul_precision()
    try:
        if a.get("num_threads"):
            torch.set_num_threads(int(a["num_threads"]))
        torch.set_float32_matmul_precision(a["matmul_precision"])
        trainer = _Trainer(plain, out)
        return trainer.run()
    finally:
        torch.set_num_threads(old_threads)
        torch.set_float32_matmul_precision(old_prec)
