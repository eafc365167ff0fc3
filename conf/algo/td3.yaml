# algo group: TD3 + Dynamic Multi-Step Update (SPEC §5, Table 4) and the training pipeline.
# Table 4 values are marked [T4]; [R] = reconstructed / ours; [D] = the project default differs
# from Table 4 on measurements (docs/experiments.md; README "Defaults vs Table 4"). The literal
# Table 4 is the preset algo=td3_paper.
name: td3
# [D] discount (Table 4: 0.95, a horizon of ~8 m at 0.8 m/s; obstacles need more). 0.98 over 8
# seeds: more precise paths (s_path 0.26 vs 0.41 m), slower (0.759 vs 0.771 m/s), 2.7 vs 1.8 %
# collisions, 5.5 vs 6.75 targets; 0.97 loses obstacles (docs/experiments.md, "The discount at the goal")
gamma: 0.99
# [D] learning rates and Polyak rate at the start of the run (Table 4: 1e-4, 1e-4, 5e-4, fixed);
# they decay along lr_schedule below to 0.1x, i.e. to 3e-5 and 5e-4 at the end
actor_lr: 3.0e-4
critic_lr: 3.0e-4
tau: 0.005
# [T4] replay capacity (n-step transitions; ~1.5 episodes per env at 64 envs). 200 000, 8 seeds:
# fewer collisions on 4 of 8 seeds, s_tight on seed 4, but seed 3 stalls at obstacles (89 %); targets
# met 7.62 vs 7.75, not adopted (docs/experiments.md, "A larger replay buffer")
buffer_size: 32000
batch_size: 512  # [T4]
policy_noise: 0.2  # [T4] target policy smoothing sigma1 (0.1 / 0.3, 2 seeds: 7.0 / 7.5 vs 8.5 targets, more collisions)
noise_clip: 0.5  # [T4] clip c of the smoothing noise
exploration_sigma: 0.1  # [T4] sigma2; decays as sigma2 * decay^(t / decay_every), t = env frames
exploration_decay: 0.9  # [T4]
exploration_decay_every: 5000  # [T4] env frames
exploration_sigma_min: 0.05  # [D] floor of the decayed sigma (Table 4: none, below 0.01 after ~110 k frames)
# [R] per-env noise levels (FastTD3-style): null = every env gets sigma; [lo, hi] = env i of N gets
# sigma * (lo + (hi - lo) * i / (N - 1)), fixed for the run (docs/experiments.md). Seeds 7, 6,
# 3, 4, targets met (default: 5.5): [0.2, 6] 5.5 (faster on 7, 6, slower on 3, 4, collisions 3.7
# vs 2.2 %); [0.5, 3] 5.5 (slower, 0.711 vs 0.736 m/s straight, obstacles 96.0 vs 97.2 %)
exploration_env_scales: null
# [R] where the levels apply: all = every step; obstacle_free = only while no obstacle is detected
# (rows that see one explore with sigma). [0.2, 6] obstacle_free, seeds 7, 6, 3, 4: slower than
# the default on every seed (0.686 vs 0.736 m/s), targets met 5.0 vs 5.5 (docs/experiments.md)
exploration_env_scales_scope: all
policy_delay: 2  # [T4] actor + target update every 2nd critic update
nstep: 5  # [T4] n of the n-step (DMSU) target; the paper compares 1..6, 5 is its best
loss_function: l2  # critic loss (l2 = MSE, smooth_l1, l1)
actor_hidden: [128, 128]  # [R] hidden widths (not given; 256: 2.3x the time per frame, not better at 800 k, 3 seeds)
critic_hidden: [128, 128]  # [R]
critic_layer_norm: true  # [D] LayerNorm after each hidden layer of both critics (not in the paper)
actor_tie_sides: false  # [R] one actor output per side, copied to both its tracks (1 seed: fewer
# collisions, tighter paths, slightly lower completion; docs/experiments.md)
# [R] left-right equivariant actor, pi(mirror(s)) = mirror(pi(s)): true = everywhere (straight-path
# deviation 0.12-0.16 m against 0.17-0.59 m, but stalls at obstacles on 2 of 3 seeds),
# obstacle_free = only while no obstacle is detected (mixed: 1 of 3 seeds poor at obstacles);
# 3 seeds each, docs/experiments.md
actor_mirror: false
# [R] probability that a sampled transition is replaced by its left-right mirror image (data
# augmentation: the physics, sensors and reward are mirror-symmetric; the actor stays free).
# 0.5, 2 seeds: one seed stalls at obstacles (46 %); with scope obstacle_free (+ target actor),
# 3 seeds: faster on every seed (+0.03-0.05 m/s), obstacles worse on 2 (docs/experiments.md)
mirror_augment: 0.0
# [R] which sampled rows may be mirrored: all, or obstacle_free (only where no obstacle is detected:
# a symmetric critic gives the actor no gradient to pick a side at an obstacle dead ahead)
mirror_augment_scope: all
# [R] the same with the front and rear track of each side swapped (also an exact symmetry).
# 0.5, 6 seeds: more precise paths (s_path 0.27 vs 0.34 m), no faster on average (0.751 vs
# 0.762 m/s), obstacles 96.3 vs 97.7 %; not adopted (docs/experiments.md)
track_swap_augment: 0.0
# [R] prioritized experience replay (Schaul et al. 2016; TorchRL's PrioritizedSampler): a stored
# transition is sampled with probability ~ (|delta| + 1e-8)^per_alpha, delta = max_i |Q_i - y| of
# its last update, and its losses weighted by (p_i / p_min)^-beta, beta linear from per_beta to
# per_beta_final over train.frames. 0 = uniform replay (Table 4). Works with either
# update_impl; each update samples its own batch (sample_chunk is not used). 0.6, 2 seeds: 5.5 vs 8.5
# targets met, more stalls at obstacles, slower (docs/experiments.md); not adopted
per_alpha: 0.0
per_beta: 0.4
per_beta_final: 1.0
# pipeline [R]
num_envs: 64  # parallel envs of the batched MiningEnv (env.num_envs follows this value)
steps_per_batch: 8  # batched env steps per collector batch: frames_per_batch = num_envs * this
updates_per_frame: 0.25  # TD3 updates per collected env frame (0.25 = 16 per batched step of 64)
# 0.5 on 400 k frames (1 seed) worse; 0.125 on 1.6 M frames (same updates, 6 seeds): 7.67 vs 7.83
# targets, multidir better on the 5 seeds that learn obstacles, 1 seed never learns them; 0.1875 on
# 1.07 M frames (6 seeds): 8.17 vs 7.83, all nine on 2 of 6 either way (docs/experiments.md)
warmup_frames: 10000  # uniform random actions in [-1, 1] and no updates for this many frames
sample_chunk: 64  # updates whose batches are drawn from the buffer in one sample call
# speed [R]
device: cpu  # cpu | cuda | cuda:N
num_threads: 1  # torch.set_num_threads; 2: 1.31-1.48x for one run alone with OMP_WAIT_POLICY=ACTIVE, ~1x otherwise; keep 1 when runs share the cores (README)
matmul_precision: highest  # float32 matmuls; medium = bf16 on AMX CPUs (1.5x faster at 256 wide)
fused_adam: true  # single-kernel Adam
# torch.compile the env step (MiningEnv compile_step): auto = after 1000 eager env steps (short
# runs and tests stay eager), true = from the first step, false = never; 5.1-5.9x faster at 64 envs
env_compile_step: auto
update_impl: fast  # fast: deepsea_rl.fast_td3 (TD3Loss maths, bit-identical, faster); torchrl: TD3Loss calls
compile: false  # torch.compile the update (true or a dict of kwargs); 1.2-2x SLOWER on this CPU
# [D] schedule of the learning rates over train.frames: constant (Table 4), linear or cosine from
# the rates above to lr_final_factor times them; schedule_tau: the Polyak rate tau follows it.
# cosine 3e-4 -> 3e-5 with tau, 4 seeds against fixed 1e-4: obstacles learnt by 100 k frames on
# every seed, obstacles 97.5 vs 96.2 %, multidir 97.4 vs 95.2 %, straight 0.755 vs 0.703 m/s,
# path deviation worse (straight 0.31 vs 0.16 m); 6 seeds in README Status; docs/experiments.md
lr_schedule: cosine
lr_final_factor: 0.1
schedule_tau: true
