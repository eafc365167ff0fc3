# logger group: no scalar logging (checkpoints, episodes/ and summary.json are still written)
backend: none
exp_name: logs
