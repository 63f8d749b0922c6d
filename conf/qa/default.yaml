# Gate thresholds (seed 000 section 8; seed 002 for trajectory quality).
max_camera_drop_fraction: 0.10
max_gap_ms: 300.0
max_clock_uncertainty_ms: 5.0
teleport_mm: 50.0
max_joint_speed_rad_s: 3.0
max_tracking_error_rad: 0.25
max_command_gap_ms: 100.0
