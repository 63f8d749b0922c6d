# Gate thresholds (seed 000 section 8; seed 002 for trajectory quality).
max_camera_drop_fraction: 0.10
max_gap_ms: 300.0
max_clock_uncertainty_ms: 5.0
teleport_mm: 50.0
max_joint_speed_rad_s: 3.0
max_tracking_error_rad: 0.25
max_command_gap_ms: 100.0
mapping_replay_tol_mm: 0.01        # device replay through the mapper vs action.mapped (clean: ~1e-7 mm)
mapping_replay_tol_deg: 0.01
mapping_replay_settle_s: 0.5       # rows right after a mapper restart are not compared
ik_consistency_tol_mm: 1.0         # FK(action.mapped.joint_target) vs its target (IK stops at 0.2 mm / 0.11 deg)
ik_consistency_tol_deg: 0.5
frozen_min_samples: 5              # identical consecutive samples of a noisy sensor that make it frozen
frozen_min_s: 0.3
max_command_age_ms: 40.0           # interface replay: a command older than this at the controller is stale
watchdog_tolerance_ms: 100.0      # a watchdog event belongs to a run of missed deadlines within this
