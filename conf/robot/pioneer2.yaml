# robot group: RobotParams of deepsea_rl/config.py -- Pioneer II geometry and mass
# (SPEC §1, Table 3). SI units. Must equal the dataclass defaults (tests/test_env_config.py).
mass: 7000.0  # kg, underwater mass, normal load m*g
yaw_inertia: 34096.0  # kg m^2
track_gauge: 1.88  # m, B: centre distance between left and right tracks
length: 6.0  # m, L
width: 3.0  # m, W
height: 2.5  # m, H
track_length: 1.65  # m, l: ground length of one track
track_gap: 0.37  # m, d: gap between the two tracks of one side
track_width: 0.55  # m, b
wheel_radius: 0.31  # m, r
wheel_speed_max: 2.8274  # rad/s, omega_max
effective_radius: 3.355  # m, R_eff = half body diagonal
safety_distance: 3.0  # m, D_safe
gravity: 9.81  # m/s^2
control_dt: 0.5  # s, T_c: one control step
substeps: 10  # physics substeps per control step (dt = 0.05 s)
xi_low: 0.8  # track response gain xi ~ U(xi_low, xi_high) (Eq. 1)
xi_high: 1.0
