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
# Trajectory quality of the measured TCP path at the joint_state rate (seed 002 Sec. V-C: local straightness
# >= 0.80 over 0.25 s, high-frequency RMS < 1 mm). Clean default run (12 episodes, op_alice/op_bob/op_carol
# with 0.3/0.6/0.9 mm tremor): straightness 0.959-0.990 (margin 0.16), RMS 0.07-0.21 mm (4.8x below the
# limit, ordered by tremor); tiny run (speed 1.4): 0.965-0.979 and 0.11-0.18 mm.
straightness_window_s: 0.25
straightness_min_chord_mm: 5.0     # a window moving less is a hold: its chord is noise, not motion
min_straightness: 0.80
# Above the band of voluntary reaching (up to ~2-3 Hz), where tremor (4-12 Hz) and controller oscillation
# live; at 2 Hz fast clean reaches already reach 0.7 mm (tiny run) and the measure tracks speed, not tremor.
high_frequency_cutoff_hz: 3.0
max_high_frequency_rms_mm: 1.0
# Gripper (clean default run: widths 18.0-80.05 mm of the Panda's 80, every command followed within 0.1 s).
gripper_width_tolerance_mm: 2.0    # beyond [0, max width] by more than this is a sensor or unit defect
gripper_follow_budget_s: 1.0       # a close/open the width has not followed by this stroke in this time: stuck
gripper_min_stroke_mm: 5.0
gripper_chatter_window_s: 2.0      # more commanded closes/opens than this inside the window: chattering
gripper_chatter_max_edges: 3       # close-open-close (a regrasp) is still a demonstration
# Shadow replay: the sent TCP path's jump at a mode, clutch or authority transition beyond its local step
# (clean default run: at most 3.3 mm at a transition, 4.0 mm at any command).
max_transition_jump_mm: 10.0
