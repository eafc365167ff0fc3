# reward group: RewardConfig of deepsea_rl/config.py -- weights and constants of Eqs. 11-15
# (SPEC §3, the paper's values). Must equal the dataclass defaults (tests/test_env_config.py).
k1: 5.0  # heading reward sharpness (Eq. 11)
k2: 2.0  # speed reward slope (Eq. 13)
v_min: 0.5  # m/s, speed below which r_V = -1
slip_limit: 0.5  # slip above which r_Slip = -1 (Eq. 14)
eps1: 2.0  # weight of r_TF
eps2: 1.0  # weight of r_V
eps3: 3.0  # weight of r_OA
eps4: 1.0  # weight of r_Slip
timeout_reward: -5.0
goal_reward: 60.0
collision_reward: -120.0
goal_radius: 3.0  # m, L/2
