# @package _global_
# One injected defect per class, each on its own episode of the plan (seed 002: >50 mm teleports and a
# constant ~333 ms encoder delay; seed 003: a permuted 6D/quaternion flatten order). Three episodes per
# cell give 18 episodes: 14 carry one fault each. The third block's scene-camera mount is loose (calibration
# drift within a block): its closing probe fails and the episodes after the estimated crossing are
# quarantined. The default run is the quiet case. A truncated video is not in this plan: ingest refuses a
# truncated raw file outright (tests/stages/test_ingest.py).
# The permutation swaps y and z of tcp_quat: the arm points down at 45 deg yaw, q ~ (0, .707, .707, 0),
# so swapping x and y would inject nothing.
# What was injected where is written to data/capture_truth/<episode>.json ("injections").
capture:
  episodes_per_cell: 3
  calibration:
    mount:
      loose_blocks: [{block: 2, drift_mm_per_min: 0.6, drift_deg_per_min: 0.06}]
  faults:
    - {kind: teleport, episode: 0, stream: joint_state, field: position, channel: 0, offset: 0.3, at_s: 6.0}
    - {kind: unit_error, episode: 1, stream: joint_state, field: position, scale: 57.29578, at_s: 4.0, duration_s: 1.0}
    - {kind: sign_flip, episode: 2, stream: teleop.raw, field: axes, channel: 1, at_s: 3.0}
    - {kind: channel_permutation, episode: 3, stream: action.mapped, field: tcp_quat, channels: [0, 1, 3, 2], at_s: 0.0}
    - {kind: frozen, episode: 4, stream: gripper_state, field: width, at_s: 5.0, duration_s: 2.0}
    - {kind: nan, episode: 5, stream: force, field: wrench, at_s: 7.0, duration_s: 0.2}
    - {kind: timestamp_duplicate, episode: 6, stream: joint_state, at_s: 8.0, duration_s: 0.1}
    - {kind: missing_modality, episode: 7, stream: camera.scene}
    - {kind: clock_offset, episode: 8, stream: camera.scene, shift_s: 0.333}
    - {kind: clock_jump, episode: 9, stream: joint_state, at_s: 6.0, shift_s: 0.25}
    - {kind: frame_drop, episode: 10, stream: camera.wrist, at_s: 4.0, duration_s: 0.6}
    - {kind: reorder, episode: 11, stream: action.sent, at_s: 3.0, duration_s: 0.5}
    - {kind: velocity_spike, episode: 12, stream: joint_state, field: position, channel: 1, offset: 0.2, at_s: 5.0, duration_s: 1.0}
    - {kind: inf, episode: 13, stream: action.sent, field: gripper_target, at_s: 2.0, duration_s: 0.1}
