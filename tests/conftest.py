"""Shared pytest setup: offline wandb, full Hydra errors, a fixed torch seed per test."""

import os

# Set at import, before any test module imports wandb or hydra.
if os.environ.get("WANDB_MODE") != "disabled":
    os.environ["WANDB_MODE"] = "offline"  # tests never talk to the wandb server
os.environ["HYDRA_FULL_ERROR"] = "1"

import pytest  # noqa: E402
import torch  # noqa: E402

# One intra-op thread: on these shared 2-core machines a second OpenMP thread that has to wait
# for a busy core makes small torch ops 10-1000x slower (measured in bench/env_throughput.py).
torch.set_num_threads(1)

try:  # torch's first calls are slow on shared CPUs: no per-example deadline
    from hypothesis import settings

    settings.register_profile("deepsea_rl", deadline=None)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deepsea_rl"))
except ImportError:  # hypothesis is a dev extra
    pass


@pytest.fixture(autouse=True)
def _seed_torch():
    """Every test starts from torch.manual_seed(0)."""
    torch.manual_seed(0)
    yield
