# logger group: torchrl TensorboardLogger -> <run dir>/<exp_name>/ (needs `pip install tensorboard`)
backend: tensorboard
exp_name: logs
