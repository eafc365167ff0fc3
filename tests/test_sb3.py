"""Stable-Baselines3 on the Gymnasium adapter and the helpers of ``bench/sb3_compare.py``.

SB3 is an optional extra (``pip install -e ".[sb3]"``); the ``dev`` extra includes it, so CI
(``pip install -e ".[dev]"``) runs these tests.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import TD3  # the sb3 extra (also in dev, so CI runs these tests)
from stable_baselines3.common.buffers import NStepReplayBuffer

from deepsea_rl.agent import exploration_sigma
from deepsea_rl.gym_env import ENV_ID

_PATH = Path(__file__).resolve().parents[1] / "bench" / "sb3_compare.py"
_spec = importlib.util.spec_from_file_location("bench_sb3_compare", _PATH)
sb3c = importlib.util.module_from_spec(_spec)
sys.modules["bench_sb3_compare"] = sb3c
_spec.loader.exec_module(sb3c)

SMALL = (
    "algo.num_envs=2",
    "algo.steps_per_batch=4",
    "algo.warmup_frames=20",
    "algo.batch_size=16",
    "algo.buffer_size=400",
    "algo.actor_hidden=[16,16]",
    "algo.critic_hidden=[16,16]",
)


def test_sb3_td3_nstep_runs_on_the_adapter():
    """The issue's check: SB3 TD3 with n_steps=5 trains a few hundred steps on the adapter."""
    torch.set_num_threads(1)
    env = gym.make(ENV_ID, scenario="dte")
    model = TD3(
        "MlpPolicy",
        env,
        n_steps=5,
        learning_starts=100,
        batch_size=32,
        train_freq=1,
        gradient_steps=1,
        gamma=0.99,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=300)
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    assert model.num_timesteps == 300
    assert model._n_updates == 200  # one update per step once num_timesteps > learning_starts
    batch = model.replay_buffer.sample(64)
    allowed = torch.tensor([0.99**k for k in range(1, 6)], dtype=torch.float32)
    d = batch.discounts.reshape(-1, 1)
    assert torch.isclose(d, allowed).any(dim=1).all()  # gamma^k, k = steps in the window
    assert np.isfinite(batch.rewards.numpy()).all()
    env.close()


def test_sb3_settings_match_the_default_config():
    cfg = sb3c.compose_config()
    st = sb3c.sb3_settings(cfg)
    assert st == {
        "n_envs": 64,
        "learning_rate": 1e-4,
        "buffer_size": 32000,
        "learning_starts": 10000,
        "random_frames": 10240,
        "batch_size": 512,
        "tau": 5e-4,
        "gamma": 0.99,
        "train_freq": 8,
        "gradient_steps": 128,
        "policy_delay": 2,
        "target_policy_noise": 0.2,
        "target_noise_clip": 0.5,
        "n_steps": 5,
        "actor_hidden": [128, 128],
        "critic_hidden": [128, 128],
        "critic_layer_norm": True,
        "exploration": {"sigma0": 0.1, "base": 0.9, "every": 5000.0, "sigma_min": 0.05},
    }
    one = sb3c.sb3_settings(cfg, n_envs=1, train_freq=4)
    assert (one["n_envs"], one["train_freq"], one["gradient_steps"]) == (1, 4, 1)
    with pytest.raises(ValueError, match="whole number"):
        sb3c.sb3_settings(cfg, n_envs=1, train_freq=1)  # 0.25 updates per step
    with pytest.raises(ValueError, match="one learning_rate"):
        sb3c.sb3_settings(sb3c.compose_config(["algo.actor_lr=3e-4"]))


def test_bench_model_trains_with_ours_settings():
    """The bench's SB3 model: LayerNorm critics, n-step buffer, updates per frame, warm-up."""
    torch.set_num_threads(1)
    cfg = sb3c.compose_config(list(SMALL))
    st = sb3c.sb3_settings(cfg)
    assert (st["gradient_steps"], st["random_frames"], st["learning_starts"]) == (2, 24, 20)
    model = sb3c.make_sb3_model(cfg, st, seed=3)
    assert sb3c.sb3_networks(model) == {
        "actor": "Linear ReLU Linear ReLU Linear Tanh",
        "critic_0": "Linear LayerNorm ReLU Linear LayerNorm ReLU Linear",
        "n_critics": "2",
        "replay_buffer": "NStepReplayBuffer",
    }
    for critic in (model.policy.critic, model.policy.critic_target):  # both twins, both copies
        for q_net in critic.q_networks:
            assert [type(x).__name__ for x in q_net][1:3] == ["LayerNorm", "ReLU"]
    cb = sb3c.WallClockCallback(60.0, log_every=64, print_every=1e9, window=100)
    model.learn(total_timesteps=200, callback=cb)
    assert model.num_timesteps == 200
    # 8 frames per training round; rounds ending at 24, 32, ..., 200 (> 20 frames) train twice
    assert model._n_updates == 2 * len(range(24, 201, 8))
    assert [r["frames"] for r in cb.curve] == [64, 128, 192]
    assert model.replay_buffer.n_steps == 5 and model.replay_buffer.gamma == 0.99
    model.get_env().close()


def test_decaying_noise_follows_ours_schedule():
    sched = {"sigma0": 0.1, "base": 0.9, "every": 5000.0, "sigma_min": 0.05}
    noise = sb3c.DecayingGaussianNoise(2, 4, sched, random_frames=24, seed=0)
    for _ in range(12):  # frames 0, 2, ..., 22: the uniform warm-up, no noise
        assert not noise().any()
    assert noise.frames == 24
    assert noise.sigma(24) == exploration_sigma(24, 0.1, 0.9, 5000.0, 0.05)
    assert noise.sigma(10**6) == 0.05  # the floor
    draws = np.stack([noise() for _ in range(4000)])
    assert draws.shape == (4000, 2, 4) and draws.dtype == np.float32
    assert abs(draws.std() - 0.1 * 0.9 ** (4024 / 5000)) < 0.004


def test_outcome_window_rates():
    w = sb3c.OutcomeWindow(window=4)
    assert w.rates() == {}
    for ev in ("goal", "collision", "goal", "timeout", "goal"):
        w.add({"events": {k: k == ev for k in ("goal", "collision", "timeout")}})
    assert w.count == 5  # the first goal fell out of the window of 4
    assert w.rates() == {"success_rate": 0.5, "collision_rate": 0.25, "timeout_rate": 0.25}
    with pytest.raises(ValueError, match="without goal"):
        w.add({"events": {"goal": False, "collision": False, "timeout": False}})


def _ours_example() -> tuple[dict, dict]:
    """Three log rows of ours' CSV scalars and the matching summary.json numbers."""
    scalars = {
        "train/frames": ([512, 1024, 1536], [512.0, 1024.0, 1536.0]),
        "train/updates": ([512, 1024, 1536], [0.0, 128.0, 256.0]),
        "train/episodes": ([512, 1024, 1536], [0.0, 2.0, 5.0]),
        "train/success_rate": ([1024, 1536], [0.5, 0.4]),
        "time/interval_s": ([512, 1024, 1536], [1.0, 2.0, 1.0]),
    }
    summary = {
        "frames": 1536,
        "updates": 256,
        "episodes": 5,
        "elapsed_s": 4.0,
        "train/success_rate": 0.4,
    }
    return scalars, summary


def test_summarize_ours():
    ours = sb3c.summarize_ours(*_ours_example())
    assert ours == {
        "frames": 1536,
        "updates": 256,
        "episodes": 5,
        "elapsed_s": 4.0,
        "frames_per_s": 384.0,
        "updates_per_s": 64.0,
        "success_rate": 0.4,
        "curve": [
            {"frames": 512, "elapsed_s": 1.0, "updates": 0, "episodes": 0},
            {"frames": 1024, "elapsed_s": 3.0, "updates": 128, "episodes": 2, "success_rate": 0.5},
            {"frames": 1536, "elapsed_s": 4.0, "updates": 256, "episodes": 5, "success_rate": 0.4},
        ],
    }
    assert sb3c.value_at(ours["curve"], 1100, "success_rate") == 0.5
    assert sb3c.value_at(ours["curve"], 600, "success_rate") is None


def test_compare_and_report():
    ours = sb3c.summarize_ours(*_ours_example())
    sb3 = {
        "frames": 1200,
        "frames_per_s": 96.0,
        "updates_per_s": 32.0,
        "success_rate": 0.25,
        "settings": {"random_frames": 1000},
        "curve": [
            {"frames": 1000, "updates": 0, "elapsed_s": 10.0},
            {"frames": 1200, "updates": 50, "elapsed_s": 12.5},
        ],
    }
    out = sb3c.compare(ours, sb3)
    assert out == {
        "ratio": {"frames_per_s": 4.0, "updates_per_s": 2.0},
        "after_warmup": {  # ours: rows 1024 -> 1536 in 1 s; sb3: 1000 -> 1200 in 2.5 s
            "ours": {
                "from_frames": 1024,
                "to_frames": 1536,
                "frames_per_s": 512.0,
                "updates_per_s": 128.0,
            },
            "sb3": {
                "from_frames": 1000,
                "to_frames": 1200,
                "frames_per_s": 80.0,
                "updates_per_s": 20.0,
            },
            "ratio": {"frames_per_s": 6.4, "updates_per_s": 6.4},
        },
        "equal_frames": {"frames": 1200, "ours_success_rate": 0.5, "sb3_success_rate": 0.25},
        "goal": {"frames_per_s_ratio_min": 5.0, "met": False},
    }
    text = sb3c.report(
        {"ours": ours, "sb3": {**sb3, "updates": 60, "elapsed_s": 12.5, "episodes": 3}, **out}
    )
    assert "frames/s x4.00, updates/s x2.00 (goal >= x5: not met)" in text
    assert "after the warm-up: frames/s x6.40, updates/s x6.40" in text
    assert sb3c.rates_after(ours["curve"], 2000) is None


def test_ours_command_sets_the_wall_time_budget(tmp_path):
    cmd = sb3c.ours_command(0.5, 7, tmp_path / "ours", ["algo.critic_layer_norm=false"])
    assert cmd[1].endswith("train.py")
    assert sb3c.BASE_OVERRIDES[:2] == ("env=dte", "algo.nstep=5")
    assert "algo.lr_schedule=constant" in sb3c.BASE_OVERRIDES  # SB3 has fixed rates
    assert cmd[2:] == [
        *sb3c.BASE_OVERRIDES,
        "algo.num_threads=1",
        "seed=7",
        "train.max_minutes=0.5",
        "train.frames=null",
        "train.progress=false",
        "train.export=false",
        "train.population=1",
        "train.validate_every_frames=null",
        "algo.critic_layer_norm=false",
        f"hydra.run.dir={tmp_path / 'ours'}",
    ]
