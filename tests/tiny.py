"""Shared pieces of the tests: tiny-run overrides and the environment of CLI subprocesses."""

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: 4 envs x 8 steps = 32 frames per collector batch, 40-step episodes, 8x8 networks.
TINY_AGENT = [
    "algo.num_envs=4",
    "algo.steps_per_batch=8",  # 32 frames per collector batch
    "algo.warmup_frames=96",
    "algo.actor_hidden=[8,8]",
    "algo.critic_hidden=[8,8]",
    "algo.batch_size=32",
    "algo.buffer_size=1000",
    "algo.num_threads=1",
    "env.max_steps=40",  # episodes end within 40 steps: several per env
    "train.population=1",  # one run in-process, whatever the project default (population tests)
    # populations keep the best validated member; the ranking suite's evaluate.py protocols
    # take ~16 s per tiny member (test_population.py runs it once)
    "train.population_rank=validation",
]


def subprocess_env() -> dict[str, str]:
    """A user's environment for ``train.py`` / ``evaluate.py`` subprocesses: the repo on
    ``PYTHONPATH``, one OpenMP thread, and no ``HYDRA_FULL_ERROR`` (conftest sets it)."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = "1"
    return env
