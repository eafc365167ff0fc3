"""A plain per-episode NumPy/Python reference of the ``MiningEnv`` control step (SPEC §1-§3).

This is the baseline of ``bench/env_throughput.py``: the environment written the way a typical
research script is. One object holds one episode as Python floats and small NumPy arrays; the
10 physics substeps of a control step and the 4 tracks are plain Python loops; layouts are
sampled with a NumPy ``Generator``. It is a fair, reasonably written reference (``math`` on
scalars, no deliberate slowness), not an optimised one.

It implements the same model as :mod:`deepsea_rl.dynamics` (Eq. 1 track response with
``xi ~ U(0.8, 1)`` per track per substep, slip, Janosi-Hanamoto traction with the same small-x
series, resistances, the linearly implicit Euler 2x2 solve and the midpoint-heading pose update)
and the same observation (Eqs. 5-9) and reward (Eqs. 11-15, case order) as
:mod:`deepsea_rl.env`. ``tests/test_numpy_reference.py`` checks the physics against the torch
core, which is what makes the benchmark ratio honest.

Constants are read once from :class:`deepsea_rl.config.EnvConfig` (defaults = SPEC) into plain
floats, so both implementations always use the same numbers.

>>> env = ReferenceMiningEnv(scenario="dte")
>>> obs = env.reset(seed=0)
>>> obs, reward, done, info = env.step(np.zeros(4))
>>> obs.shape
(12,)
"""

from __future__ import annotations

import math

import numpy as np

from deepsea_rl.config import EnvConfig

__all__ = ["ReferenceMiningEnv", "SERIES_X"]

SERIES_X = 0.1  # below this x = |i| l / K the Janosi bracket uses its Taylor series (as dynamics)
TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap into [-pi, pi]: ``a - 2 pi round(a / 2 pi)`` (Eq. 8)."""
    return a - TWO_PI * round(a / TWO_PI)


def _sign(x: float) -> float:
    """``sign`` with ``sign(0) = 0`` (like ``torch.sign``)."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class ReferenceMiningEnv:
    """One episode of the mining task, stepped one control step at a time.

    Args:
        scenario: 'free', 'roe', 'ope' or 'dte' (SPEC §4).
        config: an :class:`EnvConfig` for the constants (defaults = SPEC); ``num_envs`` is
            ignored (this class is one episode).
        seed: seeds the NumPy generator (layouts, xi, resistance, sensor noise); ``reset(seed)``
            reseeds.

    State (true, SI units): ``x``, ``y``, ``psi`` (heading), ``v`` (forward speed), ``omega``
    (yaw rate), ``wheel`` [4] and ``slip`` [4] (lists, order L1 L2 R1 R2).
    """

    def __init__(
        self, scenario: str = "dte", config: EnvConfig | None = None, seed: int | None = None
    ) -> None:
        cfg = config or EnvConfig(scenario=scenario)
        if scenario not in ("free", "roe", "ope", "dte"):
            raise ValueError(f"unknown scenario {scenario!r}")
        self.scenario = scenario
        r, s = cfg.robot, cfg.soil
        # --- physics constants (plain floats) ---
        self.mass = r.mass
        self.yaw_inertia = r.yaw_inertia
        self.half_gauge = r.track_gauge / 2.0
        self.wheel_radius = r.wheel_radius
        self.wheel_speed_max = r.wheel_speed_max
        self.weight = r.mass * r.gravity
        self.l_over_k = r.track_length / s.shear_modulus
        self.max_traction = r.track_width * r.track_length * s.cohesion + self.weight / 4.0 * (
            math.tan(math.radians(s.friction_angle_deg))
        )
        self.rolling = s.rolling_resistance * self.weight
        self.drag = 0.5 * s.water_density * s.drag_coefficient * s.frontal_area
        self.yaw_resistance = (
            s.lateral_resistance * self.weight * (2.0 * r.track_length + r.track_gap) / 4.0
        )
        self.speed_eps = s.speed_eps
        self.yaw_rate_eps = s.yaw_rate_eps
        self.dt = r.dt
        self.control_dt = r.control_dt
        self.substeps = r.substeps
        self.xi_low, self.xi_high = r.xi_low, r.xi_high
        self.random_resistance = s.random_resistance
        self.random_resistance_max = s.random_resistance_max
        self.random_resistance_noise = s.random_resistance_noise
        # --- task constants ---
        self.collision_radius = r.effective_radius
        self.safety_radius = r.effective_radius + r.safety_distance
        self.detection_radius = cfg.detection_radius
        self.max_steps = cfg.max_steps
        self.noise_mu = cfg.noise.mu if cfg.noise.enabled else 0.0
        self.rw = cfg.reward
        self.sc = cfg.scenarios
        self.clearance = r.effective_radius + r.safety_distance + self.sc.endpoint_clearance

        self.rng = np.random.default_rng(seed)
        self.x = self.y = self.psi = self.v = self.omega = 0.0
        self.wheel = [0.0] * 4
        self.slip = [0.0] * 4
        self.target = np.zeros(2)
        self.obstacles = np.zeros((0, 3))  # rows (x, y, radius)
        self.kind = "free"
        self.f_rand = 0.0
        self.steps = 0

    # ------------------------------------------------------------------ physics (SPEC §1)
    def slip_and_derivative(self, belt: float, ground: float) -> tuple[float, float]:
        """Slip ``clip((u - v) / max(|u|, |v|, v_eps), -1, 1)`` and its derivative in ``v``."""
        abs_u, abs_v = abs(belt), abs(ground)
        denom = max(abs_u, abs_v, self.speed_eps)
        raw = (belt - ground) / denom
        ddenom = _sign(ground) if (abs_v > abs_u and abs_v > self.speed_eps) else 0.0
        draw = -1.0 / denom - raw / denom * ddenom
        slip = min(1.0, max(-1.0, raw))
        dslip = draw if abs(raw) < 1.0 else 0.0
        return slip, dslip

    def traction_and_derivative(self, slip: float) -> tuple[float, float]:
        """Janosi-Hanamoto force ``sign(i) F_max (1 - (1 - e^-x) / x)`` and ``dF/di``."""
        x = abs(slip) * self.l_over_k
        if x < SERIES_X:
            g = x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0)))
            dg = 0.5 - x * (1.0 / 3.0 - x * (1.0 / 8.0 - x / 30.0))
        else:
            ex = math.exp(-x)
            g = 1.0 - (1.0 - ex) / x
            dg = (1.0 - ex * (1.0 + x)) / (x * x)
        return _sign(slip) * self.max_traction * g, self.max_traction * self.l_over_k * dg

    def derivatives(self, v: float, omega: float, resistance: float):
        """``(dv/dt, domega/dt, J11, J12, J21, J22)`` at the current wheel speeds."""
        hb = self.half_gauge
        v_left = v - omega * hb
        v_right = v + omega * hb
        f_left = f_right = s_left = s_right = 0.0
        for k in range(4):
            ground = v_left if k < 2 else v_right
            i, di = self.slip_and_derivative(self.wheel[k] * self.wheel_radius, ground)
            force, dforce = self.traction_and_derivative(i)
            if k < 2:
                f_left += force
                s_left += dforce * di
            else:
                f_right += force
                s_right += dforce * di
        th_v = math.tanh(v / self.speed_eps)
        th_w = math.tanh(omega / self.yaw_rate_eps)
        resist_v = (self.rolling + resistance) * th_v + self.drag * v * abs(v)
        dresist_v = (self.rolling + resistance) * (
            1.0 - th_v * th_v
        ) / self.speed_eps + 2.0 * self.drag * abs(v)
        resist_w = self.yaw_resistance * th_w
        dresist_w = self.yaw_resistance * (1.0 - th_w * th_w) / self.yaw_rate_eps
        dv = (f_left + f_right - resist_v) / self.mass
        dw = (hb * (f_right - f_left) - resist_w) / self.yaw_inertia
        j11 = (s_left + s_right - dresist_v) / self.mass
        j12 = hb * (s_right - s_left) / self.mass
        j21 = hb * (s_right - s_left) / self.yaw_inertia
        j22 = (hb * hb * (s_left + s_right) - dresist_w) / self.yaw_inertia
        return dv, dw, j11, j12, j21, j22

    def substep(self, wheel_cmd, xi, resistance: float) -> None:
        """One substep: Eq. 1 per track, linearly implicit Euler on (v, omega), pose update."""
        for k in range(4):
            self.wheel[k] += xi[k] * (wheel_cmd[k] - self.wheel[k])
        h = self.dt
        dv, dw, j11, j12, j21, j22 = self.derivatives(self.v, self.omega, resistance)
        a11, a12, a21, a22 = 1.0 - h * j11, -h * j12, -h * j21, 1.0 - h * j22
        b1, b2 = h * dv, h * dw
        det = a11 * a22 - a12 * a21
        self.v += (b1 * a22 - a12 * b2) / det
        self.omega += (a11 * b2 - a21 * b1) / det
        mid = self.psi + 0.5 * h * self.omega
        self.x += h * self.v * math.cos(mid)
        self.y += h * self.v * math.sin(mid)
        self.psi += h * self.omega
        # slip at the end of the substep, with the new velocities
        hb = self.half_gauge
        for k in range(4):
            ground = self.v - self.omega * hb if k < 2 else self.v + self.omega * hb
            self.slip[k] = self.slip_and_derivative(self.wheel[k] * self.wheel_radius, ground)[0]

    def advance(self, wheel_cmd, xi, resistance: float) -> None:
        """One control step of physics: ``substeps`` substeps with the command held.

        ``wheel_cmd`` [4] rad/s, ``xi`` [substeps, 4] gains, ``resistance`` R_rand (N).
        """
        wheel_cmd = [float(u) for u in wheel_cmd]
        xi = np.asarray(xi, dtype=float).tolist()  # python floats in the hot loop
        resistance = float(resistance)
        for j in range(self.substeps):
            self.substep(wheel_cmd, xi[j], resistance)

    def draw_step_noise(self) -> tuple[np.ndarray, float]:
        """xi [substeps, 4] ~ U(xi_low, xi_high) and this step's random resistance R_rand (N)."""
        xi = self.rng.uniform(self.xi_low, self.xi_high, size=(self.substeps, 4))
        if not self.random_resistance:
            return xi, 0.0
        frac = self.f_rand + self.random_resistance_noise * self.rng.standard_normal()
        return xi, max(frac, 0.0) * self.weight

    # ------------------------------------------------------------------ layouts (SPEC §4)
    def _clear(self, obstacle: np.ndarray, start_xy: np.ndarray) -> bool:
        for point in (start_xy, self.target):
            if math.hypot(obstacle[0] - point[0], obstacle[1] - point[1]) - obstacle[2] < (
                self.clearance
            ):
                return False
        return True

    def _random_obstacle(self) -> np.ndarray:
        sc, rng = self.sc, self.rng
        radius = rng.uniform(*sc.obstacle_radius)
        angle = rng.uniform(*np.radians(sc.obstacle_angle_deg))
        lo = radius + sc.obstacle_margin
        hi = sc.target_distance - radius - sc.obstacle_margin
        rho = rng.uniform(lo, hi)
        return np.array([rho * math.cos(angle), rho * math.sin(angle), radius])

    def _blocking_obstacle(self, start_xy: np.ndarray) -> np.ndarray:
        """OPE obstacle on the start-target line (Eq. 16, in the start's frame)."""
        sc, rng = self.sc, self.rng
        seg = self.target - start_xy
        dist = math.hypot(seg[0], seg[1])
        bearing = math.atan2(seg[1], seg[0])
        radius = rng.uniform(*sc.obstacle_radius)
        lo = radius + sc.obstacle_margin
        hi = max(dist - radius - sc.obstacle_margin, lo)
        rho = rng.uniform(lo, hi)
        angle = bearing + math.asin(min(radius / rho, 1.0)) * rng.uniform(-1.0, 1.0)
        return np.array(
            [start_xy[0] + rho * math.cos(angle), start_xy[1] + rho * math.sin(angle), radius]
        )

    def _sample_until_clear(self, draw, start_xy: np.ndarray) -> np.ndarray:
        for _ in range(self.sc.max_resample):
            obstacle = draw()
            if self._clear(obstacle, start_xy):
                return obstacle
        raise ValueError("could not place an obstacle clear of start and target")

    def sample_layout(self) -> None:
        """Start pose, target and obstacles of a fresh episode (ROE / OPE / DTE / free)."""
        sc, rng = self.sc, self.rng
        radius = sc.start_radius * math.sqrt(rng.random())
        phi = rng.uniform(0.0, TWO_PI)
        self.x, self.y = radius * math.cos(phi), radius * math.sin(phi)
        self.psi = rng.uniform(*np.radians(sc.start_heading_deg))
        theta = rng.uniform(*np.radians(sc.target_angle_deg))
        self.target = sc.target_distance * np.array([math.cos(theta), math.sin(theta)])
        if self.scenario == "free":
            self.kind = "free"
            self.obstacles = np.zeros((0, 3))
            return
        if self.scenario == "dte":
            self.kind = "ope" if rng.random() < sc.ope_probability else "roe"
        else:
            self.kind = self.scenario
        start_xy = np.array([self.x, self.y])
        rows = []
        for j in range(sc.num_obstacles):
            if j == 0 and self.kind == "ope":
                rows.append(
                    self._sample_until_clear(lambda: self._blocking_obstacle(start_xy), start_xy)
                )
            else:
                rows.append(self._sample_until_clear(self._random_obstacle, start_xy))
        self.obstacles = np.array(rows).reshape(-1, 3)

    # ------------------------------------------------------------------ observation, reward
    def nearest_obstacle(self, px: float, py: float, obstacles_xy) -> tuple[float, float]:
        """``(D_RO, phi_RO)`` of the nearest obstacle surface within the detection radius."""
        best, best_phi = math.inf, 0.0
        radii = self.obstacles[:, 2].tolist()
        for (ox, oy), radius in zip(np.asarray(obstacles_xy).tolist(), radii, strict=True):
            surface = math.hypot(ox - px, oy - py) - radius
            if surface < best:
                best = surface
                best_phi = wrap_angle(self.psi - math.atan2(oy - py, ox - px))
        if best < self.detection_radius:
            return best, best_phi
        return self.detection_radius, math.pi / 2

    def observe(self, acc_x: float, acc_w: float, noise: bool = True) -> np.ndarray:
        """The 12-value observation of Eq. 9, with the sensor noise of Eq. 5."""
        px, py = self.x, self.y
        tx, ty = self.target.tolist()
        obstacles_xy = self.obstacles[:, :2]
        if noise and self.noise_mu > 0:
            z = self.noise_mu * np.clip(
                self.rng.standard_normal(4 + 2 * len(self.obstacles)), -1.0, 1.0
            )
            obstacles_xy = obstacles_xy + z[4:].reshape(-1, 2)
            z = z[:4].tolist()
            px, py, tx, ty = px + z[0], py + z[1], tx + z[2], ty + z[3]
        d_rt = math.hypot(tx - px, ty - py)
        phi_rt = wrap_angle(self.psi - math.atan2(ty - py, tx - px))
        d_ro, phi_ro = self.nearest_obstacle(px, py, obstacles_xy)
        v_left = self.v - self.omega * self.half_gauge
        v_right = self.v + self.omega * self.half_gauge
        obs = np.array(
            [
                d_rt / 50.0 - 1.0,
                d_ro / 15.0 - 1.0,
                phi_rt / math.pi,
                phi_ro / math.pi,
                v_left / 0.5 - 1.0,
                v_right / 0.5 - 1.0,
                (acc_x + 0.4) / 4.8,
                acc_w / 2.2,
                *self.slip,
            ]
        )
        return np.clip(obs, -1.0, 1.0)

    def true_geometry(self) -> tuple[float, float, float]:
        """True ``(D_RT, phi_RT, D_RO)``."""
        tx, ty = self.target.tolist()
        dx, dy = tx - self.x, ty - self.y
        d_rt = math.hypot(dx, dy)
        phi_rt = wrap_angle(self.psi - math.atan2(dy, dx))
        d_ro, _ = self.nearest_obstacle(self.x, self.y, self.obstacles[:, :2])
        return d_rt, phi_rt, d_ro

    def reward(self, phi_rt: float, d_rt: float, d_ro: float, timeout: bool) -> tuple:
        """Eq. 15, first matching case wins: ``(reward, event, terms)``."""
        rw = self.rw
        r_tf = math.exp(-rw.k1 * phi_rt * phi_rt) if abs(phi_rt) <= math.pi / 2 else -1.0
        r_v = rw.k2 * (self.v - rw.v_min) if self.v >= rw.v_min else -1.0
        r_oa = -1.0 if d_ro < self.safety_radius else 0.0
        r_slip = -1.0 if max(self.slip) > rw.slip_limit else 0.0
        terms = {"r_tf": r_tf, "r_v": r_v, "r_oa": r_oa, "r_slip": r_slip}
        if timeout:
            return rw.timeout_reward, "timeout", terms
        if d_rt <= rw.goal_radius:
            return rw.goal_reward, "goal", terms
        if d_ro <= self.collision_radius:
            return rw.collision_reward, "collision", terms
        shaped = (rw.eps1 * r_tf + rw.eps2 * r_v + rw.eps3 * r_oa + rw.eps4 * r_slip) / (
            rw.eps1 + rw.eps2
        )
        return shaped, None, terms

    # ------------------------------------------------------------------ episode API
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new episode (fresh layout, robot at rest); returns the first observation."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.sample_layout()
        self.v = self.omega = 0.0
        self.wheel = [0.0] * 4
        self.slip = [0.0] * 4
        self.f_rand = self.rng.uniform(0.0, self.random_resistance_max)
        self.steps = 0
        return self.observe(0.0, 0.0)

    def step(self, action) -> tuple[np.ndarray, float, bool, dict]:
        """One control step (0.5 s = 10 substeps) with ``action`` [4] in [-1, 1]."""
        cmd = [self.wheel_speed_max * (min(1.0, max(-1.0, float(a))) + 1.0) * 0.5 for a in action]
        xi, resistance = self.draw_step_noise()
        v0, w0 = self.v, self.omega
        self.advance(cmd, xi, resistance)
        acc_x = (self.v - v0) / self.control_dt
        acc_w = (self.omega - w0) / self.control_dt
        self.steps += 1
        d_rt, phi_rt, d_ro = self.true_geometry()
        timeout = self.steps >= self.max_steps
        reward, event, terms = self.reward(phi_rt, d_rt, d_ro, timeout)
        terminated = event in ("goal", "collision")
        obs = self.observe(acc_x, acc_w)
        info = {
            "pose": (self.x, self.y, self.psi),
            "speed": self.v,
            "yaw_rate": self.omega,
            "slip": tuple(self.slip),
            "target_distance": d_rt,
            "obstacle_distance": d_ro,
            "event": event,
            "terminated": terminated,
            "truncated": timeout,
            "reward_terms": terms,
        }
        return obs, reward, terminated or timeout, info
