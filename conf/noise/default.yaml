# noise group: NoiseConfig of deepsea_rl/config.py -- sensor noise of Eq. 5 (paper default):
# each observed coordinate gets mu * clip(N(0, 1), -1, 1) per control step.
mu: 0.5  # m
enabled: true
