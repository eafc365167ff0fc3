"""``MiningEnv``: the batched TorchRL environment of the path-following + obstacle-avoidance task.

Hundreds or thousands of episodes step in parallel as one ``[num_envs]`` batch on the torch
physics core of :mod:`deepsea_rl.dynamics`. Observation (Eq. 9), action (Eq. 10), reward and
episode end (Eqs. 11-15) follow SPEC §2-§3; see ``docs/ARCHITECTURE.md`` for every key.

Episode end: goal and collision set ``terminated``; the step budget sets ``truncated`` (never
``terminated``). ``terminal`` is what a value target must treat as terminal: ``terminated``, plus
the timeout when ``EnvConfig.timeout_is_terminal`` (the paper's choice, Eq. 18).
"""

from __future__ import annotations

import logging
import math
import numbers
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from deepsea_rl import keys as K
from deepsea_rl.config import EnvConfig, RewardConfig
from deepsea_rl.dynamics import (
    DynamicsParams,
    PhysicsConstants,
    RobotState,
    control_step,
    draw_step_noise,
    wheel_command,
)
from deepsea_rl.observation import (
    build_observation,
    nearest_obstacle,
    nearest_obstacles,
    observation_dim,
    relative_bearing,
    sensor_noise,
)
from deepsea_rl.rewards import step_reward
from deepsea_rl.scenarios import KIND_IDS, Layout, sample_layouts

__all__ = ["MiningEnv", "StepConstants", "make_env", "observe", "transition", "true_geometry"]

_log = logging.getLogger(__name__)

REWARD_TERMS = ("r_tf", "r_v", "r_oa", "r_slip")
EVENTS = ("goal", "collision", "timeout")
#: ATen's elementwise float32 CPU kernels run in unrolled SIMD chunks of 32 values (AVX-512;
#: 16 with AVX2) and finish a tensor's last ``numel mod 32`` values in a scalar loop, whose
#: transcendental functions may round differently. :meth:`MiningEnv.set_active_rows` keeps the
#: last ``num_envs mod ACTIVE_BLOCK`` rows last and every other row inside whole chunks, so a
#: row is computed by the same code path as in the full batch (bit-identical results).
ACTIVE_BLOCK = 32


@dataclass(frozen=True)
class StepConstants:
    """Plain constants of one env transition (physics + reward + observation)."""

    physics: PhysicsConstants
    reward: RewardConfig
    wheel_speed_max: float
    detection_radius: float
    collision_radius: float  # m, R_eff
    safety_radius: float  # m, R_eff + D_safe
    timeout_is_terminal: bool
    waypoint_pass_switch: bool = True
    nearest_by_true_distance: bool = False  # NoiseConfig switch (SPEC §2.1 literal: False)
    path_goal_distance: bool = False  # EnvConfig switch (SPEC §2.2 literal: False)
    observed_obstacles: int = 1  # EnvConfig field (SPEC §2.3: 1)

    @classmethod
    def from_config(cls, cfg: EnvConfig, physics: PhysicsConstants) -> StepConstants:
        r = cfg.robot
        if cfg.observed_obstacles > 1 and cfg.noise.nearest_by_true_distance:
            # EnvConfig refuses this at construction; fields changed afterwards land here
            raise ValueError(
                f"env.observed_obstacles={cfg.observed_obstacles} cannot be combined with "
                "noise.nearest_by_true_distance=true (a diagnosis switch for one obstacle)"
            )
        return cls(
            physics=physics,
            reward=cfg.reward,
            wheel_speed_max=r.wheel_speed_max,
            detection_radius=cfg.detection_radius,
            collision_radius=r.effective_radius,
            safety_radius=r.effective_radius + r.safety_distance,
            timeout_is_terminal=cfg.timeout_is_terminal,
            waypoint_pass_switch=cfg.waypoint_pass_switch,
            nearest_by_true_distance=cfg.noise.nearest_by_true_distance,
            path_goal_distance=cfg.path_goal_distance,
            observed_obstacles=cfg.observed_obstacles,
        )


def true_geometry(
    robot: RobotState,
    target: torch.Tensor,
    obstacles: torch.Tensor,
    mask: torch.Tensor,
    detection_radius: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """True (D_RT m, φ_RT rad, D_RO m) to ``target`` [B, 2] and the nearest obstacle."""
    pos = torch.stack((robot.x, robot.y), dim=-1)
    d_rt, phi_rt = relative_bearing(pos, robot.heading, target)
    d_ro, _, _ = nearest_obstacle(
        pos, robot.heading, obstacles[..., :2], obstacles[..., 2], mask, detection_radius
    )
    return d_rt, phi_rt, d_ro


def path_length_after(
    waypoints: torch.Tensor, num_waypoints: torch.Tensor, waypoint: torch.Tensor
) -> torch.Tensor:
    """[B] length (m) of the path beyond the current waypoint ``waypoint``: the sum of the
    segments ``w_k -> w_{k+1}`` from it to the last of the ``num_waypoints`` waypoints (0 for
    the last waypoint, hence always 0 for a single-target layout)."""
    seg = (waypoints[:, 1:] - waypoints[:, :-1]).norm(dim=-1)  # [B, P - 1]
    idx = torch.arange(seg.shape[1], device=seg.device)
    used = (idx >= waypoint.unsqueeze(-1)) & (idx < (num_waypoints - 1).unsqueeze(-1))
    return torch.where(used, seg, 0.0).sum(dim=-1)


def observe(
    robot: RobotState,
    acc_x: torch.Tensor,
    acc_w: torch.Tensor,
    target: torch.Tensor,
    obstacles: torch.Tensor,
    mask: torch.Tensor,
    noise: torch.Tensor | None,
    c: StepConstants,
    path_after: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 9 observation [B, 12] from noisy coordinates (``noise`` [B, 4 + 2 N] or None),
    [B, 12 + 2 (k - 1)] with ``c.observed_obstacles = k`` (the further obstacles appended).

    ``path_after`` [B] (m, with ``c.path_goal_distance``): added to the observed ``D_RT``, so
    a path's target distance is the distance to the goal along the path
    (:func:`path_length_after`), not to the next waypoint.
    """
    pos = torch.stack((robot.x, robot.y), dim=-1)
    obs_xy = obstacles[..., :2]
    if noise is not None:
        pos = pos + noise[:, 0:2]
        target = target + noise[:, 2:4]
        obs_xy = obs_xy + noise[:, 4:].reshape(obs_xy.shape)
    d_rt, phi_rt = relative_bearing(pos, robot.heading, target)
    if path_after is not None:
        d_rt = d_rt + path_after
    more_d = more_phi = None
    if noise is not None and c.nearest_by_true_distance and obs_xy.shape[-2] > 0:
        d_ro, phi_ro = _observe_true_nearest(robot, pos, obstacles, obs_xy, mask, c)
    elif c.observed_obstacles > 1:  # EnvConfig rules out nearest_by_true_distance here
        d_ro, phi_ro, more_d, more_phi = nearest_obstacles(
            pos,
            robot.heading,
            obs_xy,
            obstacles[..., 2],
            mask,
            c.detection_radius,
            c.observed_obstacles,
        )
    else:
        d_ro, phi_ro, _ = nearest_obstacle(
            pos, robot.heading, obs_xy, obstacles[..., 2], mask, c.detection_radius
        )
    hb = c.physics.half_gauge
    v_left = robot.speed - robot.yaw_rate * hb
    v_right = robot.speed + robot.yaw_rate * hb
    return build_observation(
        d_rt, d_ro, phi_rt, phi_ro, v_left, v_right, acc_x, acc_w, robot.slip, more_d, more_phi
    )


def _observe_true_nearest(
    robot: RobotState,
    noisy_pos: torch.Tensor,
    obstacles: torch.Tensor,
    noisy_xy: torch.Tensor,
    mask: torch.Tensor,
    c: StepConstants,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(D_RO m, φ_RO rad) of the obstacle nearest by *true* distance, seen through the noise.

    The obstacle is picked and detected (surface distance < ``detection_radius``) from the true
    coordinates; its reported distance and bearing come from the noisy ones (clamped to the
    detection radius). Not detected: ``D_RO = detection_radius``, ``φ_RO = π/2``, as in
    :func:`nearest_obstacle`.
    """
    true_pos = torch.stack((robot.x, robot.y), dim=-1)
    _, _, idx = nearest_obstacle(
        true_pos, robot.heading, obstacles[..., :2], obstacles[..., 2], mask, c.detection_radius
    )
    detected = idx >= 0
    pick = idx.clamp(min=0).unsqueeze(-1)
    dist, angle = relative_bearing(noisy_pos, robot.heading, noisy_xy)
    surface = (dist - obstacles[..., 2]).gather(-1, pick).squeeze(-1)
    phi = angle.gather(-1, pick).squeeze(-1)
    d_ro = torch.where(detected, surface.clamp(max=c.detection_radius), c.detection_radius)
    phi_ro = torch.where(detected, phi, math.pi / 2)
    return d_ro, phi_ro


def passed_waypoint(
    x: torch.Tensor, y: torch.Tensor, waypoints: torch.Tensor, waypoint: torch.Tensor
) -> torch.Tensor:
    """[B] bool: the robot at ``(x, y)`` (m) is past its current waypoint ``k``.

    "Past" means beyond the line through ``w_k`` perpendicular to the bisector of the path's
    incoming (``w_{k-1} -> w_k``; none for ``k = 0``) and outgoing (``w_k -> w_{k+1}``) segment
    directions, the usual switching rule of waypoint (LOS) guidance. A U-turn (opposite
    directions) gives a zero normal: never "past", only reaching switches there. Callers mask
    the last waypoint (it has no outgoing segment and must be reached).
    """
    rows = torch.arange(waypoints.shape[0], device=waypoints.device)
    last = waypoints.shape[1] - 1
    cur = waypoints[rows, waypoint]
    out_dir = waypoints[rows, (waypoint + 1).clamp(max=last)] - cur
    in_dir = cur - waypoints[rows, (waypoint - 1).clamp(min=0)]
    out_dir = out_dir / out_dir.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    in_dir = in_dir / in_dir.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    normal = out_dir + in_dir
    return (x - cur[:, 0]) * normal[:, 0] + (y - cur[:, 1]) * normal[:, 1] > 1e-6


def transition(
    robot: RobotState,
    action: torch.Tensor,
    xi: torch.Tensor,
    resistance: torch.Tensor,
    noise: torch.Tensor | None,
    waypoints: torch.Tensor,
    num_waypoints: torch.Tensor,
    waypoint: torch.Tensor,
    steps: torch.Tensor,
    max_steps: torch.Tensor,
    obstacles: torch.Tensor,
    mask: torch.Tensor,
    c: StepConstants,
    tracks_first: bool = False,
) -> tuple:
    """One pure env transition: action (Eq. 10) → physics → reward/end (Eq. 15) → observation.

    Random inputs are pre-drawn (``xi``, ``resistance``, sensor ``noise``), so the function is
    deterministic and ``torch.compile``-friendly. Returns ``(robot, outcome, D_RT, D_RO,
    next_waypoint, steps, observation)``; ``outcome`` holds reward, reward terms and flags.
    ``tracks_first=True``: ``action`` ``[4, n]``, ``xi`` ``[substeps, 4, n]`` and the robot's
    ``wheel_speed``/``slip`` ``[4, n]`` (see :func:`to_tracks_first`); the returned robot has
    them as ``[n, 4]`` views again. The compiled step uses it (vectorised physics kernels).
    """
    rows = torch.arange(waypoints.shape[0], device=waypoints.device)
    target = waypoints[rows, waypoint]
    wheel_cmd = wheel_command(action, c.wheel_speed_max)
    track_dim = 0 if tracks_first else -1
    new = control_step(robot, wheel_cmd, xi, resistance, c.physics, track_dim=track_dim)
    if tracks_first:
        new = new._replace(wheel_speed=new.wheel_speed.t(), slip=new.slip.t())
    tc = c.physics.control_dt
    acc_x = (new.speed - robot.speed) / tc
    acc_w = (new.yaw_rate - robot.yaw_rate) / tc
    steps = steps + 1
    d_rt, phi_rt, d_ro = true_geometry(new, target, obstacles, mask, c.detection_radius)
    final = waypoint >= num_waypoints - 1
    timeout = steps >= max_steps
    out = step_reward(
        phi_rt,
        d_rt,
        d_ro,
        new.speed,
        new.slip,
        timeout,
        final,
        c.reward,
        c.collision_radius,
        c.safety_radius,
    )
    terminated = out["goal"] | out["collision"]
    out[K.TERMINATED] = terminated
    out[K.DONE] = terminated | timeout
    out[K.TERMINAL] = terminated | (timeout & c.timeout_is_terminal)
    reached = d_rt <= c.reward.goal_radius
    if c.waypoint_pass_switch:  # [R] beyond SPEC §6's "within L/2": see EnvConfig
        reached = reached | passed_waypoint(new.x, new.y, waypoints, waypoint)
    reached = reached & ~final & ~timeout
    waypoint = waypoint + reached.long()
    after = path_length_after(waypoints, num_waypoints, waypoint) if c.path_goal_distance else None
    obs = observe(new, acc_x, acc_w, waypoints[rows, waypoint], obstacles, mask, noise, c, after)
    return new, out, d_rt, d_ro, waypoint, steps, obs


def to_tracks_first(args: tuple) -> tuple:
    """:func:`transition`'s arguments (without ``c``) in its ``tracks_first=True`` layout.

    Contiguous copies with the four tracks (and ``xi``'s substeps) first, so that every
    per-track operand of the compiled physics is contiguous along the batch. Eager, ~0.4 ms at
    4096 envs.
    """
    robot, action, xi, *rest = args
    robot = robot._replace(
        wheel_speed=robot.wheel_speed.t().contiguous(), slip=robot.slip.t().contiguous()
    )
    return (robot, action.t().contiguous(), xi.permute(1, 2, 0).contiguous(), *rest)


def _transition_tracks_first(*args) -> tuple:
    """:func:`transition` with ``tracks_first=True`` (what the compiled env step compiles)."""
    return transition(*args, tracks_first=True)


def check_device(device: torch.device | str) -> torch.device:
    """``torch.device(device)``; ``ValueError`` naming a bad or unavailable device."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as err:
        detail = str(err).splitlines()[0][:80] if str(err) else type(err).__name__
        raise ValueError(f"unknown torch device {device!r} ({detail})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available")
    return dev


class MiningEnv(EnvBase):
    """Batched deep-sea mining robot environment (``batch_size = [num_envs]``).

    Args:
        config: an :class:`EnvConfig` (or a mapping of its fields); defaults = SPEC.
        seed: seeds the environment's ``torch.Generator`` (layouts, noise, xi, resistance).
        device: torch device of all tensors.
        fixed_layout: if given, env ``i`` always resets to row ``i`` of this layout (used by the
            evaluation protocols); its batch size must equal ``config.num_envs``.
        compile_step: wrap the pure transition (physics, geometry, reward, observation) in
            ``torch.compile`` (fused CPU kernels; the first compiled step compiles for ~2-8 s with
            a warm inductor cache, 25-100 s cold). ``True``: from the first step; ``"auto"``:
            after ``compile_after`` eager steps (short runs, e.g. tests, never pay the compile;
            if compiling fails, e.g. no C++ compiler, it warns and stays eager); ``False``:
            eager. The compile time is logged (``deepsea_rl.env`` logger, INFO) and kept in
            :attr:`compile_seconds`. Compiled and eager steps agree to ~1e-5 (float rounding of
            fused kernels), not bit for bit. Distinct from TorchRL's own ``compile=`` env
            argument, which compiles the whole ``EnvBase.step``.
        compile_after: eager steps before ``compile_step="auto"`` compiles.
        fast_autoreset: ``step_and_maybe_reset`` (collectors, ``rollout``) resets the finished
            rows by row instead of through TorchRL's full-batch reset and ``where`` merge:
            the same draws and values bit for bit, faster at large batches. ``False``:
            TorchRL's path.
    """

    _batch_locked = True

    def __init__(
        self,
        config: EnvConfig | dict | None = None,
        *,
        seed: int | None = 0,
        device: torch.device | str = "cpu",
        fixed_layout: Layout | None = None,
        compile_step: bool | str = False,
        compile_after: int = 1000,
        fast_autoreset: bool = True,
    ) -> None:
        if compile_step not in (True, False, "auto"):
            raise ValueError(f"compile_step must be True, False or 'auto', got {compile_step!r}")
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0
        ):
            raise ValueError(f"MiningEnv seed must be an integer >= 0 or None, got {seed!r}")
        device = check_device(device)
        if config is None:
            config = EnvConfig()
        elif not isinstance(config, EnvConfig):
            config = EnvConfig.from_dict(config)
        self.config = config
        n = config.num_envs
        super().__init__(device=device, batch_size=torch.Size([n]))
        if fixed_layout is not None:
            if fixed_layout.batch_size[0] != n:
                raise ValueError(
                    f"fixed_layout has {fixed_layout.batch_size[0]} rows but num_envs={n}"
                )
            fixed_layout = fixed_layout.to(self.device)
        self._fixed_layout = fixed_layout
        self.params = DynamicsParams(robot=config.robot, soil=config.soil)
        self.constants = PhysicsConstants.from_params(self.params)
        self._constants = StepConstants.from_config(config, self.constants)
        self._transition: Callable[..., tuple] = transition
        self.compile_step = compile_step
        self.compile_after = int(compile_after)
        if not isinstance(fast_autoreset, bool):
            raise ValueError(f"fast_autoreset must be True or False, got {fast_autoreset!r}")
        self.fast_autoreset = fast_autoreset
        self._written_keys: frozenset | None = None
        #: Seconds of the first compiled step (the compilation), None until it ran.
        self.compile_seconds: float | None = None
        self._eager_calls = 0
        self._compiled_pending = False
        if compile_step is True:
            self._start_compiled()
        self._generator = torch.Generator(device=self.device)
        self._make_specs()
        self._allocate_state()
        self.set_seed(0 if seed is None else seed)

    # ------------------------------------------------------------------ compiled step
    def _start_compiled(self) -> None:
        self._transition = torch.compile(_transition_tracks_first, dynamic=False)
        self._compiled_pending = True  # the next call compiles (timed)

    def _call_transition(self, args: tuple) -> tuple:
        """The current transition on ``args`` (its last entry the :class:`StepConstants`)."""
        if self._transition is transition:
            return transition(*args)
        return self._transition(*to_tracks_first(args[:-1]), args[-1])

    def _run_transition(self, *args) -> tuple:
        """``transition(*args)``, eager or compiled per ``compile_step`` (no host sync)."""
        if not self._compiled_pending:
            if self.compile_step == "auto" and self._transition is transition:
                self._eager_calls += 1
                if self._eager_calls > self.compile_after:
                    self._start_compiled()
                    return self._run_transition(*args)
            return self._call_transition(args)
        start = time.perf_counter()
        try:
            out = self._call_transition(args)
        except Exception as exc:  # inductor needs a working C++ toolchain
            if self.compile_step != "auto":
                raise
            warnings.warn(
                f"MiningEnv: torch.compile of the env step failed ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0][:200] if str(exc) else ''}); staying eager",
                RuntimeWarning,
                stacklevel=3,
            )
            self._transition = transition
            self.compile_step = False
            self._compiled_pending = False
            return transition(*args)
        self._compiled_pending = False
        self.compile_seconds = time.perf_counter() - start
        _log.info(
            "MiningEnv: compiled the env step for num_envs=%d in %.1f s",
            self.batch_size[0],
            self.compile_seconds,
        )
        return out

    # ------------------------------------------------------------------ specs and state
    def _make_specs(self) -> None:
        b = self.batch_size
        f32 = torch.float32

        def unb(*shape: int, dtype: torch.dtype = f32) -> Unbounded:
            return Unbounded(shape=(*b, *shape), dtype=dtype, device=self.device)

        def flag() -> Categorical:
            return Categorical(2, shape=(*b, 1), dtype=torch.bool, device=self.device)

        self.action_spec = Bounded(-1.0, 1.0, shape=(*b, 4), dtype=f32, device=self.device)
        self.observation_spec = Composite(
            observation=Bounded(
                -1.0, 1.0, shape=(*b, self.observation_dim), dtype=f32, device=self.device
            ),
            pose=unb(3),
            speed=unb(1),
            yaw_rate=unb(1),
            wheel_speed=unb(4),
            slip=Bounded(-1.0, 1.0, shape=(*b, 4), dtype=f32, device=self.device),
            target=unb(2),
            target_distance=unb(1),
            obstacle_distance=unb(1),
            step_count=unb(1, dtype=torch.int64),
            waypoint_index=unb(1, dtype=torch.int64),
            scenario=unb(1, dtype=torch.int64),
            terminal=flag(),
            reward_terms=Composite({k: unb(1) for k in REWARD_TERMS}, shape=b, device=self.device),
            events=Composite({k: flag() for k in EVENTS}, shape=b, device=self.device),
            shape=b,
            device=self.device,
        )
        self.reward_spec = unb(1)
        self.done_spec = Composite(
            done=flag(), terminated=flag(), truncated=flag(), shape=b, device=self.device
        )

    def _allocate_state(self) -> None:
        n, dev = self.batch_size[0], self.device
        k = (
            self._fixed_layout.obstacles.shape[1]
            if self._fixed_layout is not None
            else self.config.scenarios.num_obstacles
        )
        p = self._fixed_layout.waypoints.shape[1] if self._fixed_layout is not None else 1
        zeros = torch.zeros(n, device=dev)
        self._robot = RobotState(
            zeros.clone(),
            zeros.clone(),
            zeros.clone(),
            zeros.clone(),
            zeros.clone(),
            torch.zeros(n, 4, device=dev),
            torch.zeros(n, 4, device=dev),
        )
        self._layout = Layout(
            start=torch.zeros(n, 3, device=dev),
            waypoints=torch.zeros(n, p, 2, device=dev),
            num_waypoints=torch.ones(n, dtype=torch.int64, device=dev),
            obstacles=torch.zeros(n, k, 3, device=dev),
            obstacle_mask=torch.zeros(n, k, dtype=torch.bool, device=dev),
            max_steps=torch.full((n,), self.config.max_steps, dtype=torch.int64, device=dev),
            kind=torch.zeros(n, dtype=torch.int64, device=dev),
            batch_size=[n],
        )
        self._waypoint = torch.zeros(n, dtype=torch.int64, device=dev)
        self._steps = torch.zeros(n, dtype=torch.int64, device=dev)
        self._f_rand = zeros.clone()
        self._observation = torch.zeros(n, self.observation_dim, device=dev)
        self._rows = torch.arange(n, device=dev)
        self._active: tuple | None = None  # rows stepped (set_active_rows); None = all

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(int(seed) if seed is not None else 0)

    # ------------------------------------------------------------------ public helpers
    @property
    def layout(self) -> Layout:
        """The current episodes' layouts (a view of the env state; do not modify)."""
        return self._layout

    @property
    def observation_dim(self) -> int:
        """Width of ``"observation"``: 12 (SPEC §2.3), or 12 + 2 (k - 1) with
        ``config.observed_obstacles = k``."""
        return observation_dim(self.config.observed_obstacles)

    @property
    def generator(self) -> torch.Generator:
        """The env's random stream (layouts, noise, resistance); checkpoints save its state."""
        return self._generator

    @property
    def robot_state(self) -> RobotState:
        """The current true robot state."""
        return self._robot

    # ------------------------------------------------------------------ core
    def _current_target(self) -> torch.Tensor:
        return self._layout.waypoints[self._rows, self._waypoint]

    def _draw_sensor_noise(self) -> torch.Tensor | None:
        """Eq. 5 noise for robot (2), target (2) and obstacle (2 N) coordinates, or None."""
        noise_cfg = self.config.noise
        if not (noise_cfg.enabled and noise_cfg.mu > 0):
            return None
        width = 4 + 2 * self._layout.obstacles.shape[1]
        return sensor_noise((self.batch_size[0], width), noise_cfg.mu, self._generator, self.device)

    def _observe_at_rest(self, rows: torch.Tensor | None = None) -> torch.Tensor:
        """Noisy observation (Eqs. 5-9) of the robots at rest (zero accelerations), as a reset
        sees them: every row ``[n, 12]``, or the rows ``rows`` only ``[len(rows), 12]``.

        The sensor noise is drawn for the whole batch either way, so the env's random stream
        does not depend on which rows reset.
        """
        noise = self._draw_sensor_noise()
        lay = self._layout
        robot, target, after = self._robot, self._current_target(), self._path_after()
        obstacles, mask = lay.obstacles, lay.obstacle_mask
        if rows is not None:

            def pick(t: torch.Tensor | None) -> torch.Tensor | None:
                return None if t is None else t.index_select(0, rows)

            robot = RobotState(*(pick(f) for f in robot))
            target, obstacles, mask, noise, after = map(
                pick, (target, obstacles, mask, noise, after)
            )
        zeros = torch.zeros_like(robot.x)
        return observe(robot, zeros, zeros, target, obstacles, mask, noise, self._constants, after)

    def _path_after(self) -> torch.Tensor | None:
        """:func:`path_length_after` of the current waypoints with ``path_goal_distance``."""
        if not self._constants.path_goal_distance:
            return None
        lay = self._layout
        return path_length_after(lay.waypoints, lay.num_waypoints, self._waypoint)

    def _true_geometry(self, robot: RobotState) -> tuple[torch.Tensor, ...]:
        """True (D_RT, φ_RT, D_RO) to the current target and nearest obstacle."""
        return true_geometry(
            robot,
            self._current_target(),
            self._layout.obstacles,
            self._layout.obstacle_mask,
            self._constants.detection_radius,
        )

    def _info(
        self,
        robot: RobotState,
        d_rt: torch.Tensor,
        d_ro: torch.Tensor,
        terms: dict,
        events: dict,
        terminal: torch.Tensor,
    ) -> dict:
        col = lambda t: t.unsqueeze(-1)  # noqa: E731
        return {
            "pose": torch.stack((robot.x, robot.y, robot.heading), dim=-1),
            "speed": col(robot.speed),
            "yaw_rate": col(robot.yaw_rate),
            "wheel_speed": robot.wheel_speed,
            "slip": robot.slip,
            "target": self._current_target(),
            "target_distance": col(d_rt),
            "obstacle_distance": col(d_ro),
            "step_count": col(self._steps),
            "waypoint_index": col(self._waypoint),
            # a copy: a reset later writes the layout in place (a collector stacks its steps
            # at the end of the batch, so a view would show the next episode's kind)
            "scenario": col(self._layout.kind).clone(),
            K.TERMINAL: col(terminal),
            "reward_terms": TensorDict({k: col(terms[k]) for k in REWARD_TERMS}, self.batch_size),
            "events": TensorDict({k: col(events[k]) for k in EVENTS}, self.batch_size),
        }

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape[-1:] != (4,):  # shapes are host-side: no sync
            raise ValueError(
                f"MiningEnv.step needs an action of shape [num_envs, 4] (L1 L2 R1 R2), got "
                f"{tuple(action.shape)}"
            )
        if self.device.type != "cpu":
            # No host sync on an accelerator: a device-side assert instead of ``bool(...)``.
            torch._assert_async(
                torch.isfinite(action).all(), "MiningEnv.step got a non-finite action"
            )
        elif not bool(torch.isfinite(action).all()):
            bad = action[~torch.isfinite(action)].flatten()[:4].tolist()
            raise ValueError(
                f"MiningEnv.step got a non-finite action (values {bad}); actions "
                "must be finite numbers in [-1, 1]"
            )
        n = self.batch_size[0]
        xi, resistance = draw_step_noise(
            n, self.params, self._f_rand, self._generator, device=self.device
        )
        lay = self._layout
        args = (
            self._robot,
            action.to(self._robot.x.dtype),
            xi,
            resistance,
            self._draw_sensor_noise(),
            lay.waypoints,
            lay.num_waypoints,
            self._waypoint,
            self._steps,
            lay.max_steps,
            lay.obstacles,
            lay.obstacle_mask,
        )
        if self._active is None:
            result = self._run_transition(*args, self._constants)
        else:
            result = self._active_transition(args, self._active)
        robot, out, d_rt, d_ro, waypoint, steps, obs = result
        self._robot, self._steps, self._observation = robot, steps, obs
        info = self._info(robot, d_rt, d_ro, out, out, out[K.TERMINAL])
        self._waypoint = waypoint  # after _info: the info reports the step's target
        col = lambda t: t.unsqueeze(-1)  # noqa: E731
        return TensorDict(
            {
                "observation": obs,
                "reward": col(out["reward"]),
                K.DONE: col(out[K.DONE]),
                K.TERMINATED: col(out[K.TERMINATED]),
                K.TRUNCATED: col(out["timeout"]),
                **info,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def set_active_rows(self, alive: torch.Tensor | None) -> None:
        """Step only the rows of ``alive`` (plus the batch's last ``n mod 32`` rows).

        For evaluation rollouts on the eager CPU env: once most episodes are over, later steps
        compute the transition only for the live rows and leave the others **frozen** (state,
        observation and step count unchanged; they report ``done`` with a timeout, i.e.
        ``truncated``, and zero reward). The live rows' results are bit-identical to stepping
        the whole batch (tests/test_env.py): the random draws stay full-batch, and the rows
        are packed so that each one runs the same kernel path (see :data:`ACTIVE_BLOCK`).
        ``None`` (or any call on a compiled step or a non-CPU device, where it is a no-op)
        steps every row. A reset clears it.
        """
        if alive is None or self.device.type != "cpu" or self._transition is not transition:
            self._active = None
            return
        n = self.batch_size[0]
        if tuple(alive.shape) != (n,):
            raise ValueError(f"set_active_rows needs a [{n}] bool mask, got {tuple(alive.shape)}")
        head = n - n % ACTIVE_BLOCK  # rows that sit in whole SIMD chunks of the full batch
        live = alive[:head].nonzero().squeeze(1)
        m = live.numel()
        if m == head:
            self._active = None
            return
        pad = (-m) % ACTIVE_BLOCK  # fill the last chunk with copies of a live row
        rows = torch.arange(head, n, device=self.device)
        fill = live[:1].expand(pad if m else 0)
        idx = torch.cat((live, fill, rows))
        # where each stepped row's result goes back (the copies are not written back)
        real = torch.cat((torch.arange(m), torch.arange(m + fill.numel(), idx.numel())))
        self._active = (idx, real, idx[real])  # CPU only, so no device moves

    def _active_transition(self, args: tuple, active: tuple) -> tuple:
        """``transition`` on the active rows only, scattered back into full-batch results."""
        n = self.batch_size[0]
        idx, real, dest = active

        def take(a: object) -> object:
            if a is None:
                return None
            if isinstance(a, RobotState):
                return RobotState(*(f.index_select(0, idx) for f in a))
            return a.index_select(0, idx)

        robot, out, d_rt, d_ro, waypoint, steps, obs = transition(
            *(take(a) for a in args), self._constants
        )

        def put(sub: torch.Tensor, base: torch.Tensor | None = None, fill: bool = False):
            if base is None:
                base = torch.full((n, *sub.shape[1:]), fill, dtype=sub.dtype, device=sub.device)
            return base.index_copy(0, dest, sub.index_select(0, real))

        frozen = {K.DONE, "timeout"}  # frozen rows: done, as a truncation
        out = {k: put(v, fill=k in frozen) for k, v in out.items()}
        return (
            RobotState(*(put(new, old) for new, old in zip(robot, self._robot, strict=True))),
            out,
            put(d_rt),
            put(d_ro),
            put(waypoint, self._waypoint),
            put(steps, self._steps),
            put(obs, self._observation),
        )

    def _begin_episodes(self, mask: torch.Tensor, count: int) -> torch.Tensor | None:
        """Start new episodes in the ``count`` rows of ``mask`` [n] (count > 0): layouts,
        random resistance, robots at rest at the start pose, observations.

        The random stream is drawn in one fixed order (layouts for ``count`` rows, then a
        full-batch resistance draw, then full-batch sensor noise), whichever rows reset.
        Returns the reset rows' indices for a partial reset, ``None`` when every row resets.
        """
        if self._fixed_layout is not None:
            new = self._fixed_layout[mask]
        else:
            new = sample_layouts(
                self.config.scenario,
                count,
                self._generator,
                self.config.scenarios,
                self.config.robot,
                self.config.max_steps,
                self.device,
            )
        self._layout[mask] = new
        f_rand = torch.rand(self.batch_size[0], generator=self._generator, device=self.device)
        f_rand = f_rand * self.config.soil.random_resistance_max
        self._f_rand = torch.where(mask, f_rand, self._f_rand)
        start = self._layout.start
        m4 = mask.unsqueeze(-1)
        r = self._robot
        self._robot = RobotState(
            torch.where(mask, start[:, 0], r.x),
            torch.where(mask, start[:, 1], r.y),
            torch.where(mask, start[:, 2], r.heading),
            torch.where(mask, 0.0, r.speed),
            torch.where(mask, 0.0, r.yaw_rate),
            torch.where(m4, 0.0, r.wheel_speed),
            torch.where(m4, 0.0, r.slip),
        )
        self._steps = torch.where(mask, 0, self._steps)
        self._waypoint = torch.where(mask, 0, self._waypoint)
        if count == self.batch_size[0]:
            self._observation = torch.where(m4, self._observe_at_rest(), self._observation)
            return None
        # a partial reset: observe only the new episodes (same noise stream)
        rows = mask.nonzero().squeeze(1)
        obs = self._observe_at_rest(rows)
        self._observation = self._observation.index_copy(0, rows, obs)
        return rows

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._active = None
        n = self.batch_size[0]
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        mask = (
            torch.ones(n, dtype=torch.bool, device=self.device)
            if mask is None
            else (mask.reshape(n).to(torch.bool))
        )
        count = int(mask.sum())
        if count:
            self._begin_episodes(mask, count)
        robot = self._robot
        d_rt, _, d_ro = self._true_geometry(robot)
        zeros = torch.zeros(n, device=self.device)
        false = torch.zeros(n, dtype=torch.bool, device=self.device)
        terms = {k: zeros.clone() for k in REWARD_TERMS}
        events = {k: false.clone() for k in EVENTS}
        info = self._info(robot, d_rt, d_ro, terms, events, false)
        flag = false.unsqueeze(-1)
        return TensorDict(
            {
                "observation": self._observation.clone(),
                K.DONE: flag,
                K.TERMINATED: flag.clone(),
                K.TRUNCATED: flag.clone(),
                **info,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ auto-reset by row
    def _step_and_maybe_reset(
        self, tensordict: TensorDictBase
    ) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's ``step_and_maybe_reset`` with the partial auto-reset done by row.

        TorchRL's own path builds a full-batch reset TensorDict (true geometry and info of
        every row) and merges it with ``where`` over every key. Here only the finished rows
        are reset and written (:meth:`_autoreset`): the same random draws in the same order
        and the same values as TorchRL's path, bit for bit (``tests/test_env_autoreset.py``),
        faster at large batches (``bench/env_throughput.py --torchrl-reset`` times both).
        ``fast_autoreset=False`` (or any post-step-MDP hook) keeps TorchRL's path.
        """
        if not self.fast_autoreset or self._post_step_mdp_hooks is not None:
            return super()._step_and_maybe_reset(tensordict)
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        tensordict = self.step(tensordict)
        root = self._step_mdp(tensordict)
        done = root.get(K.DONE).reshape(self.batch_size[0])
        if done.any():  # one host read per step, as TorchRL's maybe_reset
            root = self._autoreset(root, done)
        return tensordict, root

    def _autoreset(self, root: TensorDictBase, mask: torch.Tensor) -> TensorDictBase:
        """``root`` with the rows of ``mask`` replaced by new episodes, out of place.

        Equal to TorchRL's ``reset(root, select_reset_only=True)`` merge: a reset row gets
        the reset's value of every key it writes, and the other rows keep theirs. Keys the
        reset does not write (the action, a collector's own) are zeroed in the reset rows of a
        partial reset (TorchRL's ``where(..., pad=0)``) and kept when every row resets
        (TorchRL's plain ``update``).
        """
        self._active = None
        count = int(mask.sum())
        rows = self._begin_episodes(mask, count)
        keep_unwritten = rows is None
        if rows is None:
            rows = self._rows
        robot = RobotState(*(f.index_select(0, rows) for f in self._robot))
        lay = self._layout
        target = lay.waypoints[:, 0].index_select(0, rows)
        d_rt, _, d_ro = true_geometry(
            robot,
            target,
            lay.obstacles.index_select(0, rows),
            lay.obstacle_mask.index_select(0, rows),
            self._constants.detection_radius,
        )
        col = lambda t: t.unsqueeze(-1)  # noqa: E731
        new = {
            ("observation",): self._observation.index_select(0, rows),
            ("pose",): torch.stack((robot.x, robot.y, robot.heading), dim=-1),
            ("target",): target,
            ("target_distance",): col(d_rt),
            ("obstacle_distance",): col(d_ro),
            ("scenario",): col(lay.kind.index_select(0, rows)),
        }  # every other key the reset writes is zero there (at rest, step 0, no event)
        written = self._reset_keys_written()

        def merge(td: TensorDictBase, prefix: tuple) -> TensorDictBase:
            out = td.empty()
            for key, value in td.items():
                path = (*prefix, key)
                if isinstance(value, TensorDictBase):
                    value = merge(value, path)
                elif path in new:
                    value = value.index_copy(0, rows, new[path].to(value.dtype))
                elif path in written or not keep_unwritten:
                    value = value.index_fill(0, rows, 0)
                out._set_str(key, value, validated=True, inplace=False)
            return out

        return merge(root, ())

    def _reset_keys_written(self) -> frozenset:
        """The leaf keys (as tuples) of what :meth:`_reset` returns: observations and done flags."""
        if self._written_keys is None:
            keys = (*self.observation_spec.keys(True, True), *self.done_spec.keys(True, True))
            self._written_keys = frozenset(k if isinstance(k, tuple) else (k,) for k in keys)
        return self._written_keys


def make_env(
    scenario: str = "dte",
    num_envs: int = 64,
    seed: int = 0,
    device: str = "cpu",
    **config_overrides,
) -> MiningEnv:
    """Convenience factory: ``make_env("ope", num_envs=256, noise={"mu": 0.0})``."""
    cfg = EnvConfig.from_dict({"scenario": scenario, "num_envs": num_envs, **config_overrides})
    return MiningEnv(cfg, seed=seed, device=device)


KIND_NAMES = {v: k for k, v in KIND_IDS.items()}
