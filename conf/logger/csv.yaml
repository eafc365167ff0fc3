# logger group: torchrl CSVLogger -> <run dir>/<exp_name>/scalars/<metric>.csv (lines "step,value")
backend: csv
exp_name: logs  # sub-folder of the run dir
