"""Typed configuration objects for every constant of the simulator (defaults = SPEC.md).

Every value the paper gives (Table 3, Eqs. 5-15) and every reconstructed [R] value lives here as a
dataclass field, so Hydra configs, notebooks and tests all talk about the same names. Each class
validates itself on construction and raises ``ValueError`` naming the offending field and value.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

SCENARIOS = ("free", "roe", "ope", "dte")


#: Smallest normal float32 (the env's dtype) and the largest reward weight it sums safely.
_FLOAT32_TINY = 1.1754943508222875e-38
_MAX_WEIGHT = 1e30


def _check_positive(obj: Any, *names: str, allow_zero: bool = False) -> None:
    """Raise ``ValueError`` if any named field is not a finite positive (or non-negative) number."""
    for name in names:
        value = getattr(obj, name)
        bad = isinstance(value, bool) or not isinstance(value, (int, float))
        bad = bad or not math.isfinite(value)
        bad = bad or (value < 0 if allow_zero else value <= 0)
        if bad:
            kind = "non-negative" if allow_zero else "positive"
            raise ValueError(
                f"{type(obj).__name__}.{name} must be a finite {kind} number, got {value!r}"
            )


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_bool(obj: Any, *names: str) -> None:
    """Raise ``ValueError`` if any named field is not a bool."""
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, bool):
            raise ValueError(f"{type(obj).__name__}.{name} must be true or false, got {value!r}")


def _check_range(obj: Any, name: str, low: float | None = None, high: float | None = None) -> None:
    """Raise ``ValueError`` unless the field is a (lo, hi) pair with lo <= hi within bounds."""
    value = getattr(obj, name)
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"{type(obj).__name__}.{name} must be a (low, high) pair, got {value!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"{type(obj).__name__}.{name} must satisfy low <= high, got {value!r}")
    if (low is not None and lo < low) or (high is not None and hi > high):
        raise ValueError(
            f"{type(obj).__name__}.{name} must lie within [{low}, {high}], got {value!r}"
        )
    setattr(obj, name, (lo, hi))


def _from_mapping(cls: type, data: Any, where: str) -> Any:
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys by name."""
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    if not hasattr(data, "keys"):
        raise ValueError(f"{where} must be a mapping of {cls.__name__} fields, got {data!r}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data.keys()) - known)
    if unknown:
        raise ValueError(f"unknown {where} option(s) {unknown}; known: {sorted(known)}")
    return cls(**{k: data[k] for k in data.keys()})


@dataclass
class RobotParams:
    """Pioneer II geometry and mass (SPEC §1, Table 3). SI units."""

    mass: float = 7000.0  # kg, underwater mass, normal load m*g
    yaw_inertia: float = 34096.0  # kg m^2
    track_gauge: float = 1.88  # m, B: centre distance between left and right tracks
    length: float = 6.0  # m, L
    width: float = 3.0  # m, W
    height: float = 2.5  # m, H
    track_length: float = 1.65  # m, l: ground length of one track
    track_gap: float = 0.37  # m, d: gap between the two tracks of one side
    track_width: float = 0.55  # m, b
    wheel_radius: float = 0.31  # m, r
    wheel_speed_max: float = 2.8274  # rad/s, omega_max
    effective_radius: float = 3.355  # m, R_eff = half body diagonal
    safety_distance: float = 3.0  # m, D_safe
    gravity: float = 9.81  # m/s^2
    control_dt: float = 0.5  # s, T_c: one control step
    substeps: int = 10  # physics substeps per control step (dt = 0.05 s)
    xi_low: float = 0.8  # track response gain xi ~ U(xi_low, xi_high) (Eq. 1)
    xi_high: float = 1.0

    def __post_init__(self) -> None:
        _check_positive(
            self,
            "mass",
            "yaw_inertia",
            "track_gauge",
            "length",
            "width",
            "height",
            "track_length",
            "track_width",
            "wheel_radius",
            "wheel_speed_max",
            "effective_radius",
            "gravity",
            "control_dt",
        )
        _check_positive(self, "track_gap", "safety_distance", allow_zero=True)
        if not _is_int(self.substeps) or self.substeps < 1:
            raise ValueError(f"RobotParams.substeps must be an integer >= 1, got {self.substeps!r}")
        _check_positive(self, "xi_low", "xi_high")  # numbers first: a string cannot be compared
        if not 0.0 < self.xi_low <= self.xi_high <= 1.0:
            raise ValueError(
                f"RobotParams.xi_low/xi_high must satisfy 0 < xi_low <= xi_high <= 1, "
                f"got ({self.xi_low!r}, {self.xi_high!r})"
            )

    @property
    def dt(self) -> float:
        """Physics substep (s)."""
        return self.control_dt / self.substeps


@dataclass
class SoilParams:
    """Track-soil contact and resistances [R] (SPEC §1.3). SI units, angles in degrees."""

    cohesion: float = 4000.0  # Pa, c
    friction_angle_deg: float = 4.0  # deg, phi
    shear_modulus: float = 0.025  # m, K (Janosi-Hanamoto)
    rolling_resistance: float = 0.15  # f_r, x weight
    water_density: float = 1025.0  # kg/m^3
    drag_coefficient: float = 0.8  # C_d
    frontal_area: float = 7.5  # m^2, A_f = W*H
    lateral_resistance: float = 0.12  # mu_l, skid-steer coefficient
    speed_eps: float = 0.05  # m/s, v_eps: regularises slip and sign(v)
    yaw_rate_eps: float = 0.05  # rad/s, omega_eps: regularises sign(omega_z)
    random_resistance: bool = True  # Chen's random resistance on/off
    random_resistance_max: float = 0.02  # f_rand ~ U(0, max) per episode (x weight)
    random_resistance_noise: float = 0.005  # std of white noise per control step (x weight)

    def __post_init__(self) -> None:
        _check_positive(
            self,
            "cohesion",
            "shear_modulus",
            "water_density",
            "speed_eps",
            "yaw_rate_eps",
            allow_zero=False,
        )
        _check_positive(
            self,
            "friction_angle_deg",
            "rolling_resistance",
            "drag_coefficient",
            "frontal_area",
            "lateral_resistance",
            "random_resistance_max",
            "random_resistance_noise",
            allow_zero=True,
        )
        _check_bool(self, "random_resistance")
        if self.friction_angle_deg >= 90:
            raise ValueError(
                f"SoilParams.friction_angle_deg must be < 90, got {self.friction_angle_deg!r}"
            )


@dataclass
class NoiseConfig:
    """Sensor noise of Eq. 5: each coordinate gets ``mu * clip(N(0, 1), -1, 1)`` per step."""

    mu: float = 0.5  # m
    enabled: bool = True
    # [R] false (SPEC §2.1): the nearest obstacle is picked and detected from the noisy
    # coordinates; true: picked and detected by true distance, then observed from the noisy
    # coordinates of that one (the plain-torch reference of SPEC §5; evidence switch)
    nearest_by_true_distance: bool = False

    def __post_init__(self) -> None:
        _check_positive(self, "mu", allow_zero=True)
        _check_bool(self, "enabled")
        _check_bool(self, "nearest_by_true_distance")


@dataclass
class RewardConfig:
    """Reward weights and constants of Eqs. 11-15 (SPEC §3)."""

    k1: float = 5.0  # heading reward sharpness (Eq. 11)
    k2: float = 2.0  # speed reward slope (Eq. 13)
    v_min: float = 0.5  # m/s, speed below which r_V = -1
    slip_limit: float = 0.5  # slip above which r_Slip = -1 (Eq. 14)
    eps1: float = 2.0  # weight of r_TF
    eps2: float = 1.0  # weight of r_V
    eps3: float = 3.0  # weight of r_OA
    eps4: float = 1.0  # weight of r_Slip
    timeout_reward: float = -5.0
    goal_reward: float = 60.0
    collision_reward: float = -120.0
    goal_radius: float = 3.0  # m, L/2

    def __post_init__(self) -> None:
        _check_positive(
            self, "k1", "k2", "v_min", "slip_limit", "eps1", "eps2", "eps3", "eps4", allow_zero=True
        )
        _check_positive(self, "goal_radius")
        # the env computes Eq. 15 in float32: a normaliser below float32's smallest normal
        # number rounds to 0 there (0 / 0 = NaN), a weight above 1e30 overflows the sum
        if self.eps1 + self.eps2 < _FLOAT32_TINY:
            raise ValueError(
                f"RewardConfig.eps1 + eps2 must be > 0 (it normalises Eq. 15; at least "
                f"{_FLOAT32_TINY:.3g} in float32), got {self.eps1!r} + {self.eps2!r}"
            )
        for name in ("eps1", "eps2", "eps3", "eps4"):
            if getattr(self, name) > _MAX_WEIGHT:
                raise ValueError(
                    f"RewardConfig.{name} must be at most {_MAX_WEIGHT:g} (float32 reward), "
                    f"got {getattr(self, name)!r}"
                )
        for name in ("timeout_reward", "goal_reward", "collision_reward"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"RewardConfig.{name} must be a finite number, got {value!r}")


@dataclass
class ScenarioConfig:
    """Training scenario generator (SPEC §4). Angles in degrees, distances in m."""

    target_distance: float = 100.0  # m, target 100 m from the origin
    start_radius: float = 5.0  # m, start uniform in a disc around the origin [R]
    start_heading_deg: tuple[float, float] = (0.0, 180.0)
    target_angle_deg: tuple[float, float] = (0.0, 180.0)
    num_obstacles: int = 3  # [R]
    obstacle_radius: tuple[float, float] = (2.0, 15.0)  # m
    obstacle_angle_deg: tuple[float, float] = (0.0, 180.0)
    obstacle_margin: float = 15.0  # m, rho_O ~ U(R_O + margin, D_T - R_O - margin) [R]
    endpoint_clearance: float = 5.0  # m, extra surface clearance beyond R_eff + D_safe [R]
    ope_probability: float = 0.5  # DTE: chance an episode is OPE [R]
    max_resample: int = 64  # rejection-sampling rounds before giving up (raises)
    # [R] false: OPE's first obstacle (Eq. 16) is placed in the start's frame, so it always
    # intersects the start-target segment; true: from the origin, as Eq. 16 reads literally (it
    # then misses the segment in some layouts; the plain-torch reference of SPEC §5)
    ope_from_origin: bool = False

    def __post_init__(self) -> None:
        _check_positive(self, "target_distance")
        _check_bool(self, "ope_from_origin")
        _check_positive(
            self, "start_radius", "obstacle_margin", "endpoint_clearance", allow_zero=True
        )
        _check_range(self, "start_heading_deg")
        _check_range(self, "target_angle_deg")
        _check_range(self, "obstacle_angle_deg")
        _check_range(self, "obstacle_radius", low=0.0)
        if self.obstacle_radius[0] <= 0:
            raise ValueError(
                f"ScenarioConfig.obstacle_radius must be positive, got {self.obstacle_radius!r}"
            )
        if not _is_int(self.num_obstacles) or self.num_obstacles < 0:
            raise ValueError(
                f"ScenarioConfig.num_obstacles must be an integer >= 0, got {self.num_obstacles!r}"
            )
        _check_positive(self, "ope_probability", allow_zero=True)
        if not 0.0 <= self.ope_probability <= 1.0:
            raise ValueError(
                f"ScenarioConfig.ope_probability must be in [0, 1], got {self.ope_probability!r}"
            )
        r_max = self.obstacle_radius[1]
        if r_max + self.obstacle_margin > self.target_distance - r_max - self.obstacle_margin:
            raise ValueError(
                f"ScenarioConfig: obstacle_radius {self.obstacle_radius!r} with obstacle_margin "
                f"{self.obstacle_margin!r} leaves no room on a {self.target_distance!r} m path"
            )
        if not _is_int(self.max_resample) or self.max_resample < 1:
            raise ValueError(
                f"ScenarioConfig.max_resample must be an integer >= 1, got {self.max_resample!r}"
            )


@dataclass
class EnvConfig:
    """Everything :class:`deepsea_rl.env.MiningEnv` needs."""

    scenario: str = "dte"  # one of SCENARIOS
    num_envs: int = 64
    max_steps: int = 600  # control steps before timeout (Eq. 15 case 1)
    timeout_is_terminal: bool = True  # paper default (Eq. 18); False = truncation, bootstrapped
    detection_radius: float = 30.0  # m, only obstacles closer than this are observed
    # [R] a path's target also moves on once the robot has passed it (LOS switching), not only
    # within L/2 of it (SPEC §6). False = SPEC literal: a missed waypoint must be circled back to.
    waypoint_pass_switch: bool = True
    # [R] observe a path's target distance D_RT as the distance to the goal along the path (to
    # the next waypoint plus the path beyond it), not to the next waypoint (SPEC §2.2 literal:
    # False). Single-target layouts (training, obstacles, multidir) are unaffected.
    path_goal_distance: bool = False
    # [R] beyond SPEC: how many nearest obstacles the observation holds. 1 = SPEC §2.3 (12
    # values); k > 1 appends (D_RO, φ_RO) of the 2nd ... k-th nearest (12 + 2 (k - 1) values).
    observed_obstacles: int = 1
    robot: RobotParams = field(default_factory=RobotParams)
    soil: SoilParams = field(default_factory=SoilParams)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    scenarios: ScenarioConfig = field(default_factory=ScenarioConfig)

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; choose one of {list(SCENARIOS)}")
        if (
            isinstance(self.num_envs, bool)
            or not isinstance(self.num_envs, int)
            or self.num_envs < 1
        ):
            raise ValueError(f"EnvConfig.num_envs must be an integer >= 1, got {self.num_envs!r}")
        if (
            isinstance(self.max_steps, bool)
            or not isinstance(self.max_steps, int)
            or self.max_steps < 1
        ):
            raise ValueError(f"EnvConfig.max_steps must be an integer >= 1, got {self.max_steps!r}")
        _check_positive(self, "detection_radius")
        if (
            isinstance(self.observed_obstacles, bool)
            or not isinstance(self.observed_obstacles, int)
            or self.observed_obstacles < 1
        ):
            raise ValueError(
                "EnvConfig.observed_obstacles must be an integer >= 1, "
                f"got {self.observed_obstacles!r}"
            )
        _check_bool(self, "timeout_is_terminal")
        _check_bool(self, "waypoint_pass_switch")
        _check_bool(self, "path_goal_distance")
        self.robot = _from_mapping(RobotParams, self.robot, "robot")
        self.soil = _from_mapping(SoilParams, self.soil, "soil")
        self.noise = _from_mapping(NoiseConfig, self.noise, "noise")
        self.reward = _from_mapping(RewardConfig, self.reward, "reward")
        self.scenarios = _from_mapping(ScenarioConfig, self.scenarios, "scenarios")
        if self.observed_obstacles > 1 and self.noise.nearest_by_true_distance:
            raise ValueError(
                f"EnvConfig.observed_obstacles={self.observed_obstacles} does not combine with "
                "noise.nearest_by_true_distance=true (a diagnosis switch for one obstacle)"
            )

    @classmethod
    def from_dict(cls, data: Any) -> EnvConfig:
        """Build from a (possibly nested, e.g. Hydra/OmegaConf) mapping, rejecting unknown keys."""
        if hasattr(data, "_metadata"):  # OmegaConf container
            from omegaconf import OmegaConf

            data = OmegaConf.to_container(data, resolve=True)
        return _from_mapping(cls, data, "env")

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (for checkpoints and logs)."""
        return asdict(self)
