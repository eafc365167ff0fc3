# noise group: NoiseConfig of deepsea_rl/config.py -- sensor noise switched off (exact
# observations). mu keeps its default so `noise=none noise.enabled=true` equals `noise=default`.
mu: 0.5  # m (unused while enabled is false)
enabled: false
nearest_by_true_distance: false  # see noise/default.yaml
