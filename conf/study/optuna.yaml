# @package _global_
# Optuna search (hydra-optuna-sweeper, TPE) over pipeline knobs the paper leaves open ([R] in
# conf/algo/td3.yaml) plus tau and gamma around their Table 4 values as a sensitivity check.
# Needs `pip install hydra-optuna-sweeper` (optuna 2.10; not in the extras). Run:
#   python train.py -m +study=optuna                                   # 20 trials, one by one
#   python train.py -m +study=optuna hydra.sweeper.n_trials=40 hydra.sweeper.n_jobs=2 \
#       hydra/launcher=joblib hydra.launcher.n_jobs=2
# Objective: train.py returns summary.json's `study.objective` as a float to the sweeper. The
# default is the validation score of the best checkpoint (best_score: validation layouts seeded
# apart from evaluate.py's test set, so the test set stays untouched for the study afterwards).
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe

study:
  objective: best_score  # a summary.json key (e.g. train/success_rate)

hydra:
  sweeper:
    direction: maximize
    study_name: deepsea_td3
    storage: null  # in memory; sqlite:///optuna.db keeps the trials (needs SQLAlchemy < 2)
    n_trials: 20
    n_jobs: 1  # trials per batch handed to the launcher
    sampler:
      seed: 0
    params:
      algo.critic_hidden: choice([128,128], [256,256], [400,300])
      algo.exploration_sigma_min: interval(0.0, 0.05)
      algo.tau: tag(log, interval(0.0002, 0.005))  # Table 4: 0.0005
      algo.gamma: choice(0.95, 0.97, 0.98, 0.99)  # Table 4: 0.95
