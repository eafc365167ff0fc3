# soil group: SoilParams of deepsea_rl/config.py -- track-soil contact and resistances [R]
# (SPEC §1.3). SI units, angles in degrees. Must equal the dataclass defaults.
cohesion: 4000.0  # Pa, c
friction_angle_deg: 4.0  # deg, phi
shear_modulus: 0.025  # m, K (Janosi-Hanamoto)
rolling_resistance: 0.15  # f_r, x weight
water_density: 1025.0  # kg/m^3
drag_coefficient: 0.8  # C_d
frontal_area: 7.5  # m^2, A_f = W*H
lateral_resistance: 0.12  # mu_l, skid-steer coefficient
speed_eps: 0.05  # m/s, v_eps: regularises slip and sign(v)
yaw_rate_eps: 0.05  # rad/s, omega_eps: regularises sign(omega_z)
random_resistance: true  # Chen's random resistance on/off
random_resistance_max: 0.02  # f_rand ~ U(0, max) per episode (x weight)
random_resistance_noise: 0.005  # std of white noise per control step (x weight)
