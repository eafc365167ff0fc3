# evaluate.py: the SPEC §6 test protocols on one policy (deepsea_rl/evaluation/).
#   python evaluate.py checkpoint=outputs/<date>/<time>   (a run dir: its best.pt)
#   python evaluate.py policy=straight protocol=straight,s_path,s_tight trials=100 seed=1
defaults:
  - policy: checkpoint  # checkpoint | straight | classical (conf/policy/*.yaml)
  - _self_

checkpoint: null  # training checkpoint or exported actor file, or a run dir (its checkpoints/best.pt, else final/last)
# UNSAFE opt-in: load an old-format checkpoint or a pickled nn.Module with the full pickle loader
# (runs any code the file holds; only for files you trust). Default: weights_only loading
allow_unsafe: false
# re-deploy a checkpoint's actor with a left-right mirror (train.deploy_mirror): null = as saved
# (runs since train.deploy_mirror hold obstacle_free), false = the trained actor without it,
# obstacle_free = mirrored where no obstacle is detected, true = everywhere
deploy_mirror: null
# re-deploy a checkpoint's actor with (true) or without (false) full throttle off obstacles, or
# with the side-balanced one (balanced; the file's bearing band, else [0.1, 0.3] rad)
# (train.deploy_throttle): null = as saved
deploy_throttle: null
protocol: all  # all | straight | s_path | s_tight | obstacles | multidir | repeat; list or comma string
trials: 500  # trials per protocol (per direction for multidir: 8 x trials envs)
seed: 0  # fixes the test set: layouts and env noise (same seed = same layouts for every policy)
device: cpu
threads: 1  # torch CPU threads; 1 is fastest for the env's many small ops on a shared CPU
run_dir: null  # training run dir for the training-curve figure (default: found above checkpoint)
save_rollouts: true  # memory-mapped TensorDicts under rollouts/<protocol>/
figures: true  # PNGs under figures/
progress: true  # tqdm bar per protocol

# EnvConfig overrides (SPEC defaults otherwise), e.g. env.noise.mu=0.2 env.soil.random_resistance=false;
# any other EnvConfig field with a plus: +env.reward.k1=4 +env.robot.xi_low=0.9
env:
  # nearest obstacles observed (beyond SPEC for k > 1): null = the policy's own (a checkpoint's
  # observation width decides it); a number that disagrees with the policy is an error
  observed_obstacles: null
  noise:
    mu: 0.5  # m, sensor noise amplitude (Eq. 5)
    enabled: true
  soil:
    random_resistance: true  # Chen's random resistance

# test-set geometry (EvalSettings fields)
test:
  position_jitter: 1.0  # m, start position jitter of the path and multidir tests
  heading_jitter_deg: 10.0  # deg, start heading jitter
  steps_per_100m: 600  # path-following step budget per 100 m of path
  repeat_runs: 3  # runs of the repeatability layout
  directions_deg: [-135, -90, -45, 0, 45, 90, 135, 180]  # multidir target bearings
  max_batch: 4096  # envs per MiningEnv batch (larger test sets run in chunks)
  # torch.compile the env step: faster on big batches (multidir 6.2 vs 11.8 s) once compiled
  # (~5-60 s per batch size, cached on disk), but not bit-identical to the default eager step
  # (continuous figures move in the 3rd-4th digit; see bench/README.md). false keeps every
  # published figure reproducible bit for bit.
  env_compile: false

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
