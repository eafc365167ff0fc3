# noise group: NoiseConfig of deepsea_rl/config.py -- sensor noise of Eq. 5 (paper default):
# each observed coordinate gets mu * clip(N(0, 1), -1, 1) per control step.
mu: 0.5  # m
enabled: true
# [R] false (SPEC §2.1): nearest obstacle picked and detected from the noisy coordinates;
# true: picked and detected by true distance, observed through the noise (SPEC §5's reference)
nearest_by_true_distance: false
