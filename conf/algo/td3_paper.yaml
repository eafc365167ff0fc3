# algo=td3_paper: the literal Table 4 of Xue et al. 2025 (SPEC §5) on top of the default pipeline.
#   python train.py algo=td3_paper env=dte algo.nstep=5
# Every [T4] value is restated here, so a change of the project default (conf/algo/td3.yaml, see
# README "Defaults vs Table 4") never moves this preset. [R] keys the paper does not give
# (widths, pipeline, speed settings) are inherited from td3.yaml.
defaults:
  - td3
  - _self_

name: td3_paper
gamma: 0.95  # [T4]
actor_lr: 1.0e-4  # [T4]
critic_lr: 1.0e-4  # [T4]
tau: 0.0005  # [T4]
buffer_size: 32000  # [T4]
batch_size: 512  # [T4]
policy_noise: 0.2  # [T4]
noise_clip: 0.5  # [T4]
exploration_sigma: 0.1  # [T4]
exploration_decay: 0.9  # [T4]
exploration_decay_every: 5000  # [T4]
exploration_sigma_min: 0.0  # [T4] no floor
policy_delay: 2  # [T4]
nstep: 5  # [T4] the paper's best n (it compares 1..6)
critic_layer_norm: false  # plain MLP critics
lr_schedule: constant  # [T4] fixed rates
lr_final_factor: 1.0
schedule_tau: false
