robot:
  name: panda
  dof: 7
  gripper: panda_gripper
  safety:
    velocity_scale: 1.0
    workspace_min_m:
    - 0.2
    - -0.45
    - 0.02
    workspace_max_m:
    - 0.8
    - 0.45
    - 0.6
    force_limit_n: 60.0
task:
  card_version: peg_insertion@1.0.0
  instruction: Pick up the peg and insert it into the hole of the fixture.
  object_family: peg
  object_instances:
    peg_square_20:
      shape: square
      size_mm: 20.0
      height_mm: 60.0
      mass_kg: 0.05
      rgba:
      - 0.85
      - 0.3
      - 0.2
      - 1.0
    peg_round_18:
      shape: round
      size_mm: 18.0
      height_mm: 60.0
      mass_kg: 0.04
      rgba:
      - 0.2
      - 0.45
      - 0.85
      - 1.0
  fixture_version: hole_fixture@1
  hole_clearance_mm: 2.5
  success:
    min_depth_mm: 15.0
    max_lateral_mm: 5.0
    max_tilt_deg: 10.0
  allowed_contact:
  - finger-peg
  - peg-fixture
  - peg-table
  termination:
    max_duration_s: 25.0
    rule: peg released inside the hole, or max_duration_s elapsed
  initial_state_bins:
    centre: 0
    plus_x: 1
    minus_x: 2
    plus_y: 3
    minus_y: 4
capture:
  camera_regime:
    name: healthy
    drop_probability: 0.026
    transport_ms: 30.0
    transport_jitter_ms: 3.0
    exposure_ms: 8.0
    burst_probability: 0.0
    burst_max_frames: 1
    reorder_probability: 0.0
    duplicate_probability: 0.0
    decode_ms: 4.0
    decode_jitter_ms: 1.0
  seed: 7
  session_id: session_001
  scene_ids:
  - cell_a
  - cell_b
  roster:
  - op_alice
  - op_bob
  - op_carol
  operators:
    op_alice:
      speed_scale: 1.0
      tremor_mm: 0.3
      overshoot_mm: 3.0
      hesitation_s: 0.3
    op_bob:
      speed_scale: 1.25
      tremor_mm: 0.6
      overshoot_mm: 6.0
      hesitation_s: 0.6
      perception_noise_mm: 0.6
    op_carol:
      speed_scale: 0.85
      tremor_mm: 0.9
      overshoot_mm: 4.0
      hesitation_s: 0.9
      perception_noise_mm: 0.8
      reclutch_in_transport: false
  object_instances:
  - peg_square_20
  - peg_round_18
  initial_state_bins:
  - centre
  episodes_per_cell: 1
  rates_hz:
    device: 100
    control: 50
    joint_state: 100
    gripper: 10
    force: 100
    camera: 20
  image:
    width: 96
    height: 96
  clocks:
    device:
      offset_s: 0.0125
      drift_ppm: 30.0
      probe_sigma_s: 0.0004
    controller:
      offset_s: -0.0031
      drift_ppm: 5.0
      probe_sigma_s: 0.0001
    gripper:
      offset_s: 0.0042
      drift_ppm: 10.0
      probe_sigma_s: 0.0005
    ft_sensor:
      offset_s: 0.0017
      drift_ppm: 8.0
      probe_sigma_s: 0.0002
    camera_wrist:
      offset_s: 0.021
      drift_ppm: 15.0
      probe_sigma_s: 0.0008
    camera_scene:
      offset_s: -0.015
      drift_ppm: 15.0
      probe_sigma_s: 0.0008
  transport_ms:
    device: 2.0
    joint_state: 1.0
    gripper: 5.0
    force: 1.5
  calibration:
    board:
      inner_corners:
      - 7
      - 4
      square_m: 0.03
    board_views: 24
    fixture:
      fixture_id: board_stand_a
      version: stand-v1
      centre_m:
      - 0.2
      - 0.0
      - 0.06
      tilt_deg: 20.0
    fixture_views: 3
    hand_eye_views: 18
    probe_views: 3
    wrist_probe_views: 3
    capture_scale: 5
    pixel_noise: 1.0
    mount:
      offset_mm: 3.0
      offset_deg: 0.3
      drift_mm_per_min: 0.02
      drift_deg_per_min: 0.002
      loose_blocks: []
    wrist_mount:
      offset_mm: 1.0
      offset_deg: 0.15
      drift_mm_per_min: 0.01
      drift_deg_per_min: 0.001
      loose_blocks: []
  bounded_first_block:
    enabled: true
    workspace_min_m:
    - 0.3
    - -0.3
    - 0.02
    workspace_max_m:
    - 0.7
    - 0.3
    - 0.45
    velocity_scale: 0.5
  label_disagreement_rate: 0.0
  scenarios: []
  faults: []
ingest:
  max_seq_gap_fraction: 0.5
calibrate:
  min_views: 6
  fix_aspect_ratio: true
  distortion: k1k2
  ransac_max_error_px: 4.0
  hand_eye_method: park
  hand_eye_min_views: 6
  probe:
    max_reprojection_px: 1.0
    max_translation_mm: 1.0
    max_rotation_deg: 0.1
  wrist_probe:
    max_reprojection_px: 1.0
    max_translation_mm: 1.0
    max_rotation_deg: 0.1
  operator: calibration_owner
align:
  master: camera.wrist
  gripper_method: hold
  transport_bound_ms: 10.0
  streams:
    camera.scene:
      max_age_ms: 120.0
      stale_age_ms: 60.0
    joint_state:
      max_age_ms: 40.0
      stale_age_ms: 20.0
      detect_frozen: true
    gripper_state:
      max_age_ms: 250.0
      stale_age_ms: 150.0
      detect_frozen: true
    force:
      max_age_ms: 40.0
      stale_age_ms: 20.0
      detect_frozen: true
    action.sent:
      max_age_ms: 60.0
      stale_age_ms: 40.0
    action.mapped:
      max_age_ms: 60.0
      stale_age_ms: 40.0
    teleop.raw:
      max_age_ms: 40.0
      stale_age_ms: 20.0
      detect_frozen: true
  clock_steps:
    detect: true
    correct: true
    min_step_fraction: 0.25
    noise_factor: 8.0
    persist_samples: 5
  clock_sync:
    enabled: true
    reference: action.sent
    search_window_ms: 600.0
    min_correlation: 0.6
    max_sigma_ms: 40.0
    significance_z: 3.0
    grid_ms: 4.0
    jackknife_blocks: 8
    pairs:
    - stream:
        name: teleop.raw
        signal: speed
        column: axes
        channels:
        - 0
        - 1
        - 2
        gate: clutch
      partner:
        name: action.mapped
        signal: speed
        column: tcp_pos
      lag_ms: -14.0
      lag_tolerance_ms: 5.0
    - stream:
        name: joint_state
        signal: tcp_speed
      partner:
        name: action.sent
        signal: speed
        column: joint_target
      lag_ms: 82.0
      lag_tolerance_ms: 30.0
      refine:
        stream:
          name: joint_state
          signal: speed
          column: effort
        partner:
          name: action.sent
          signal: speed
          column: joint_target
        lag_ms: 57.0
        lag_tolerance_ms: 3.0
        window_ms: 50.0
    - stream:
        name: gripper_state
        signal: speed
        column: width
      partner:
        name: action.sent
        signal: speed
        column: gripper_target
      lag_ms: 92.0
      lag_tolerance_ms: 15.0
    - stream:
        name: force
        signal: speed
        column: wrench
      partner:
        name: joint_state
        signal: speed
        column: effort
      lag_ms: 1.0
      lag_tolerance_ms: 2.0
      min_correlation: 0.4
    - stream:
        name: camera.scene
        signal: image_motion
      partner:
        name: joint_state
        signal: tcp_speed
    - stream:
        name: camera.wrist
        signal: image_motion
        image_rows:
        - 0.0
        - 0.6
      partner:
        name: joint_state
        signal: tcp_speed
  imported:
    max_age_periods: 1.5
    stale_age_periods: 0.75
qa:
  max_camera_drop_fraction: 0.1
  max_gap_ms: 300.0
  max_clock_uncertainty_ms: 5.0
  teleport_mm: 50.0
  max_joint_speed_rad_s: 3.0
  max_tracking_error_rad: 0.25
  max_command_gap_ms: 100.0
  mapping_replay_tol_mm: 0.01
  mapping_replay_tol_deg: 0.01
  mapping_replay_settle_s: 0.5
  ik_consistency_tol_mm: 1.0
  ik_consistency_tol_deg: 0.5
  frozen_min_samples: 5
  frozen_min_s: 0.3
  max_command_age_ms: 40.0
  watchdog_tolerance_ms: 100.0
  straightness_window_s: 0.25
  straightness_min_chord_mm: 5.0
  min_straightness: 0.8
  high_frequency_cutoff_hz: 3.0
  max_high_frequency_rms_mm: 1.0
  gripper_width_tolerance_mm: 2.0
  gripper_follow_budget_s: 1.0
  gripper_min_stroke_mm: 5.0
  gripper_chatter_window_s: 2.0
  gripper_chatter_max_edges: 3
  max_transition_jump_mm: 10.0
split:
  splits:
    split_in_domain:
      holdout_unit: episode
      test_fraction: 0.25
    split_new_object:
      holdout_unit: object_instance
      test_fraction: 0.5
    split_new_operator:
      holdout_unit: operator_id
      test_fraction: 0.33
    split_new_scene:
      holdout_unit: scene_id
      test_fraction: 0.5
      forbid:
      - calibration_epoch
    split_new_epoch:
      holdout_unit: calibration_epoch
      test_fraction: 0.33
  seed: 13
  reads:
  - camera.scene
  - camera.wrist
  - joint_state
  - gripper_state
  - action.sent
  coverage:
    dimensions:
    - object_instance
    - initial_state_bin
    - scene_id
    - operator_id
    - calibration_epoch
    - outcome
    plan:
      object_instance:
      - peg_square_20
      - peg_round_18
      initial_state_bin:
      - centre
      scene_id:
      - cell_a
      - cell_b
      operator_id:
      - op_alice
      - op_bob
      - op_carol
    outcomes:
    - unassisted_success
    - assisted_success
    - failure
convert:
  repo_id: demogate/peg_insertion
  version: 1.0.0
  parent_version: null
  video_codec: libx264
  episodes_per_shard: 6
  release_store: releases
train:
  splits:
  - split_in_domain
  - split_new_object
  - split_new_operator
  - split_new_scene
  - split_new_epoch
  steps: 120
  batch_size: 8
  lr: 0.0001
  chunk_size: 10
  n_action_steps: 10
  dim_model: 128
  n_encoder_layers: 2
  n_decoder_layers: 1
  n_heads: 4
  dim_feedforward: 512
  vision_backbone: resnet18
  seed: 1
  log_every: 20
  targets:
    authority:
    - HUMAN_DEMO
    - HUMAN_CORRECTION
    action_stream: action.sent
    observation_streams:
    - joint_state
    - gripper_state
    - camera.scene
    excluded_masks:
    - pad
    - missing
    - stale
evaluate:
  splits:
  - split_in_domain
  - split_new_object
  - split_new_operator
  - split_new_scene
  - split_new_epoch
  max_frames_per_episode: 400
  closed_loop:
    enabled: true
    execution: blocking
    temporal_ensemble_coeff: 0.01
    max_duration_s: 25.0
    seed: 2027
    assist_after_s: null
    stop_on_force_limit: true
    success_hold_s: 0.5
    conditions:
      new_layouts:
        policy_split: split_in_domain
        objects: train
        trials: 15
      held_out_object:
        policy_split: split_new_object
        objects: test
        trials: 15
report:
  title: demogate release report
  timeline_episodes: all
source:
  kind: capture_sim
  path: data/capture
  collection_plan:
    object_instance:
    - peg_square_20
    - peg_round_18
    initial_state_bin:
    - centre
    scene_id:
    - cell_a
    - cell_b
    operator_id:
    - op_alice
    - op_bob
    - op_carol
executor:
  kind: process
  workers: 2
  ray_address: null
