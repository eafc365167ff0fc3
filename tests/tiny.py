"""Shared overrides of the tiny training runs the tests make (a few hundred frames, 8-wide nets)."""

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
]
