"""Train TD3 + Dynamic Multi-Step Update on the deep-sea mining env (Hydra app).

    python train.py env=dte algo.nstep=5                     # one run -> outputs/<date>/<time>/
                                     # (train.population=auto: 2 learners, one per core, the
                                     # one meeting more targets kept; train.population=1: one)
    python train.py -m env=roe,ope,dte algo.nstep=1,2,3,4,5,6 seed=1,2,3   # sequential sweep
    python train.py -m hydra/launcher=joblib hydra.launcher.n_jobs=2 algo.nstep=1,5
    python train.py resume=outputs/2025-01-01/12-00-00       # continue a run (same overrides)
    python train.py -m +study=evaluate algo.nstep=1,5 seed=1,2,3   # study: README "Studies"

Config: conf/config.yaml (groups env, robot, soil, noise, reward, algo, logger). See
deepsea_rl/training.py for what a run writes.

Launchers (Hydra plugins; each job is one process with algo.num_threads=1 by default):

- basic (default): ``-m`` runs the jobs one after another in this process;
- joblib (installed): ``hydra/launcher=joblib hydra.launcher.n_jobs=2`` runs them in parallel
  worker processes on this machine (one per core);
- submitit (``pip install hydra-submitit-launcher``): ``hydra/launcher=submitit_local`` or, on a
  SLURM cluster, ``hydra/launcher=submitit_slurm hydra.launcher.partition=<p>
  hydra.launcher.cpus_per_task=1 hydra.launcher.timeout_min=70`` (one SLURM job per run);
- Ray (``pip install hydra-ray-launcher``, which pins its own ray version):
  ``hydra/launcher=ray hydra.launcher.ray.remote.num_cpus=1`` (add ``hydra.launcher.ray.init.
  address=auto`` to use a running Ray cluster).

Every job writes to its own ``multirun/<date>/<time>/<job num>_<overrides>/`` directory.
"""

import os
import sys

# Idle OpenMP threads sleep instead of spinning: on a shared CPU spinning threads can slow every
# process down many times (must be set before torch loads OpenMP). One run alone with
# algo.num_threads=2 wants OMP_WAIT_POLICY=ACTIVE in the environment instead: 1.31x the
# frames/s of one thread on an idle 2-core machine, ~1.0x with PASSIVE
# (bench/measured/threads_2026-12-16.txt).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from deepsea_rl.allocator import reuse_freed_memory  # noqa: E402
from deepsea_rl.checkpoint import CheckpointError  # noqa: E402
from deepsea_rl.population import PopulationError  # noqa: E402
from deepsea_rl.training import train  # noqa: E402


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> dict | float:
    """Hydra entry point: one training run (or a population of them) in Hydra's output dir."""
    try:
        summary = train(cfg)  # train.population > 1: several runs, the best ranked one kept
    except (CheckpointError, PopulationError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    if summary["interrupted"]:
        print(f"interrupted by {summary['stop_reason']}; checkpoint: {summary['checkpoint']}")
        raise SystemExit(128 + int(summary["signal"]))
    objective = (cfg.get("study") or {}).get("objective")  # +study=optuna: a float for the sweeper
    if objective:
        return float(summary[objective])
    return summary


if __name__ == "__main__":
    reuse_freed_memory()  # glibc keeps freed tensors' memory: fewer page faults, same numbers
    main()
