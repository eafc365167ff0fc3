"""Learning regression (Brax-style): a short run on the obstacle-free scenario must learn.

Short target (30 m), 150-step episodes, small networks and faster optimiser settings than
Table 4 keep it to about 2 minutes on a 2-core CPU. The deterministic actor is evaluated on 64
fresh layouts (fixed seed); with learning broken (e.g. ``algo.actor_lr=0 algo.critic_lr=0``) it
stays at the untrained policy's ~3 % success. A second training seed runs only when the first
falls short (``SEEDS``).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from deepsea_rl.agent import make_actor
from deepsea_rl.checkpoint import load_actor
from deepsea_rl.env import MiningEnv
from deepsea_rl.evaluation.episodes import run_until_done
from deepsea_rl.training import _env_config, train

CONF = Path(__file__).resolve().parent.parent / "conf"
OVERRIDES = [
    "env=free",
    "env.scenarios.target_distance=30",
    "env.scenarios.obstacle_radius=[2,5]",  # free has no obstacles; keeps the config valid
    "env.scenarios.obstacle_margin=5",
    "env.max_steps=150",
    "algo.actor_hidden=[64,64]",
    "algo.critic_hidden=[64,64]",
    # the recipe is pinned here, not inherited from conf/algo/td3.yaml, so a change of the
    # project defaults cannot silently change what this test checks
    "algo.gamma=0.95",
    "algo.exploration_sigma_min=0.0",
    "algo.critic_layer_norm=false",
    "algo.actor_tie_sides=false",
    "algo.actor_mirror=false",
    "algo.mirror_augment=0.0",
    "algo.track_swap_augment=0.0",
    "train.deploy_actor=online",
    "train.population=1",
    "algo.actor_lr=1e-3",
    "algo.critic_lr=1e-3",
    "algo.tau=0.005",
    "algo.lr_schedule=constant",
    "algo.batch_size=256",
    "algo.num_envs=32",
    "algo.steps_per_batch=8",
    "algo.updates_per_frame=0.25",
    "algo.warmup_frames=2048",
    "algo.exploration_decay_every=50000",
    "algo.num_threads=1",
    "train.frames=100000",
    "train.progress=false",
    "train.export=false",
    "train.validate_every_frames=null",  # the 30 m task has no room for ROE/OPE validation
    "logger=none",
]


def evaluate(actor, cfg, num_envs: int = 64, seed: int = 12345) -> tuple[float, float]:
    """(success rate, mean return) of the deterministic actor, one episode per fresh layout."""
    env_cfg = _env_config(OmegaConf.to_container(cfg, resolve=True))
    env_cfg.num_envs = num_envs
    result = run_until_done(MiningEnv(env_cfg, seed=seed), actor, max_steps=env_cfg.max_steps)
    return result["goal"].float().mean().item(), result["return"].mean().item()


#: Training seeds tried in turn; the second runs only when the first falls short. One short run
#: is a single draw: the same seed-24 recipe reached >= 60 % on a Xeon machine and 33 % on an AMD
#: EPYC one (seeds 1, 2, 3 there: 84 %, 81 %, 81 %), so one unlucky draw must not fail CI,
#: while broken learning (~3 % success) fails every seed.
SEEDS = (24, 1)


@pytest.mark.slow
@pytest.mark.timeout(600)  # ~210 s on an idle 2-core machine, ~275 s beside a training run
def test_short_training_reaches_the_target(tmp_path):
    """~2 min of training on `env=free` beats the untrained actor: >= 60 % success and +100
    return, for the first training seed or, failing that, the second."""
    torch.manual_seed(0)
    untrained = make_actor(hidden=(64, 64)).eval()
    results = []
    for seed in SEEDS:
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose("config", overrides=[*OVERRIDES, f"seed={seed}"])
        if not results:
            success0, return0 = evaluate(untrained, cfg)
            assert success0 <= 0.1
        run_dir = tmp_path / f"seed_{seed}"
        summary = train(cfg, run_dir=run_dir)
        assert summary["frames"] >= 100000
        success, ret = evaluate(load_actor(run_dir / "checkpoints" / "final.pt"), cfg)
        results.append(f"seed {seed}: success {success:.2f}, mean return {ret:.1f}")
        if success >= 0.6 and ret >= return0 + 100:
            return
    pytest.fail(
        f"no training seed learned ({'; '.join(results)}); "
        f"untrained: success {success0:.2f}, mean return {return0:.1f}"
    )
