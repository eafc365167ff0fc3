"""The NumPy benchmark reference (``bench/numpy_reference.py``) computes the same env as torch.

Fed the same xi draws, random resistance and commands, the per-episode Python physics must agree
with :func:`deepsea_rl.dynamics.control_step` (float64) at every control step; this is what makes
the throughput ratio of ``bench/env_throughput.py`` a like-for-like comparison. The observation
and reward code is checked against the torch pure functions the env uses.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from deepsea_rl.config import EnvConfig
from deepsea_rl.dynamics import PhysicsConstants, control_step, initial_state
from deepsea_rl.env import MiningEnv
from deepsea_rl.observation import build_observation, nearest_obstacle, relative_bearing
from deepsea_rl.rewards import step_reward
from deepsea_rl.scenarios import blocks_segment

_PATH = Path(__file__).resolve().parents[1] / "bench" / "numpy_reference.py"
_spec = importlib.util.spec_from_file_location("bench_numpy_reference", _PATH)
ref = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = ref
_spec.loader.exec_module(ref)
ReferenceMiningEnv = ref.ReferenceMiningEnv

STEPS = 20
WMAX = 2.8274


def _command_patterns(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """[STEPS, 4] wheel commands (rad/s) per pattern."""
    ones = np.ones((STEPS, 4))
    stop_go = np.where((np.arange(STEPS) // 3 % 2 == 0)[:, None], WMAX, 0.0) * ones
    return {
        "full": WMAX * ones,
        "left_half": WMAX * ones * np.array([0.5, 0.5, 1.0, 1.0]),
        "left_stopped": WMAX * ones * np.array([0.0, 0.0, 1.0, 1.0]),
        "right_70": WMAX * ones * np.array([1.0, 1.0, 0.7, 0.7]),
        "stop_go": stop_go,  # decelerations: negative slips, the v_eps regime, series branch
        "random": WMAX * rng.uniform(0.0, 1.0, size=(STEPS, 4)),
    }


def test_physics_matches_torch_dynamics():
    rng = np.random.default_rng(7)
    patterns = _command_patterns(rng)
    names = list(patterns)
    b = len(names)
    cmds = np.stack([patterns[k] for k in names], axis=1)  # [STEPS, b, 4]
    xi = rng.uniform(0.8, 1.0, size=(STEPS, b, 10, 4))
    resistance = 7000 * 9.81 * np.clip(0.01 + 0.005 * rng.standard_normal((STEPS, b)), 0, None)
    x0, y0, psi0 = 1.2, -0.5, 0.7

    c = PhysicsConstants.from_params()
    f64 = torch.float64
    state = initial_state(b, x0, y0, psi0, dtype=f64)
    torch_traj = []
    for t in range(STEPS):
        state = control_step(
            state,
            torch.as_tensor(cmds[t], dtype=f64),
            torch.as_tensor(xi[t], dtype=f64),
            torch.as_tensor(resistance[t], dtype=f64),
            c,
        )
        torch_traj.append(
            np.concatenate(
                [
                    torch.stack(
                        (state.speed, state.yaw_rate, state.x, state.y, state.heading), -1
                    ).numpy(),
                    state.wheel_speed.numpy(),
                    state.slip.numpy(),
                ],
                axis=-1,
            )
        )
    torch_traj = np.stack(torch_traj)  # [STEPS, b, 13]

    for j, name in enumerate(names):
        env = ReferenceMiningEnv()
        env.x, env.y, env.psi = x0, y0, psi0
        rows = []
        for t in range(STEPS):
            env.advance(cmds[t, j], xi[t, j], float(resistance[t, j]))
            rows.append([env.v, env.omega, env.x, env.y, env.psi, *env.wheel, *env.slip])
        got, want = np.array(rows), torch_traj[:, j]
        labels = ["speed", "yaw_rate", "x", "y", "heading"]
        for k, label in enumerate(labels):
            np.testing.assert_allclose(
                got[:, k], want[:, k], rtol=1e-4, atol=1e-9, err_msg=f"{name}: {label}"
            )
        np.testing.assert_allclose(got[:, 5:], want[:, 5:], rtol=1e-4, atol=1e-9, err_msg=name)
        # the run is not trivial: the robot moved (10 s of driving)
        assert math.hypot(env.x - x0, env.y - y0) > 0.5, name


def test_observation_and_reward_match_torch_functions():
    cfg = EnvConfig()
    collision, safety = 3.355, 3.355 + 3.0
    rng = np.random.default_rng(3)
    for seed in range(8):
        env = ReferenceMiningEnv("dte", seed=seed)
        env.reset()
        # a random true state, some of them close to an obstacle or the target
        if seed % 3 == 0 and len(env.obstacles):
            ox, oy, radius = env.obstacles[0]
            a = rng.uniform(0, 2 * math.pi)
            d = radius + rng.uniform(0.0, 8.0)
            env.x, env.y = ox + d * math.cos(a), oy + d * math.sin(a)
        elif seed % 3 == 1:
            env.x, env.y = env.target + rng.uniform(-4, 4, size=2)
        env.psi = rng.uniform(-6, 6)
        env.v, env.omega = rng.uniform(0.0, 0.9), rng.uniform(-0.3, 0.3)
        env.slip = list(rng.uniform(-0.2, 0.7, size=4))
        acc_x, acc_w = rng.uniform(-1, 1), rng.uniform(-0.5, 0.5)
        timeout = seed == 5

        obs = env.observe(acc_x, acc_w, noise=False)
        d_rt, phi_rt, d_ro = env.true_geometry()
        reward, event, terms = env.reward(phi_rt, d_rt, d_ro, timeout)

        f64 = torch.float64
        pos = torch.tensor([[env.x, env.y]], dtype=f64)
        psi = torch.tensor([env.psi], dtype=f64)
        t_rt, t_phi = relative_bearing(pos, psi, torch.tensor(env.target[None], dtype=f64))
        obst = torch.tensor(env.obstacles[None], dtype=f64)
        t_ro, t_phi_ro, _ = nearest_obstacle(
            pos, psi, obst[..., :2], obst[..., 2], torch.ones(obst.shape[:2], dtype=torch.bool), 30
        )
        hb = 0.94
        v, w = torch.tensor([env.v], dtype=f64), torch.tensor([env.omega], dtype=f64)
        slip = torch.tensor([env.slip], dtype=f64)
        t_obs = build_observation(
            t_rt,
            t_ro,
            t_phi,
            t_phi_ro,
            v - w * hb,
            v + w * hb,
            torch.tensor([acc_x], dtype=f64),
            torch.tensor([acc_w], dtype=f64),
            slip,
        )
        np.testing.assert_allclose(obs, t_obs[0].numpy(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose([d_rt, phi_rt, d_ro], [t_rt[0], t_phi[0], t_ro[0]], atol=1e-9)
        out = step_reward(
            t_phi,
            t_rt,
            t_ro,
            v,
            slip,
            torch.tensor([timeout]),
            torch.tensor([True]),
            cfg.reward,
            collision,
            safety,
        )
        assert reward == pytest.approx(float(out["reward"][0]), abs=1e-9)
        for key, value in terms.items():
            assert value == pytest.approx(float(out[key][0]), abs=1e-9), key
        for key in ("goal", "collision", "timeout"):
            assert bool(out[key][0]) == (event == key), (seed, key)


def test_layouts_and_episode_loop():
    env = ReferenceMiningEnv("dte", seed=0)
    kinds = []
    for episode in range(40):
        env.reset(seed=episode)
        kinds.append(env.kind)
        start = torch.tensor([env.x, env.y])
        target = torch.tensor(env.target)
        assert abs(math.hypot(*env.target) - 100.0) < 1e-9
        assert math.hypot(env.x, env.y) <= 5.0 and 0.0 <= env.psi <= math.pi
        assert env.obstacles.shape == (3, 3)
        for ox, oy, radius in env.obstacles:
            assert 2.0 <= radius <= 15.0
            for p in (start, target):
                assert math.hypot(ox - p[0], oy - p[1]) - radius >= env.clearance - 1e-9
        if env.kind == "ope":
            assert bool(blocks_segment(start, target, torch.tensor(env.obstacles[0])))
    assert {"roe", "ope"} <= set(kinds)

    # a short episode with random actions: finite, bounded observations, Eq. 15 bookkeeping
    env.max_steps = 30
    rng = np.random.default_rng(1)
    obs = env.reset(seed=11)
    for _ in range(30):
        obs, reward, done, info = env.step(rng.uniform(-1, 1, size=4))
        assert obs.shape == (12,) and np.all(np.abs(obs) <= 1.0) and np.isfinite(reward)
        assert max(abs(s) for s in info["slip"]) <= 1.0
        if done:
            break
    assert done and (info["truncated"] == (env.steps == 30)) and info["event"] is not None


def test_same_constants_as_env():
    """The reference reads the env's constants (so a config change moves both)."""
    env = MiningEnv(EnvConfig(num_envs=1))
    r = ReferenceMiningEnv()
    c = env.constants
    for name in ("mass", "yaw_inertia", "half_gauge", "wheel_radius", "l_over_k", "max_traction"):
        assert getattr(r, name) == pytest.approx(getattr(c, name), rel=1e-12), name
    for name in ("rolling", "drag", "yaw_resistance", "speed_eps", "yaw_rate_eps", "dt"):
        assert getattr(r, name) == pytest.approx(getattr(c, name), rel=1e-12), name
    assert r.substeps == c.substeps == 10
