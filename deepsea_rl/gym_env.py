"""Gymnasium adapter ``DeepSeaMining-v0``: one episode at a time on the torch core of ``MiningEnv``.

``DeepSeaMiningEnv`` wraps a :class:`~deepsea_rl.env.MiningEnv` with ``num_envs = 1`` (same
physics, layouts, noise, reward), so a seed gives the same episode in both::

    import gymnasium as gym
    import deepsea_rl.gym_env  # registers DeepSeaMining-v0 (or: gym.make("deepsea_rl.gym_env:..."))

    env = gym.make("DeepSeaMining-v0", scenario="ope", noise={"enabled": False})
    obs, info = env.reset(seed=24)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Spaces: observation ``Box(-1, 1, (12,), float32)`` (Eq. 9, layout in ``docs/ARCHITECTURE.md``;
``(12 + 2 (k - 1),)`` with ``observed_obstacles=k``);
action ``Box(-1, 1, (4,), float32)`` in the order L1 L2 R1 R2 (Eq. 10; values outside [-1, 1]
are clipped, non-finite values raise ``ValueError``).

Episode end -- how ``MiningEnv``'s keys map onto Gymnasium's pair:

* ``terminated`` = ``MiningEnv``'s ``terminal`` key: goal reached or collision, **and the
  timeout when** ``EnvConfig.timeout_is_terminal`` (the paper default, Eq. 18: no bootstrap at
  the timeout). A value-based learner that bootstraps on ``not terminated`` therefore follows the
  paper.
* ``truncated`` = timeout and not ``terminal``, i.e. the timeout only when
  ``timeout_is_terminal=False`` (the textbook-correct choice: bootstrap from the last state).
* Exactly one of them is true at the end of an episode; ``info["events"]`` tells which event
  ended it (``goal`` / ``collision`` / ``timeout``, mutually exclusive, timeout wins, Eq. 15).

The step budget is ``EnvConfig.max_steps``; the registration sets no ``max_episode_steps``
(a ``TimeLimit`` wrapper would report the timeout as a truncation even when it is terminal).

Importing this module only needs ``gymnasium`` and ``numpy``: torch and TorchRL are imported when
the first environment is built, so a package ``__init__`` may import it to register the id.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from deepsea_rl import keys as K
from deepsea_rl.config import EnvConfig

if TYPE_CHECKING:
    from deepsea_rl.env import MiningEnv
    from deepsea_rl.scenarios import Layout

__all__ = ["ENV_ID", "DeepSeaMiningEnv", "register"]

ENV_ID = "DeepSeaMining-v0"
ENTRY_POINT = "deepsea_rl.gym_env:DeepSeaMiningEnv"

_SECTIONS = ("robot", "soil", "noise", "reward", "scenarios")
_KIND_NAMES = {0: "free", 1: "roe", 2: "ope", 3: "path"}  # = deepsea_rl.scenarios.KIND_IDS


def _merge_config(config: EnvConfig | Mapping | None, overrides: Mapping[str, Any]) -> EnvConfig:
    """``config`` with keyword ``overrides`` applied; ``num_envs`` forced to 1.

    A mapping given for a section (``noise={"mu": 0.0}``) updates only the named fields of that
    section; a dataclass instance replaces the section. Unknown names raise ``ValueError``.
    """
    if config is None:
        base = EnvConfig()
    elif isinstance(config, EnvConfig):
        base = config
    else:
        base = EnvConfig.from_dict(config)
    num_envs = overrides.get("num_envs", 1)
    if num_envs != 1:
        raise ValueError(
            f"DeepSeaMiningEnv runs one episode at a time (num_envs=1), got num_envs={num_envs!r}; "
            "use deepsea_rl.env.MiningEnv or gymnasium's vector API for batches"
        )
    data = base.to_dict()
    for key, value in overrides.items():
        if key in _SECTIONS and isinstance(value, Mapping):
            data[key] = {**data[key], **dict(value)}
        elif key in _SECTIONS and dataclasses.is_dataclass(value):
            data[key] = dataclasses.asdict(value)
        else:
            data[key] = value
    data["num_envs"] = 1
    return EnvConfig.from_dict(data)


def _scalar(t: Any) -> float:
    return float(t.reshape(-1)[0].item())


def _flag(t: Any) -> bool:
    return bool(t.reshape(-1)[0].item())


def _array(t: Any) -> np.ndarray:
    return t.detach().cpu().reshape(-1).numpy().copy()


class DeepSeaMiningEnv(gym.Env):
    """Single-episode Gymnasium environment of the deep-sea mining robot (``DeepSeaMining-v0``).

    Args:
        config: an :class:`~deepsea_rl.config.EnvConfig` (or a mapping of its fields); its
            ``num_envs`` is ignored (always 1). Defaults = SPEC (DTE, 600 steps, noise on).
        render_mode: only ``None`` (no rendering).
        device: torch device of the underlying ``MiningEnv``.
        fixed_layout: a one-row :class:`~deepsea_rl.scenarios.Layout` every reset returns to
            (evaluation); by default each reset samples a layout of ``config.scenario``.
        **overrides: ``EnvConfig`` fields on top of ``config``: ``scenario="roe"``,
            ``max_steps=300``, ``timeout_is_terminal=False``, ``noise={"enabled": False}``,
            ``reward={"k1": 4.0}``, ``scenarios={...}``, ``robot=...``, ``soil=...``.

    Seeding: ``reset(seed=s)`` seeds the torch generator of the core with ``s`` (so the episode
    equals ``MiningEnv(num_envs=1, seed=s)``'s first one); ``reset()`` continues the stream. The
    first reset without any seed draws one from ``self.np_random`` (OS entropy, Gymnasium style).

    ``info`` (reset and step; python / numpy values, true = noise-free quantities):
    ``pose`` (3,) float32 [x m, y m, heading rad]; ``speed`` m/s; ``yaw_rate`` rad/s;
    ``wheel_speed`` (4,) rad/s; ``slip`` (4,); ``target`` (2,) m (current waypoint);
    ``target_distance`` m; ``obstacle_distance`` m (surface distance, ``detection_radius`` if
    none within it); ``step_count`` int; ``waypoint_index`` int; ``scenario`` str (free / roe /
    ope / path); ``terminal`` bool; ``events`` {goal, collision, timeout: bool}; ``reward_terms``
    {r_tf, r_v, r_oa, r_slip: float}; ``is_success`` bool (= goal).
    """

    metadata = {"render_modes": [], "render_fps": 2}  # one control step = 0.5 s

    def __init__(
        self,
        config: EnvConfig | Mapping | None = None,
        *,
        render_mode: str | None = None,
        device: str = "cpu",
        fixed_layout: Layout | None = None,
        **overrides: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(
                f"DeepSeaMiningEnv has no rendering; render_mode must be None, got {render_mode!r}"
            )
        self.render_mode = None
        self.config = _merge_config(config, overrides)
        from deepsea_rl.env import MiningEnv  # torch-heavy: imported on first construction

        self._core: MiningEnv = MiningEnv(
            self.config, seed=0, device=device, fixed_layout=fixed_layout
        )
        self.observation_space = spaces.Box(
            -1.0, 1.0, shape=(self._core.observation_dim,), dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._seeded = False
        self._needs_reset = True
        self._closed = False

    # ------------------------------------------------------------------ helpers
    @property
    def core(self) -> MiningEnv:
        """The underlying one-env :class:`~deepsea_rl.env.MiningEnv` (layout, robot state)."""
        return self._core

    @staticmethod
    def _info(td: Any) -> dict[str, Any]:
        events = {k: _flag(td.get(("events", k))) for k in ("goal", "collision", "timeout")}
        terms = {k: _scalar(td.get(("reward_terms", k))) for k in ("r_tf", "r_v", "r_oa", "r_slip")}
        kind = int(td.get("scenario").reshape(-1)[0].item())
        return {
            "pose": _array(td.get("pose")),
            "speed": _scalar(td.get("speed")),
            "yaw_rate": _scalar(td.get("yaw_rate")),
            "wheel_speed": _array(td.get("wheel_speed")),
            "slip": _array(td.get("slip")),
            "target": _array(td.get("target")),
            "target_distance": _scalar(td.get("target_distance")),
            "obstacle_distance": _scalar(td.get("obstacle_distance")),
            "step_count": int(td.get("step_count").reshape(-1)[0].item()),
            "waypoint_index": int(td.get("waypoint_index").reshape(-1)[0].item()),
            "scenario": _KIND_NAMES.get(kind, str(kind)),
            K.TERMINAL: _flag(td.get(K.TERMINAL)),
            "events": events,
            "reward_terms": terms,
            "is_success": events["goal"],
        }

    @staticmethod
    def _obs(td: Any) -> np.ndarray:
        return _array(td.get("observation")).astype(np.float32, copy=False)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("DeepSeaMiningEnv is closed")

    # ------------------------------------------------------------------ Gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode; ``seed`` reseeds the torch core (``MiningEnv.set_seed``).

        ``options`` is accepted for API compatibility; no option is supported yet (any key
        raises ``ValueError``).
        """
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0
        ):
            raise ValueError(f"DeepSeaMiningEnv.reset seed must be an integer >= 0, got {seed!r}")
        super().reset(seed=seed)
        self._check_open()
        if options:
            raise ValueError(f"DeepSeaMiningEnv.reset supports no options, got {sorted(options)}")
        if seed is not None:
            self._core.set_seed(int(seed))
            self._seeded = True
        elif not self._seeded:
            self._core.set_seed(int(self.np_random.integers(0, 2**31 - 1)))
            self._seeded = True
        td = self._core.reset()
        self._needs_reset = False
        return self._obs(td), self._info(td)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control step (0.5 s); see the module docstring for ``terminated``/``truncated``."""
        self._check_open()
        if self._needs_reset:
            raise RuntimeError(
                "DeepSeaMiningEnv.step called before reset() or after the episode ended; "
                "call reset() first"
            )
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"action must be 4 numbers, got {action!r}") from err
        if a.size != 4:
            raise ValueError(f"action must have 4 values (L1 L2 R1 R2), got shape {a.shape}")
        a = a.reshape(4)
        if not np.isfinite(a).all():
            raise ValueError(
                f"DeepSeaMiningEnv.step got a non-finite action {a.tolist()}; actions must be "
                "finite numbers in [-1, 1]"
            )
        import torch
        from tensordict import TensorDict

        act = torch.as_tensor(np.clip(a, -1.0, 1.0), dtype=torch.float32, device=self._core.device)
        td = TensorDict(
            {"action": act.view(1, 4)}, batch_size=self._core.batch_size, device=self._core.device
        )
        nxt = self._core.step(td).get("next")
        reward = _scalar(nxt.get("reward"))
        terminal = _flag(nxt.get(K.TERMINAL))
        timeout = _flag(nxt.get(K.TRUNCATED))
        terminated = terminal
        truncated = timeout and not terminal
        if terminated or truncated:
            self._needs_reset = True
        if not math.isfinite(reward):  # a physics blow-up must not pass silently
            raise RuntimeError(f"MiningEnv produced a non-finite reward {reward!r}")
        return self._obs(nxt), reward, terminated, truncated, self._info(nxt)

    def close(self) -> None:
        """Release the torch core; safe to call twice."""
        if not self._closed:
            self._closed = True
            core, self._core = self._core, None
            if core is not None and not getattr(core, "is_closed", False):
                core.close()


def register() -> None:
    """Register ``DeepSeaMining-v0`` with Gymnasium (idempotent; runs on import of this module)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=ENTRY_POINT, nondeterministic=False)


register()
