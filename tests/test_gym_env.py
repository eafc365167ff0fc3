"""Gymnasium adapter ``DeepSeaMining-v0`` (deepsea_rl/gym_env.py) on the MiningEnv torch core."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv
from deepsea_rl.gym_env import ENV_ID, DeepSeaMiningEnv
from deepsea_rl.scenarios import Layout

torch.set_num_threads(1)

WRAPPER_NOTE = "is different from the unwrapped version"  # expected for check_env(gym.make(...))


def _check_env_quietly(env: gym.Env, allowed: tuple[str, ...] = ()) -> None:
    """``check_env`` must pass and emit no warning other than the ``allowed`` substrings."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in allowed)]
    assert not unexpected, unexpected


def _layout(target_x: float, obstacle: tuple[float, float, float] | None = None) -> Layout:
    """One row: start at the origin heading +x, target at (target_x, 0), optional obstacle."""
    obstacles = torch.tensor([[obstacle or (0.0, 50.0, 1.0)]])
    return Layout(
        start=torch.zeros(1, 3),
        waypoints=torch.tensor([[[target_x, 0.0]]]),
        num_waypoints=torch.ones(1, dtype=torch.int64),
        obstacles=obstacles,
        obstacle_mask=torch.tensor([[obstacle is not None]]),
        max_steps=torch.full((1,), 600, dtype=torch.int64),
        kind=torch.full((1,), 2 if obstacle is not None else 0, dtype=torch.int64),
        batch_size=[1],
    )


def _run(env: DeepSeaMiningEnv, seed: int, steps: int, action_seed: int = 0):
    """Observations, rewards and end flags of up to ``steps`` seeded random steps."""
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards, ends = [], []
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4))
        out.append(obs)
        rewards.append(reward)
        ends.append((terminated, truncated))
        if terminated or truncated:
            break
    return np.stack(out), rewards, ends


def test_check_env_unwrapped_and_made():
    env = gym.make(ENV_ID)
    try:
        _check_env_quietly(env.unwrapped)
        _check_env_quietly(env, allowed=(WRAPPER_NOTE,))
    finally:
        env.close()
    direct = DeepSeaMiningEnv(scenario="roe", max_steps=50)
    _check_env_quietly(direct, allowed=("not having a spec",))  # no spec -> render note only
    direct.close()
    direct.close()  # closing twice is allowed


def test_spaces_and_return_types():
    env = DeepSeaMiningEnv(scenario="ope")
    assert env.observation_space == gym.spaces.Box(-1.0, 1.0, (12,), np.float32)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (12,) and obs in env.observation_space
    assert info["step_count"] == 0 and info["scenario"] == "ope"
    obs, reward, terminated, truncated, info = env.step(np.zeros(4))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert obs in env.observation_space
    assert info["pose"].shape == (3,) and info["target"].shape == (2,)
    assert info["wheel_speed"].shape == (4,) and info["slip"].shape == (4,)
    assert set(info["events"]) == {"goal", "collision", "timeout"}
    assert set(info["reward_terms"]) == {"r_tf", "r_v", "r_oa", "r_slip"}
    assert all(type(v) is float for v in info["reward_terms"].values())
    assert info["step_count"] == 1 and isinstance(info["speed"], float)
    # the true pose moved from the start, the observation is the core's
    assert np.isfinite(info["pose"]).all() and info["target_distance"] > 0
    env.close()


def test_episode_runs_to_the_end():
    env = DeepSeaMiningEnv(scenario="dte", max_steps=40)
    obs, rewards, ends = _run(env, seed=5, steps=1000)
    assert 1 <= len(rewards) <= 40
    assert all(np.isfinite(rewards))
    assert ends[-1] in ((True, False), (False, True)) and not any(any(e) for e in ends[:-1])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))  # the episode has ended
    env.reset()
    env.step(np.zeros(4))  # a new episode steps again
    env.close()


def test_same_seed_same_episode_and_matches_mining_env():
    a = DeepSeaMiningEnv(scenario="dte", max_steps=30)
    b = DeepSeaMiningEnv(scenario="dte", max_steps=30)
    obs_a, rew_a, _ = _run(a, seed=11, steps=30)
    obs_b, rew_b, _ = _run(b, seed=11, steps=30)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rew_a == rew_b
    obs_c, _, _ = _run(a, seed=12, steps=30)
    assert not np.array_equal(obs_a[0], obs_c[0])  # another seed, another layout / noise
    obs_d, _, _ = _run(a, seed=11, steps=30)  # reseeding the same instance replays it
    np.testing.assert_array_equal(obs_a, obs_d)

    core = MiningEnv(EnvConfig(num_envs=1, max_steps=30), seed=11)  # the same torch core
    td = core.reset()
    np.testing.assert_array_equal(td["observation"][0].numpy(), obs_a[0])
    rng = np.random.default_rng(0)
    td["action"] = torch.as_tensor(rng.uniform(-1, 1, 4), dtype=torch.float32).view(1, 4)
    np.testing.assert_array_equal(core.step(td)["next", "observation"][0].numpy(), obs_a[1])


def test_unseeded_reset_draws_a_seed_and_continues_the_stream():
    env = DeepSeaMiningEnv()
    obs1, _ = env.reset(seed=3)
    obs2, _ = env.reset()
    assert not np.array_equal(obs1, obs2)  # reset() continues the generator
    obs3, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs1, obs3)
    np.testing.assert_array_equal(obs2, env.reset()[0])
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"layout": 1})


@pytest.mark.parametrize("timeout_is_terminal", [True, False])
def test_forced_timeout_mapping(timeout_is_terminal):
    env = DeepSeaMiningEnv(scenario="free", max_steps=3, timeout_is_terminal=timeout_is_terminal)
    env.reset(seed=0)
    for _ in range(2):
        _, _, terminated, truncated, info = env.step(-np.ones(4))  # standing still
        assert not terminated and not truncated and not info["events"]["timeout"]
    _, reward, terminated, truncated, info = env.step(-np.ones(4))
    assert info["events"] == {"goal": False, "collision": False, "timeout": True}
    assert info["step_count"] == 3 and reward == env.config.reward.timeout_reward
    assert terminated is timeout_is_terminal  # Gymnasium terminated = our `terminal`
    assert truncated is (not timeout_is_terminal)
    assert info["terminal"] is timeout_is_terminal


@pytest.mark.parametrize("timeout_is_terminal", [True, False])
def test_goal_and_collision_are_terminated(timeout_is_terminal):
    goal = DeepSeaMiningEnv(
        fixed_layout=_layout(4.0), timeout_is_terminal=timeout_is_terminal, noise={"mu": 0.0}
    )
    goal.reset(seed=0)
    for _ in range(40):
        _, reward, terminated, truncated, info = goal.step(np.ones(4))  # full speed ahead
        if terminated or truncated:
            break
    assert (terminated, truncated) == (True, False)
    assert info["events"]["goal"] and info["is_success"] and reward == 60.0

    crash = DeepSeaMiningEnv(
        fixed_layout=_layout(90.0, obstacle=(8.0, 0.0, 1.0)),
        timeout_is_terminal=timeout_is_terminal,
        noise={"enabled": False},
    )
    crash.reset(seed=0)
    for _ in range(40):
        _, reward, terminated, truncated, info = crash.step(np.ones(4))
        if terminated or truncated:
            break
    assert (terminated, truncated) == (True, False)
    assert info["events"]["collision"] and not info["is_success"] and reward == -120.0


def test_bad_actions_raise():
    env = DeepSeaMiningEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))  # before reset
    env.reset(seed=0)
    with pytest.raises(ValueError, match="nan"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="inf"):
        env.step([0.0, 0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match="4 values"):
        env.step(np.zeros(3))
    env.step(np.full(4, 7.0))  # out of range is clipped, like MiningEnv


def test_constructor_overrides_and_registration():
    base = EnvConfig(scenario="roe", num_envs=64, max_steps=100)
    env = DeepSeaMiningEnv(base, noise={"enabled": False}, reward={"k1": 4.0})
    cfg = env.config
    assert (cfg.scenario, cfg.num_envs, cfg.max_steps) == ("roe", 1, 100)
    assert (cfg.noise.enabled, cfg.noise.mu, cfg.reward.k1, cfg.reward.k2) == (False, 0.5, 4.0, 2.0)
    assert env.core.batch_size == torch.Size([1])
    with pytest.raises(ValueError, match="num_envs"):
        DeepSeaMiningEnv(num_envs=8)
    with pytest.raises(ValueError, match="scenaro"):
        DeepSeaMiningEnv(scenaro="roe")
    with pytest.raises(ValueError, match="bogus"):
        DeepSeaMiningEnv(reward={"bogus": 1.0})
    with pytest.raises(ValueError, match="render_mode"):
        DeepSeaMiningEnv(render_mode="human")
    made = gym.make(ENV_ID, scenario="free", max_steps=7, render_mode=None)
    assert made.unwrapped.config.max_steps == 7 and made.spec.max_episode_steps is None
    made.close()
    made = gym.make("deepsea_rl.gym_env:DeepSeaMining-v0")  # module-qualified id also works
    made.close()


def test_import_registers_without_torch():
    code = (
        "import sys, gymnasium, deepsea_rl.gym_env as g; "
        "assert 'torch' not in sys.modules, 'torch imported eagerly'; "
        "assert g.ENV_ID in gymnasium.registry; g.register()"
    )
    subprocess.run([sys.executable, "-W", "error", "-c", code], check=True)


def test_kind_names_match_scenarios():
    from deepsea_rl.gym_env import _KIND_NAMES
    from deepsea_rl.scenarios import KIND_IDS

    assert _KIND_NAMES == {v: k for k, v in KIND_IDS.items()}  # torch-free copy must not drift
