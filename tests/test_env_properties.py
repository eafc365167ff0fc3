"""Property sweeps of MiningEnv over the config ranges a user may set (issue 11 item 4).

Hypothesis draws an :class:`EnvConfig` (scenario, soil, robot, noise, reward weights, scenario
sizes, ``max_steps`` <= 50) and per-env action sequences in [-1, 1]^4 (a few segments, each held
for a stretch of the episode, ending held for the rest of it), then steps every env through at
least one whole episode with TorchRL's ``step_and_maybe_reset``. On every step:

* no NaN / inf in any floating output key (observation, reward, pose, speeds, slips, distances,
  reward terms);
* observations in [-1, 1], slips in [-1, 1], ``step_count <= max_steps``;
* ``done`` exactly when an event (goal / collision / timeout) fires, at most one event a step,
  ``terminated`` = goal or collision, ``truncated`` = timeout, ``terminal`` per
  ``timeout_is_terminal``, the timeout exactly at ``step_count == max_steps``;
* envs that were reset hold a valid start: step 0, at rest, zero slip, not done, finite
  observation in [-1, 1], outside every obstacle and not already at the goal.

``num_envs`` 1...4096: the config sweep uses 1...16 envs; a separate sweep runs 256 and 4096 envs
for short episodes (4...8 steps). TorchRL's ``check_env_specs`` and gymnasium's ``check_env`` run
on drawn configs (tests/test_env.py and tests/test_gym_env.py cover the default configs).

Example counts (``max_examples``): config sweep 25, big batches 2 x 2 (256 and 4096 envs),
``check_env_specs`` 10, gymnasium ``check_env`` 6.
"""

from __future__ import annotations

import warnings

import pytest
import torch
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from deepsea_rl.config import (
    SCENARIOS,
    EnvConfig,
    NoiseConfig,
    RewardConfig,
    RobotParams,
    ScenarioConfig,
    SoilParams,
)
from deepsea_rl.env import EVENTS, MiningEnv
from deepsea_rl.gym_env import DeepSeaMiningEnv

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

SWEEP = settings(
    deadline=None,
    database=None,  # no .hypothesis/ files from the suite
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _f(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def robots(draw) -> RobotParams:
    xi_low = draw(_f(0.3, 1.0))
    return RobotParams(
        mass=draw(_f(1000.0, 20000.0)),
        yaw_inertia=draw(_f(5000.0, 100000.0)),
        track_gauge=draw(_f(1.0, 3.0)),
        wheel_radius=draw(_f(0.15, 0.6)),
        wheel_speed_max=draw(_f(0.5, 6.0)),
        safety_distance=draw(_f(0.0, 6.0)),
        control_dt=draw(st.sampled_from([0.1, 0.25, 0.5, 1.0])),
        substeps=draw(st.integers(1, 20)),
        xi_low=xi_low,
        xi_high=draw(_f(xi_low, 1.0)),
    )


@st.composite
def soils(draw) -> SoilParams:
    return SoilParams(
        cohesion=draw(_f(200.0, 20000.0)),
        friction_angle_deg=draw(_f(0.0, 35.0)),
        shear_modulus=draw(_f(0.005, 0.2)),
        rolling_resistance=draw(_f(0.0, 0.4)),
        drag_coefficient=draw(_f(0.0, 2.0)),
        lateral_resistance=draw(_f(0.0, 0.6)),
        random_resistance=draw(st.booleans()),
        random_resistance_max=draw(_f(0.0, 0.1)),
        random_resistance_noise=draw(_f(0.0, 0.02)),
    )


@st.composite
def rewards(draw) -> RewardConfig:
    eps1 = draw(st.one_of(st.just(0.0), _f(1e-3, 5.0)))  # RewardConfig refuses a sum < 1.2e-38
    return RewardConfig(
        k1=draw(_f(0.0, 10.0)),
        k2=draw(_f(0.0, 5.0)),
        v_min=draw(_f(0.0, 1.5)),
        slip_limit=draw(_f(0.0, 1.0)),
        eps1=eps1,
        eps2=draw(_f(0.0 if eps1 > 0 else 0.1, 5.0)),
        eps3=draw(_f(0.0, 5.0)),
        eps4=draw(_f(0.0, 5.0)),
        timeout_reward=draw(_f(-50.0, 0.0)),
        goal_reward=draw(_f(0.0, 200.0)),
        collision_reward=draw(_f(-300.0, 0.0)),
        goal_radius=draw(_f(0.5, 10.0)),
    )


@st.composite
def scenario_sizes(draw) -> ScenarioConfig:
    target = draw(_f(60.0, 200.0))
    r_lo = draw(_f(1.0, 6.0))
    r_hi = draw(_f(r_lo, 10.0))
    margin = draw(_f(0.0, (target - 2 * r_hi) / 2 - 1.0))
    return ScenarioConfig(
        target_distance=target,
        start_radius=draw(_f(0.0, 10.0)),
        start_heading_deg=(0.0, draw(_f(0.0, 360.0))),
        target_angle_deg=(0.0, draw(_f(0.0, 360.0))),
        num_obstacles=draw(st.integers(0, 5)),
        obstacle_radius=(r_lo, r_hi),
        obstacle_margin=margin,
        endpoint_clearance=draw(_f(0.0, 5.0)),
        ope_probability=draw(_f(0.0, 1.0)),
    )


@st.composite
def env_configs(
    draw, num_envs: st.SearchStrategy[int], max_steps: int = 50, min_steps: int = 1
) -> EnvConfig:
    return EnvConfig(
        scenario=draw(st.sampled_from(SCENARIOS)),
        num_envs=draw(num_envs),
        max_steps=draw(st.integers(min_steps, max_steps)),
        timeout_is_terminal=draw(st.booleans()),
        detection_radius=draw(_f(5.0, 60.0)),
        waypoint_pass_switch=draw(st.booleans()),
        robot=draw(robots()),
        soil=draw(soils()),
        noise=NoiseConfig(mu=draw(_f(0.0, 2.0)), enabled=draw(st.booleans())),
        reward=draw(rewards()),
        scenarios=draw(scenario_sizes()),
    )


ACTION = st.sampled_from([-1.0, 0.0, 1.0]) | _f(-1.0, 1.0)
SEGMENTS = st.lists(st.lists(ACTION, min_size=4, max_size=4), min_size=1, max_size=4)


# ------------------------------------------------------------------------------ checks
def _assert_finite(td, where: str) -> None:
    for key, value in td.items(include_nested=True, leaves_only=True):
        if value.is_floating_point():
            assert torch.isfinite(value).all(), f"{where}: non-finite {key}"


def _assert_valid_start(td, env: MiningEnv, rows: torch.Tensor) -> None:
    """The ``rows`` of a reset (root) tensordict hold a valid start state."""
    if not bool(rows.any()):
        return
    cfg = env.config
    sub = td[rows]
    _assert_finite(sub, "reset")
    assert (sub["step_count"] == 0).all()
    assert (sub["speed"] == 0).all() and (sub["yaw_rate"] == 0).all()
    assert (sub["wheel_speed"] == 0).all() and (sub["slip"] == 0).all()
    assert not sub["done"].any() and not sub["terminated"].any()
    assert sub["observation"].abs().max() <= 1.0
    assert (sub["obstacle_distance"] > 0).all(), "reset inside an obstacle"
    if cfg.scenario != "free":  # obstacles keep clear of the start (R_eff + D_safe + clearance)
        clear = min(cfg.robot.effective_radius + cfg.robot.safety_distance, cfg.detection_radius)
        assert (sub["obstacle_distance"] >= clear - 1e-3).all(), "reset within the safety zone"
    assert (sub["target_distance"] > cfg.reward.goal_radius).all(), "reset at the goal"


def _assert_step(nxt, env: MiningEnv) -> None:
    """Invariants of one step's ``next`` tensordict."""
    cfg = env.config
    _assert_finite(nxt, "step")
    assert nxt["observation"].abs().max() <= 1.0 + 1e-6
    assert nxt["slip"].abs().max() <= 1.0
    steps = nxt["step_count"]
    assert (steps >= 1).all() and (steps <= cfg.max_steps).all()
    ev = {k: nxt["events", k] for k in EVENTS}
    assert (sum(e.long() for e in ev.values()) <= 1).all(), "events must be exclusive"
    fired = ev["goal"] | ev["collision"] | ev["timeout"]
    assert torch.equal(nxt["done"], fired), "done iff an event fires"
    assert torch.equal(nxt["terminated"], ev["goal"] | ev["collision"])
    assert torch.equal(nxt["truncated"], ev["timeout"])
    assert torch.equal(ev["timeout"], steps >= cfg.max_steps), "timeout exactly at max_steps"
    terminal = nxt["terminated"] | (ev["timeout"] & cfg.timeout_is_terminal)
    assert torch.equal(nxt["terminal"], terminal)


def _run_episodes(env: MiningEnv, segments: list[list[float]]) -> int:
    """Step every env through >= 1 whole episode; env i plays the segments shifted by i."""
    n, t_max = env.batch_size[0], env.config.max_steps
    seg = torch.tensor(segments, dtype=torch.float32)  # [k, 4]
    k = seg.shape[0]
    hold = max(1, t_max // k)  # each segment held for a stretch; the last until the end
    td = env.reset()
    _assert_valid_start(td, env, torch.ones(n, dtype=torch.bool))
    ended = torch.zeros(n, dtype=torch.bool)
    offset = torch.arange(n)
    steps = 0
    while not bool(ended.all()):
        idx = (offset + torch.clamp(td["step_count"].squeeze(-1) // hold, max=k - 1)) % k
        td["action"] = seg[idx]
        td, root = env.step_and_maybe_reset(td)
        nxt = td["next"]
        _assert_step(nxt, env)
        done = nxt["done"].squeeze(-1)
        ended |= done
        _assert_valid_start(root, env, done)
        _assert_finite(root, "root")
        td = root
        steps += 1
        assert steps <= t_max, "every episode must end within max_steps"
    return steps


@settings(SWEEP, max_examples=25)
@given(cfg=env_configs(st.integers(1, 16)), segments=SEGMENTS, seed=st.integers(0, 2**31 - 1))
def test_config_sweep_episodes_stay_valid(cfg, segments, seed):
    """Any user-settable config and held action sequences: finite, bounded, consistent flags."""
    env = MiningEnv(cfg, seed=seed)
    _run_episodes(env, segments)


@pytest.mark.parametrize("num_envs", [256, 4096])
@settings(SWEEP, max_examples=2)
@given(data=st.data(), segments=SEGMENTS, seed=st.integers(0, 2**31 - 1))
def test_big_batches_stay_valid(num_envs, data, segments, seed):
    """256 and 4096 envs (short episodes): the same invariants hold for every env of the batch."""
    cfg = data.draw(env_configs(st.just(num_envs), max_steps=8, min_steps=4))
    env = MiningEnv(cfg, seed=seed)
    _run_episodes(env, segments)


@settings(SWEEP, max_examples=10)
@given(cfg=env_configs(st.integers(1, 8)), seed=st.integers(0, 2**31 - 1))
def test_check_env_specs_on_drawn_configs(cfg, seed):
    """TorchRL's check_env_specs passes for drawn configs (default configs: tests/test_env.py)."""
    check_env_specs(MiningEnv(cfg, seed=seed), seed=seed)


@settings(SWEEP, max_examples=6)
@given(cfg=env_configs(st.just(1), min_steps=2))  # check_env: no truncation after 1 step
def test_gymnasium_check_env_on_drawn_configs(cfg):
    """gymnasium's check_env passes for drawn configs (default ones: tests/test_gym_env.py)."""
    env = DeepSeaMiningEnv(cfg)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env)
    finally:
        env.close()
    unexpected = [
        str(w.message)
        for w in caught
        if "not having a spec" not in str(w.message) and w.category is not DeprecationWarning
    ]
    assert not unexpected, unexpected
