# policy group: classical baseline (deepsea_rl/baselines/classical.py, docs/classical_baseline.md):
# line-of-sight PD heading law + dynamic-window search over heading set-points, on the same
# 12-value noisy observation as the DRL actor (fair). Every key but `name` is a ClassicalGains
# field; omitted fields keep their defaults. Tuned by bench/tune_classical.py on training layouts
# only (sample_layouts seeds 1000-1003; evaluation uses seed 0, tests 3000+).
name: classical  # classical | classical_privileged (true state, diagnostic only)
# PD heading law -> side differential s (action units; 2 = inner side stopped)
heading_kp: 3.0  # per rad of heading error (stage A grid: 3 / 4.5 / 6 / 8)
heading_kd: 0.0  # per rad/s of yaw rate (stage A grid: 0 / 4)
gain_distance: 20.0  # m; k_p x clip(D_RT / 20, 0.25, 1): damps the bearing noise near a target
min_gain_fraction: 0.25
max_differential: 2.0
cruise: 1.0  # outer-side command (full speed)
# obstacle model: disc of this radius tangent at the observed nearest surface point
assumed_radius: 15.0  # m (largest obstacle radius: contains any real obstacle there)
# dynamic-window search (stage B random search + refine)
safety_margin: 4.0  # m of surface clearance kept beyond R_eff in the rollouts
horizon_s: 10.0  # s, rollout length
clearance_weight: 2.0  # cost per m^2 of clearance shortfall
turn_weight: 1.0  # cost per rad of set-point offset from the target bearing
hysteresis_weight: 3.0  # cost of reversing the current turn (per rad x 0.1 rad/s of yaw rate)
side_bias: 0.0
memory_slots: 0  # stateless (an obstacle memory did not help, see the docs)
