name: panda
dof: 7
gripper: panda_gripper
safety:
  max_joint_speed_rad_s: 1.5
  workspace_min_m: [0.25, -0.45, 0.0]
  workspace_max_m: [0.85, 0.45, 0.55]
  force_limit_n: 80.0
