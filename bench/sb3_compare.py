"""Side by side with Stable-Baselines3: our TD3 + n-step trainer vs SB3's ``TD3(n_steps=5)``.

    python bench/sb3_compare.py                     # 20 min per side, one after the other
    python bench/sb3_compare.py --parallel          # both at once, pinned to one core each
    python bench/sb3_compare.py --minutes 0.5       # smoke run (numbers mean nothing)
    python bench/sb3_compare.py --override algo.critic_layer_norm=false   # applies to both sides

Each side trains for the same wall time with one torch thread:

- **ours**: ``python train.py env=dte algo.nstep=5 algo.num_threads=1 train.max_minutes=<M>
  train.frames=null ...`` in a subprocess; its ``summary.json`` and CSV scalars
  (``logs/scalars/train/*.csv``) give frames, updates and the success rate over the last 100
  finished episodes;
- **sb3**: ``stable_baselines3.TD3`` with ``n_steps=5`` (SB3's ``NStepReplayBuffer``) on
  ``gym.make("DeepSeaMining-v0", config=<the same EnvConfig>)`` in a ``DummyVecEnv`` (a worker
  subprocess of this script); every setting is read from the same composed Hydra config as ours
  (``conf/config.yaml`` + ``env=dte algo.nstep=5`` + ``--override``): networks (LayerNorm
  critics via a small critic subclass), batch, learning rate, tau, gamma, buffer, policy delay,
  target smoothing, warm-up, exploration schedule and updates per env frame.

Prints and writes ``bench/results/sb3_compare.json``: frames/s, updates/s, final success rate,
the ratios ours / SB3, ours' success rate at SB3's final frame count (equal learning per frame)
and the exact settings of both sides. Needs the ``sb3`` extra: ``pip install -e ".[sb3]"``.
See bench/README.md.
"""

from __future__ import annotations

import os

# Idle OpenMP threads sleep instead of spinning (as train.py; must be set before torch loads).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import deque  # noqa: E402
from collections.abc import Iterable, Mapping, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

try:
    import stable_baselines3  # noqa: E402
    from stable_baselines3 import TD3  # noqa: E402
    from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
    from stable_baselines3.common.noise import VectorizedActionNoise  # noqa: E402
    from stable_baselines3.common.policies import ContinuousCritic  # noqa: E402
    from stable_baselines3.common.preprocessing import get_action_dim  # noqa: E402
    from stable_baselines3.common.torch_layers import create_mlp  # noqa: E402
    from stable_baselines3.td3.policies import TD3Policy  # noqa: E402
except ImportError as err:  # pragma: no cover - the message is the point
    raise SystemExit(
        f"bench/sb3_compare.py needs Stable-Baselines3 ({err}); pip install -e '.[sb3]'"
    ) from err

from deepsea_rl.agent import exploration_sigma  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "sb3_compare.json"
RUNS = ROOT / "bench" / "results" / "sb3_compare_runs"
#: The comparison's base config (the issue's ``python train.py env=dte algo.nstep=5``).
#: The fixed rates of the measured comparison (SB3's TD3 has no schedule of tau, and the project
#: default decays both rates and tau on a cosine): Table 4's 1e-4 / 1e-4 / 5e-4 on both sides.
BASE_OVERRIDES = (
    "env=dte",
    "algo.nstep=5",
    "algo.lr_schedule=constant",
    "algo.actor_lr=1e-4",
    "algo.critic_lr=1e-4",
    "algo.tau=0.0005",
)
#: Extra train.py overrides of ours' side: a wall-time budget, no bar, no export/validation.
OURS_FIXED = (
    "train.frames=null",
    "train.progress=false",
    "train.export=false",
    "train.population=1",  # one learner on one core, like the SB3 side
)
OUTCOMES = ("goal", "collision", "timeout")
GOAL_RATIO = 5.0  # the issue's goal: ours >= 5x SB3's frames/s


# ---------------------------------------------------------------------------- config
def compose_config(overrides: Sequence[str] = ()) -> dict[str, Any]:
    """``conf/config.yaml`` composed with :data:`BASE_OVERRIDES` + ``overrides`` (plain dict)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[*BASE_OVERRIDES, *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


def sb3_settings(
    cfg: Mapping[str, Any], n_envs: int | None = None, train_freq: int | None = None
) -> dict[str, Any]:
    """SB3 ``TD3`` settings equal to ours' ``cfg["algo"]`` (``ValueError`` where SB3 cannot).

    ``n_envs`` (default ``algo.num_envs``) gym envs in a ``DummyVecEnv``; ``train_freq`` vec steps
    (default ``algo.steps_per_batch``) between trainings of ``gradient_steps = updates_per_frame ·
    n_envs · train_freq`` updates. Random actions until ``random_frames`` (ours' warm-up rounded
    up to whole collector batches, as ours' collector does); updates from ``learning_starts``.
    """
    a = cfg["algo"]
    n_envs = int(n_envs or a["num_envs"])
    train_freq = int(train_freq or a["steps_per_batch"])
    steps = float(a["updates_per_frame"]) * n_envs * train_freq
    if steps != int(steps) or steps < 1:
        raise ValueError(
            f"updates_per_frame {a['updates_per_frame']} x {n_envs} envs x train_freq "
            f"{train_freq} = {steps} gradient steps: choose a whole number >= 1"
        )
    if a.get("lr_schedule", "constant") != "constant":
        raise ValueError(
            f"algo.lr_schedule={a['lr_schedule']}: the SB3 side has fixed rates; "
            "set algo.lr_schedule=constant"
        )
    if float(a["actor_lr"]) != float(a["critic_lr"]):
        raise ValueError("SB3's TD3 has one learning_rate for actor and critic; set them equal")
    if a.get("loss_function", "l2") != "l2" or a.get("actor_tie_sides", False):
        raise ValueError("SB3 side supports only loss_function=l2 and actor_tie_sides=false")
    fpb = int(a["num_envs"]) * int(a["steps_per_batch"])
    warm = int(a["warmup_frames"])
    return {
        "n_envs": n_envs,
        "learning_rate": float(a["actor_lr"]),
        "buffer_size": int(a["buffer_size"]),
        "learning_starts": warm,
        "random_frames": -(-warm // fpb) * fpb,
        "batch_size": int(a["batch_size"]),
        "tau": float(a["tau"]),
        "gamma": float(a["gamma"]),
        "train_freq": train_freq,
        "gradient_steps": int(steps),
        "policy_delay": int(a["policy_delay"]),
        "target_policy_noise": float(a["policy_noise"]),
        "target_noise_clip": float(a["noise_clip"]),
        "n_steps": int(a["nstep"]),
        "actor_hidden": [int(h) for h in a["actor_hidden"]],
        "critic_hidden": [int(h) for h in a["critic_hidden"]],
        "critic_layer_norm": bool(a.get("critic_layer_norm", False)),
        "exploration": {
            "sigma0": float(a["exploration_sigma"]),
            "base": float(a["exploration_decay"]),
            "every": float(a["exploration_decay_every"]),
            "sigma_min": float(a.get("exploration_sigma_min", 0.0)),
        },
    }


# ---------------------------------------------------------------------------- SB3 pieces
class LayerNormCritic(ContinuousCritic):
    """SB3's twin critic with ``Linear -> LayerNorm -> ReLU`` hidden layers (ours' layout)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        width = kwargs["features_dim"] + get_action_dim(self.action_space)
        act = kwargs.get("activation_fn", nn.ReLU)
        self.q_networks = []
        for idx in range(self.n_critics):
            layers = create_mlp(
                width, 1, kwargs["net_arch"], act, post_linear_modules=[nn.LayerNorm]
            )
            q_net = nn.Sequential(*layers)
            self.add_module(f"qf{idx}", q_net)  # replaces the plain critic of the same name
            self.q_networks.append(q_net)


class LayerNormTD3Policy(TD3Policy):
    """``TD3Policy`` whose critics (and their targets) are :class:`LayerNormCritic`."""

    def make_critic(self, features_extractor: Any = None) -> ContinuousCritic:
        """Build a LayerNorm critic (SB3's ``make_critic`` with another class)."""
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return LayerNormCritic(**kwargs).to(self.device)


class DecayingGaussianNoise(VectorizedActionNoise):
    """Ours' exploration noise for all envs: ``N(0, max(σ_min, σ0·base^(t/every)))``, t = frames.

    Zero while ``t < random_frames`` (the warm-up actions are plain uniform, as ours). A
    ``VectorizedActionNoise`` so SB3 does not copy it per env; each call is one vec step.
    """

    def __init__(
        self,
        n_envs: int,
        action_dim: int,
        schedule: Mapping[str, float],
        random_frames: int,
        seed: int | None = None,
    ) -> None:
        self.n_envs, self.action_dim = int(n_envs), int(action_dim)
        self.schedule, self.random_frames = dict(schedule), int(random_frames)
        self.frames = 0
        self.rng = np.random.default_rng(seed)

    def sigma(self, frames: int) -> float:
        """Noise std after ``frames`` env frames (0 during the random warm-up)."""
        if frames < self.random_frames:
            return 0.0
        return exploration_sigma(frames, **self.schedule)

    def __call__(self) -> np.ndarray:
        sigma = self.sigma(self.frames)
        self.frames += self.n_envs
        out = np.zeros((self.n_envs, self.action_dim), dtype=np.float32)
        if sigma > 0:
            out[:] = self.rng.normal(0.0, sigma, size=out.shape)
        return out

    def reset(self, indices: Iterable[int] | None = None) -> None:
        """Nothing to reset (no per-episode state)."""

    def __repr__(self) -> str:
        return f"DecayingGaussianNoise(n_envs={self.n_envs}, {self.schedule})"


class MatchedTD3(TD3):
    """SB3 ``TD3`` with uniform random actions until ``random_frames`` (default: learning_starts).

    SB3 ties the random-action phase and the first update to one ``learning_starts``; ours acts
    randomly for whole collector batches (10240 frames) and updates from frame 10000 on.
    """

    random_frames: int | None = None

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        start = learning_starts if self.random_frames is None else self.random_frames
        return super()._sample_action(start, action_noise, n_envs)


class OutcomeWindow:
    """Outcomes (goal / collision / timeout) of the last ``window`` finished episodes."""

    def __init__(self, window: int = 100) -> None:
        self.window: deque[str] = deque(maxlen=window)
        self.count = 0

    def add(self, info: Mapping[str, Any]) -> None:
        """Record the episode that ended with ``info`` (the adapter's final-step info)."""
        events = info.get("events", {})
        if events.get("timeout"):
            self.window.append("timeout")  # mutually exclusive; timeout wins (Eq. 15)
        elif events.get("collision"):
            self.window.append("collision")
        elif events.get("goal") or info.get("is_success"):
            self.window.append("goal")
        else:
            raise ValueError(f"an episode ended without goal, collision or timeout: {events}")
        self.count += 1

    def rates(self) -> dict[str, float]:
        """``success_rate``, ``collision_rate``, ``timeout_rate`` (empty before any episode)."""
        if not self.window:
            return {}
        k = len(self.window)
        names = {"goal": "success_rate", "collision": "collision_rate", "timeout": "timeout_rate"}
        return {names[o]: sum(x == o for x in self.window) / k for o in OUTCOMES}


class WallClockCallback(BaseCallback):
    """Stops SB3 after ``seconds``; tracks outcomes, a learning curve and prints progress."""

    def __init__(self, seconds: float, log_every: int, print_every: float, window: int) -> None:
        super().__init__()
        self.seconds, self.log_every, self.print_every = seconds, int(log_every), print_every
        self.outcomes = OutcomeWindow(window)
        self.curve: list[dict[str, float]] = []
        self.t0 = self.last_print = 0.0
        self.next_log = self.log_every

    def _on_training_start(self) -> None:
        self.t0 = self.last_print = time.perf_counter()

    def row(self) -> dict[str, Any]:
        """Frames, updates, episodes, elapsed seconds and the window's rates now."""
        return {
            "frames": int(self.model.num_timesteps),
            "updates": int(self.model._n_updates),
            "episodes": self.outcomes.count,
            "elapsed_s": time.perf_counter() - self.t0,
            **self.outcomes.rates(),
        }

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done:
                self.outcomes.add(info)
        if self.model.num_timesteps >= self.next_log:
            self.curve.append(self.row())
            self.next_log = (self.model.num_timesteps // self.log_every + 1) * self.log_every
        now = time.perf_counter()
        if now - self.last_print >= self.print_every:
            self.last_print = now
            print(progress_line("sb3", self.row()), flush=True)
        return now - self.t0 < self.seconds


def progress_line(side: str, row: Mapping[str, Any]) -> str:
    """One progress line: frames, frames/s, updates, updates/s, success rate."""
    el = max(float(row.get("elapsed_s") or 0.0), 1e-9)
    succ = row.get("success_rate")
    s = "-" if succ is None else f"{succ:.2f}"
    return (
        f"[{side}] {el:7.1f} s  frames {row['frames']:>9,}  ({row['frames'] / el:7.0f}/s)  "
        f"updates {row['updates']:>8,}  ({row['updates'] / el:6.1f}/s)  "
        f"episodes {row.get('episodes', 0):>6}  success {s}"
    )


def make_sb3_model(cfg: Mapping[str, Any], st: Mapping[str, Any], seed: int) -> MatchedTD3:
    """SB3 ``TD3`` on ``st["n_envs"]`` ``DeepSeaMining-v0`` envs with ``cfg``'s EnvConfig."""
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from deepsea_rl.gym_env import ENV_ID
    from deepsea_rl.hydra_config import env_config_from_hydra

    env_cfg = env_config_from_hydra(cfg)  # the same EnvConfig as ours (num_envs -> 1 per env)
    venv = make_vec_env(
        lambda: gym.make(ENV_ID, config=env_cfg),
        n_envs=st["n_envs"],
        seed=seed,
        vec_env_cls=DummyVecEnv,
    )
    noise = DecayingGaussianNoise(
        st["n_envs"], 4, st["exploration"], st["random_frames"], seed=seed
    )
    policy = LayerNormTD3Policy if st["critic_layer_norm"] else TD3Policy
    model = MatchedTD3(
        policy,
        venv,
        learning_rate=st["learning_rate"],
        buffer_size=st["buffer_size"],
        learning_starts=st["learning_starts"],
        batch_size=st["batch_size"],
        tau=st["tau"],
        gamma=st["gamma"],
        train_freq=(st["train_freq"], "step"),
        gradient_steps=st["gradient_steps"],
        action_noise=noise,
        n_steps=st["n_steps"],
        policy_delay=st["policy_delay"],
        target_policy_noise=st["target_policy_noise"],
        target_noise_clip=st["target_noise_clip"],
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs={"net_arch": {"pi": st["actor_hidden"], "qf": st["critic_hidden"]}},
    )
    model.random_frames = st["random_frames"]
    return model


def sb3_networks(model: TD3) -> dict[str, str]:
    """The actor and first critic of ``model`` as one-line module listings."""

    def layers(m: nn.Module) -> str:
        return " ".join(type(x).__name__ for x in m.modules() if not list(x.children()))

    return {
        "actor": layers(model.policy.actor.mu),
        "critic_0": layers(model.policy.critic.q_networks[0]),
        "n_critics": str(len(model.policy.critic.q_networks)),
        "replay_buffer": type(model.replay_buffer).__name__,
    }


def run_sb3(
    overrides: Sequence[str],
    minutes: float,
    seed: int,
    n_envs: int | None = None,
    train_freq: int | None = None,
    print_every: float = 30.0,
) -> dict[str, Any]:
    """Train SB3 for ``minutes`` of wall time (one torch thread); returns its summary."""
    torch.set_num_threads(1)
    cfg = compose_config(overrides)
    st = sb3_settings(cfg, n_envs, train_freq)
    model = make_sb3_model(cfg, st, seed)
    cb = WallClockCallback(
        60.0 * minutes,
        int(cfg["train"]["log_every_frames"]),
        print_every,
        int(cfg["train"].get("rate_window", 100)),
    )
    model.learn(total_timesteps=10**12, callback=cb)
    final = cb.row()
    cb.curve.append(final)
    model.get_env().close()
    el = max(final["elapsed_s"], 1e-9)
    return {
        **final,
        "frames_per_s": final["frames"] / el,
        "updates_per_s": final["updates"] / el,
        "curve": cb.curve,
        "settings": {
            **st,
            "seed": seed,
            "torch_threads": torch.get_num_threads(),
            "vec_env": "DummyVecEnv",
            "networks": sb3_networks(model),
            "optimizer": "torch.optim.Adam (SB3 default)",
            "device": "cpu",
        },
    }


# ---------------------------------------------------------------------------- ours
def ours_command(
    minutes: float, seed: int, run_dir: str | Path, overrides: Sequence[str] = ()
) -> list[str]:
    """The ``train.py`` command line of ours' side (user ``overrides`` come last and win)."""
    return [
        sys.executable,
        str(ROOT / "train.py"),
        *BASE_OVERRIDES,
        "algo.num_threads=1",
        f"seed={seed}",
        f"train.max_minutes={minutes:g}",
        *OURS_FIXED,
        "train.validate_every_frames=null",
        *overrides,
        f"hydra.run.dir={run_dir}",
    ]


def ours_curve(scalars: Mapping[str, tuple[list[int], list[float]]]) -> list[dict[str, Any]]:
    """One row per log step of ours' CSV scalars: frames, updates, episodes, elapsed, rates.

    ``elapsed_s`` is the running sum of ``time/interval_s`` (the wall time of each interval).
    """
    frames, _ = scalars.get("train/frames", ([], []))
    cols = {
        "updates": "train/updates",
        "episodes": "train/episodes",
        "success_rate": "train/success_rate",
        "collision_rate": "train/collision_rate",
        "timeout_rate": "train/timeout_rate",
    }
    by_step = {k: dict(zip(*scalars[v], strict=True)) for k, v in cols.items() if v in scalars}
    intervals = dict(zip(*scalars.get("time/interval_s", ([], [])), strict=True))
    rows, elapsed = [], 0.0
    for step in frames:
        elapsed += intervals.get(step, 0.0)
        row: dict[str, Any] = {"frames": int(step), "elapsed_s": elapsed}
        for key, series in by_step.items():
            if step in series:
                row[key] = int(series[step]) if key in ("updates", "episodes") else series[step]
        rows.append(row)
    return rows


def summarize_ours(
    scalars: Mapping[str, tuple[list[int], list[float]]], summary: Mapping[str, Any]
) -> dict[str, Any]:
    """Ours' totals from ``summary.json`` (loop wall time) and its curve from the CSV scalars."""
    el = float(summary["elapsed_s"])
    out: dict[str, Any] = {
        "frames": int(summary["frames"]),
        "updates": int(summary["updates"]),
        "episodes": int(summary["episodes"]),
        "elapsed_s": el,
        "frames_per_s": int(summary["frames"]) / el if el > 0 else 0.0,
        "updates_per_s": int(summary["updates"]) / el if el > 0 else 0.0,
    }
    curve = ours_curve(scalars)
    for key in ("success_rate", "collision_rate", "timeout_rate"):
        value = summary.get(f"train/{key}", value_at(curve, out["frames"], key))
        if value is not None:
            out[key] = float(value)
    out["curve"] = curve
    return out


def value_at(curve: Sequence[Mapping[str, Any]], frames: int, key: str) -> float | None:
    """``key`` of the last ``curve`` row with ``frames <= frames`` that has it (else ``None``)."""
    best = None
    for row in curve:
        if row["frames"] <= frames and row.get(key) is not None:
            best = float(row[key])
    return best


def read_ours(run_dir: Path) -> dict[str, Any]:
    """Summary, curve and resolved settings of ours' finished run in ``run_dir``."""
    from omegaconf import OmegaConf

    from deepsea_rl.logging_utils import read_scalars

    summary = json.loads((run_dir / "summary.json").read_text())
    out = summarize_ours(read_scalars(run_dir), summary)
    resolved = OmegaConf.to_container(OmegaConf.load(run_dir / "resolved_config.yaml"))
    keep = ("seed", "algo", "train", "env", "noise", "reward")
    out["settings"] = {k: resolved[k] for k in keep if k in resolved}
    out["stop_reason"] = summary.get("stop_reason")
    return out


# ---------------------------------------------------------------------------- comparison
def rates_after(curve: Sequence[Mapping[str, Any]], frames: int) -> dict[str, float] | None:
    """Frames/s and updates/s between the first curve row at ``>= frames`` and the last row.

    With ``frames`` = the end of the random warm-up this is the training phase alone (the
    warm-up runs at pure env speed, no updates). ``None`` with fewer than two such rows.
    """
    rows = [r for r in curve if r["frames"] >= frames]
    if len(rows) < 2 or rows[-1]["elapsed_s"] <= rows[0]["elapsed_s"]:
        return None
    a, b = rows[0], rows[-1]
    dt = b["elapsed_s"] - a["elapsed_s"]
    return {
        "from_frames": int(a["frames"]),
        "to_frames": int(b["frames"]),
        "frames_per_s": (b["frames"] - a["frames"]) / dt,
        "updates_per_s": (b["updates"] - a["updates"]) / dt,
    }


def compare(ours: Mapping[str, Any], sb3: Mapping[str, Any]) -> dict[str, Any]:
    """Ratios ours / SB3 (whole run and after the warm-up) and success at SB3's frame count."""

    def ratio(a: Mapping[str, Any] | None, b: Mapping[str, Any] | None, key: str) -> float | None:
        return a[key] / b[key] if a is not None and b is not None and b.get(key) else None

    fps = ratio(ours, sb3, "frames_per_s")
    warm = int(sb3.get("settings", {}).get("random_frames", 0))
    after = {"ours": rates_after(ours["curve"], warm), "sb3": rates_after(sb3["curve"], warm)}
    return {
        "ratio": {"frames_per_s": fps, "updates_per_s": ratio(ours, sb3, "updates_per_s")},
        "after_warmup": {
            **after,
            "ratio": {
                k: ratio(after["ours"], after["sb3"], k) for k in ("frames_per_s", "updates_per_s")
            },
        },
        "equal_frames": {
            "frames": int(sb3["frames"]),
            "ours_success_rate": value_at(
                ours.get("curve", []), int(sb3["frames"]), "success_rate"
            ),
            "sb3_success_rate": sb3.get("success_rate"),
        },
        "goal": {
            "frames_per_s_ratio_min": GOAL_RATIO,
            "met": fps is not None and fps >= GOAL_RATIO,
        },
    }


def machine_info() -> dict[str, Any]:
    """Versions, CPU count/affinity and the load average now."""
    cpu = ""
    with open("/proc/cpuinfo") if Path("/proc/cpuinfo").exists() else open(os.devnull) as f:
        cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "")
    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "cpu_count": os.cpu_count(),
        "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu_model": cpu,
        "loadavg": list(os.getloadavg()),
    }


# ---------------------------------------------------------------------------- processes
def launch(cmd: Sequence[str], cpu: int | None) -> subprocess.Popen:
    """Start ``cmd`` in the repository root (one OpenMP thread, passive), pinned to ``cpu``."""
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    proc = subprocess.Popen(list(cmd), cwd=ROOT, env=env)
    if cpu is not None:
        os.sched_setaffinity(proc.pid, {cpu})
    return proc


def watch(
    procs: Mapping[str, subprocess.Popen], ours_dir: Path, limit_s: float, print_every: float
) -> dict[str, int]:
    """Wait for ``procs`` (killed after ``limit_s``), printing ours' progress from its CSVs."""
    from deepsea_rl.logging_utils import read_scalars

    t0 = last = time.perf_counter()
    shown = -1
    while any(p.poll() is None for p in procs.values()):
        time.sleep(1.0)
        now = time.perf_counter()
        if now - t0 > limit_s:
            for name, p in procs.items():
                if p.poll() is None:
                    print(f"[{name}] past {limit_s:.0f} s: terminating", flush=True)
                    p.terminate()
            for p in procs.values():
                p.wait(timeout=120)
            break
        if "ours" in procs and procs["ours"].poll() is None and now - last >= print_every:
            last = now
            curve = ours_curve(read_scalars(ours_dir)) if ours_dir.exists() else []
            if curve and curve[-1]["frames"] != shown:
                shown = curve[-1]["frames"]
                print(progress_line("ours", curve[-1]), flush=True)
    return {name: int(p.returncode) for name, p in procs.items()}


def pick_cpus(parallel: bool) -> tuple[int | None, int | None]:
    """``(ours' cpu, SB3's cpu)``: two distinct cores for ``--parallel``, else no pinning."""
    if not parallel or not hasattr(os, "sched_getaffinity"):
        return None, None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        print("warning: fewer than 2 usable cores; --parallel runs both sides on one core")
        return None, None
    return cpus[0], cpus[1]


def run_sides(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """Run ours and SB3 (sequentially or in parallel); returns both summaries."""
    ours_dir, sb3_out = work / "ours", work / "sb3.json"
    ours_cmd = ours_command(args.minutes, args.seed, ours_dir, args.override)
    sb3_cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker-out",
        str(sb3_out),
        "--minutes",
        f"{args.minutes:g}",
        "--seed",
        str(args.seed),
        "--print-every",
        f"{args.print_every:g}",
    ]
    if args.sb3_envs:
        sb3_cmd += ["--sb3-envs", str(args.sb3_envs)]
    if args.sb3_train_freq:
        sb3_cmd += ["--sb3-train-freq", str(args.sb3_train_freq)]
    for o in args.override:
        sb3_cmd += ["--override", o]
    print("ours:", " ".join(ours_cmd), flush=True)
    print("sb3: ", " ".join(sb3_cmd), flush=True)
    cpu_ours, cpu_sb3 = pick_cpus(args.parallel)
    limit = 60.0 * args.minutes + args.grace
    if args.parallel:
        procs = {"ours": launch(ours_cmd, cpu_ours), "sb3": launch(sb3_cmd, cpu_sb3)}
        codes = watch(procs, ours_dir, limit, args.print_every)
    else:
        codes = {}
        for name, cmd in (("ours", ours_cmd), ("sb3", sb3_cmd)):
            codes.update(watch({name: launch(cmd, None)}, ours_dir, limit, args.print_every))
    bad = {k: v for k, v in codes.items() if v != 0}
    if bad:
        raise SystemExit(f"a side failed (exit codes {bad}); logs under {work}")
    ours = read_ours(ours_dir)
    ours.update(command=ours_cmd, run_dir=str(ours_dir), cpu=cpu_ours)
    sb3 = json.loads(sb3_out.read_text())
    sb3.update(command=sb3_cmd, cpu=cpu_sb3)
    return {"ours": ours, "sb3": sb3}


# ---------------------------------------------------------------------------- report / CLI
def fmt(x: Any, spec: str) -> str:
    """``format(x, spec)``, or ``-`` for ``None``."""
    return "-" if x is None else format(x, spec)


def report(result: Mapping[str, Any]) -> str:
    """The comparison as a small text table."""
    lines = [
        f"{'side':<5} {'frames':>10} {'updates':>9} {'wall s':>8} {'frames/s':>9} "
        f"{'updates/s':>9} {'success':>8} {'episodes':>8}"
    ]
    for side in ("ours", "sb3"):
        r = result[side]
        lines.append(
            f"{side:<5} {r['frames']:>10,} {r['updates']:>9,} {r['elapsed_s']:>8.1f} "
            f"{r['frames_per_s']:>9.1f} {r['updates_per_s']:>9.2f} "
            f"{fmt(r.get('success_rate'), '.2f'):>8} {r['episodes']:>8}"
        )
    ratio, eq, goal = result["ratio"], result["equal_frames"], result["goal"]
    lines.append(
        f"ours / sb3: frames/s x{fmt(ratio['frames_per_s'], '.2f')}, "
        f"updates/s x{fmt(ratio['updates_per_s'], '.2f')} "
        f"(goal >= x{goal['frames_per_s_ratio_min']:g}: {'met' if goal['met'] else 'not met'})"
    )
    for side in ("ours", "sb3"):
        aw = result["after_warmup"][side]
        if aw is not None:
            lines.append(
                f"{side} after the warm-up (frames {aw['from_frames']:,}-{aw['to_frames']:,}): "
                f"{aw['frames_per_s']:.1f} frames/s, {aw['updates_per_s']:.2f} updates/s"
            )
    aw_ratio = result["after_warmup"]["ratio"]
    lines.append(
        f"ours / sb3 after the warm-up: frames/s x{fmt(aw_ratio['frames_per_s'], '.2f')}, "
        f"updates/s x{fmt(aw_ratio['updates_per_s'], '.2f')}"
    )
    lines.append(
        f"at SB3's {eq['frames']:,} frames: success ours {fmt(eq['ours_success_rate'], '.2f')} "
        f"(last log at or before), sb3 {fmt(eq['sb3_success_rate'], '.2f')}"
    )
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options (``--worker-out`` is the internal SB3 worker mode)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=20.0, help="wall time per side (default 20)")
    p.add_argument("--seed", type=int, default=24, help="seed of both sides (default 24)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--sequential", action="store_true", help="one side after the other (default)"
    )
    mode.add_argument("--parallel", action="store_true", help="both at once, one core each")
    p.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="Hydra override for both sides (repeatable), e.g. algo.critic_layer_norm=false",
    )
    p.add_argument("--sb3-envs", type=int, default=None, help="SB3 envs (default algo.num_envs)")
    p.add_argument(
        "--sb3-train-freq",
        type=int,
        default=None,
        help="SB3 vec steps between trainings (default algo.steps_per_batch)",
    )
    p.add_argument("--print-every", type=float, default=None, help="progress period in s")
    p.add_argument("--grace", type=float, default=900.0, help="s beyond --minutes before a kill")
    p.add_argument("--work-dir", type=Path, default=None, help="run dirs (default under results)")
    p.add_argument("--json", type=Path, default=RESULTS, help=f"output (default {RESULTS})")
    p.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.minutes <= 0:
        p.error("--minutes must be > 0")
    if args.print_every is None:
        args.print_every = min(30.0, max(5.0, 60.0 * args.minutes / 10))
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison (or, with ``--worker-out``, only the SB3 side) and write the JSON."""
    args = parse_args(argv)
    if args.worker_out is not None:
        out = run_sb3(
            args.override,
            args.minutes,
            args.seed,
            args.sb3_envs,
            args.sb3_train_freq,
            args.print_every,
        )
        args.worker_out.parent.mkdir(parents=True, exist_ok=True)
        args.worker_out.write_text(json.dumps(out, indent=2))
        return 0
    cfg = compose_config(args.override)
    sb3_settings(cfg, args.sb3_envs, args.sb3_train_freq)  # fail before any run starts
    work = args.work_dir or RUNS / time.strftime("%Y-%m-%d_%H-%M-%S")
    work.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    sides = run_sides(args, work)
    machine["loadavg_end"] = list(os.getloadavg())
    from deepsea_rl.hydra_config import env_config_from_hydra

    result = {
        "bench": "sb3_compare",
        "mode": "parallel" if args.parallel else "sequential",
        "minutes_per_side": args.minutes,
        "seed": args.seed,
        "overrides": [*BASE_OVERRIDES, *args.override],
        "env_config": dataclasses.asdict(env_config_from_hydra(cfg)),
        "machine": machine,
        **sides,
    }
    result.update(compare(sides["ours"], sides["sb3"]))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2, default=str))
    print(report(result))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
