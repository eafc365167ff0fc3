# Primary config of train.py (Hydra). Run: python train.py env=dte algo.nstep=5
# Sweep:  python train.py -m env=roe,ope,dte algo.nstep=1,2,3,4,5,6 seed=1,2,3
# Parallel sweep: add hydra/launcher=joblib (hydra.launcher.n_jobs=2).
defaults:
  - env: dte
  - robot: pioneer2
  - soil: default
  - noise: default
  - reward: paper
  - algo: td3
  - logger: csv
  - _self_

seed: 24  # [T4] seeds torch (network init, exploration and target noise), the env, the sampler
resume: null  # checkpoint file or run dir to continue (same overrides as the original run)
# UNSAFE opt-in: resume from an old-format checkpoint with the full pickle loader (runs any code
# the file holds; only for files you trust). Default: weights_only loading, pickled objects refused
allow_unsafe: false

env:
  num_envs: ${algo.num_envs}  # training envs are set by algo.num_envs

train:
  episodes: null  # stop after this many completed episodes (paper: 8000) ...
  # ... or after this many env frames (whichever is set; both: first reached). 600 k, 9 runs:
  # 6.56 vs 7.63 targets per run, all nine on 22 vs 30 %; three of them in one run (the wall time
  # of two 800 k learners x 1.2) no better than two of 800 k (docs/experiments.md)
  frames: 800000
  max_minutes: 57  # wall-clock cap for this process (null = none); the default run fits 1 h
  log_every_frames: 10000  # scalars every this many env frames
  rate_window: 100  # episodes in the success / collision / timeout rate window
  checkpoint_every_minutes: 10  # periodic checkpoints/last.pt (+ actor_<frames>.pt snapshot)
  # ... and/or every this many env frames (null = off); the previous last.pt stays as last.prev.pt
  checkpoint_every_frames: null
  save_buffer: true  # include the replay buffer in full checkpoints (needed for exact resume)
  trajectory_every: 0  # >0: save every k-th episode of env 0 step by step under trajectories/
  export: true  # write actor_exported.pt2 (torch.export) at the end
  progress: true  # tqdm bar
  # the actor validation scores and best.pt / final.pt / actor snapshots / the export hold:
  # online (the trained actor) or target (the TD3 target actor, its Polyak average at rate tau;
  # on the default, 4 seeds: no better than online: docs/experiments.md, checkpoint selection)
  deploy_actor: online
  # the deployed actor (validation, best.pt / final.pt / snapshots / export) made left-right
  # equivariant: obstacle_free = pi(s) = (f(s) + mirror(f(mirror(s)))) / 2 while no obstacle is
  # detected (f: the trained actor, untouched), so a path gets no steering bias to one side;
  # false = f itself, true = everywhere (not applied on top of algo.actor_mirror, whose actor is
  # already equivariant there). 6 seeds, the same best.pt: straight deviation
  # 0.32 -> 0.15 m, better on every seed; s_path mixed (docs/experiments.md)
  deploy_mirror: obstacle_free
  # the deployed actor (as above) at full throttle while no obstacle is detected (training
  # untouched): true = all four track actions raised equally until the largest is 1,
  # a' = a + (1 - max a) (same steering differential, top forward speed); balanced = first each
  # side's two tracks moved to their mean action, fully while the bearing to the target
  # |phi_RT| <= lo, fading to none at hi (deploy_balance_bearing), then that shift; false = off.
  # 8 default runs, same snapshots: targets met 7.75 (balanced) / 6.50 (true) per seed, balanced
  # never fewer; straight >= 0.78 m/s on 7 / 2 seeds (docs/experiments.md, side-balanced throttle)
  deploy_throttle: balanced
  deploy_balance_bearing: [0.1, 0.3]  # [lo, hi] (rad) of deploy_throttle=balanced
  # true: at every validation save both actors as checkpoints/validation/<frames>_{online,target}.pt
  # (actor-only; each loads in evaluate.py), to compare them or re-select a checkpoint later
  validation_snapshots: false
  # >1: train this many independent runs side by side (member i: seed + 1000 i, a process each
  # under members/<i>/) and keep one (population_rank): its best.pt / final.pt / export are
  # copied into this run dir (deepsea_rl/population.py).
  # auto: 2 for a single `python train.py` run on >= 2 CPU cores (one learner per core, the same
  # wall time; 10 seeds: targets met 8.10 vs 7.70 per seed, docs/experiments.md), 1 for
  # each job of a -m sweep and for train() called from Python; resume=<dir>: its member count.
  # 1: one learner, the plain run of `seed`
  population: auto
  # members at once (null: all of them, sharing the cores: three runs of length T take ~1.5 T on
  # two cores, against 2 T two at a time)
  population_jobs: null
  # which member to keep: targets = most of the nine acceptance targets
  # (deepsea_rl/evaluation/targets.py) met by its best.pt on evaluate.py's protocols at
  # population_rank_seed (not the test seed 0), ties to the validation score (25-53 s per member
  # at 500 trials); validation = the highest validation score. 17 runs: Spearman with the test
  # set's targets met 0.84 (targets) vs 0.46 (validation) (docs/experiments.md, "Ranking the
  # members on a held-out suite")
  population_rank: targets
  population_rank_trials: 500  # trials per protocol of the ranking suite (x 8 for multidir)
  population_rank_seed: 1000003  # evaluation seed of the ranking suite (0, the test set, refused)
  # validation: the deterministic actor on a fixed set (seeds no test protocol uses), one batch
  validate_every_frames: 100000  # run it every this many env frames (null or 0 = off)
  validation:  # rows of each group in the validation batch (see deepsea_rl/validation.py)
    # 384 obstacle layouts each: +40 % validation time over 96 (one batch: the cost is mostly per
    # step), and best.pt met more targets on 2 of 4 seeds, none fewer (docs/experiments.md)
    roe: 384
    ope: 384
    straight: 16
    s_path: 16
    seed: 1000003  # seeds the validation layouts and noise (namespace apart from evaluate.py's)
    # best.pt score: mean success - mean collision + 0.1 x path speed - w x path deviation (m);
    # 0.1 (4 seeds): same best.pt on 3, on the 4th straight 0.965 -> 0.119 m, s_path
    # 0.939 -> 0.188 m, 0.07 m/s slower (docs/experiments.md, checkpoint selection)
    deviation_weight: 0.1

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    # job number + its overrides, cut to 120 characters (file names have a 255 limit)
    subdir: ${hydra.job.num}_${deepsea_trunc:${hydra.job.override_dirname},120}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [resume, allow_unsafe, train.progress, hydra.launcher.n_jobs]
