# env group: EnvConfig top-level fields of deepsea_rl/config.py.
# Scenario DTE: dual-task environment (each episode is ROE or OPE, scenarios.ope_probability).
# Must match the dataclass defaults except `scenario` (tests/test_env_config.py checks).
scenario: dte  # one of free, roe, ope, dte
num_envs: 64  # parallel episodes in one MiningEnv batch
max_steps: 600  # control steps (0.5 s each) before timeout (Eq. 15 case 1)
timeout_is_terminal: true  # paper default (Eq. 18); false = truncation, bootstrapped
waypoint_pass_switch: true  # [R] paths: a passed waypoint counts as reached (LOS rule); false = SPEC §6 literal
path_goal_distance: false  # [R] true: a path's D_RT is observed along the path to the goal (SPEC §2.2 literal: false)
observed_obstacles: 1  # [R] nearest obstacles in the observation: 1 = SPEC §2.3 (12 values); 2 adds the 2nd nearest (14)
detection_radius: 30.0  # m, only obstacles closer than this are observed
scenarios:  # ScenarioConfig (SPEC §4); angles in degrees, distances in m
  target_distance: 100.0  # m, target 100 m from the origin
  start_radius: 5.0  # m, start uniform in a disc around the origin [R]
  start_heading_deg: [0.0, 180.0]
  target_angle_deg: [0.0, 180.0]
  num_obstacles: 3  # [R]
  obstacle_radius: [2.0, 15.0]  # m
  obstacle_angle_deg: [0.0, 180.0]
  obstacle_margin: 15.0  # m, rho_O ~ U(R_O + margin, D_T - R_O - margin) [R]
  endpoint_clearance: 5.0  # m, extra surface clearance beyond R_eff + D_safe [R]
  ope_probability: 0.5  # DTE only: chance an episode is OPE [R]
  max_resample: 64  # rejection-sampling rounds before giving up (raises)
  ope_from_origin: false  # [R] true: Eq. 16 from the origin (the SPEC §5 reference); false: from the start (always blocks)
