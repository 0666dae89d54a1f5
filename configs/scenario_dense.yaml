# The dense scenario (issue 24): the paper's world, obstacles and robot, with every start at
# least 8 m from its goal. Chosen by non-learned controllers only, on calibration seeds
# (results/calibration/README.md): the setting with the highest privileged-avoider success
# among those where blind PID succeeds at most 30 % (PID 28 %, avoider 72 % on 50 calibration
# tasks). Its obstacle density is the paper's: long trips, not more obstacles, are what the rule
# chose. Use: --config configs/scenario_dense.yaml (any command that takes --config).
scenario:
  n_obstacles: 20
  n_obstacles_consider_robot: 12
  min_start_goal_distance_m: 8.0
