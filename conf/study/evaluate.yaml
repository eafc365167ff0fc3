# @package _global_
# Study mode of train.py (deepsea_rl/study): `+study=evaluate` evaluates every job on the test set
# as it ends (metrics.json in the job dir) and, in a multirun, aggregates the sweep at the end
# (claims table <sweep dir>/study/study.md). See README "Studies".
#   python train.py -m +study=evaluate env=roe,ope,dte algo.nstep=1,5 seed=1,2,3
#   python train.py -m +study=evaluate study.evaluate.trials=100 algo.nstep=1,5 seed=1,2
study:
  evaluate:  # evaluate.py options (conf/evaluate.yaml) for each finished job
    protocol: all  # list or comma string of straight, s_path, s_tight, obstacles, multidir, repeat
    trials: 500  # trials per protocol (per direction for multidir): the full test set
    seed: 0  # test-set seed: the same layouts for every job
    checkpoint: best  # best (validation best.pt; final.pt without it, as evaluate.py on a run dir) | final | last | path in job
    save_rollouts: false  # rollouts/<protocol>/ TensorDicts (tens of MB per job)
    figures: true
    progress: false
    device: cpu
    threads: 1
    env: null  # evaluate.yaml `env:` overrides, e.g. {noise: {mu: 0.2}}
    test: null  # evaluate.yaml `test:` overrides
    out: eval  # evaluate.py outputs under the job dir (metrics.json is also copied to the job dir)
  aggregate:  # at the end of a multirun (python -m deepsea_rl.study aggregate does the same)
    enabled: true
    claims: null  # claims YAML (null: conf/study/claims.yaml)
    out: null  # null: <sweep dir>/study
    reps: 2000  # bootstrap resamples
    seed: 0
    figures: true

hydra:
  callbacks:
    study:
      _target_: deepsea_rl.study.callbacks.StudyCallback
