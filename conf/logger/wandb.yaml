# logger group: torchrl WandbLogger; offline by default (logger.mode=online to sync), files under
# <run dir>/wandb. Each run (also each multirun job) is its own wandb run, finished at its end.
backend: wandb
exp_name: logs
project: deepsea_rl
entity: null
group: null  # e.g. logger.group=nstep_sweep to group multirun jobs
tags: []
mode: offline  # offline | online | disabled
