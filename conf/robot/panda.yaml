name: panda
dof: 7
gripper: panda_gripper
safety:
  velocity_scale: 1.0
  workspace_min_m: [0.20, -0.45, 0.02]
  workspace_max_m: [0.80, 0.45, 0.60]
  force_limit_n: 60.0
