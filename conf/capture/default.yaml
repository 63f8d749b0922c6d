# The simulated cell: who demonstrates what, how often, and with which defects.
defaults:
  - camera_regime: healthy

seed: 7
session_id: session_001
scene_ids: [cell_a, cell_b]     # one collection block per operator and scene
roster: [op_alice, op_bob, op_carol]   # who collects this session; one block per operator and scene
operators:                    # habits of every operator the cell knows
  op_alice: {speed_scale: 1.0, tremor_mm: 0.3, overshoot_mm: 3.0, hesitation_s: 0.3}
  op_bob: {speed_scale: 1.25, tremor_mm: 0.6, overshoot_mm: 6.0, hesitation_s: 0.6, perception_noise_mm: 0.6}
  op_carol: {speed_scale: 0.85, tremor_mm: 0.9, overshoot_mm: 4.0, hesitation_s: 0.9, perception_noise_mm: 0.8,
             reclutch_in_transport: false}
object_instances: [peg_square_20, peg_round_18]
initial_state_bins: [centre]
episodes_per_cell: 1          # per operator x scene x object instance
rates_hz: {device: 100, control: 50, joint_state: 100, gripper: 10, force: 100, camera: 20}
image: {width: 96, height: 96}
clocks:                       # true offsets/drift of each domain vs the host; the recorder estimates them
  device: {offset_s: 0.0125, drift_ppm: 30.0, probe_sigma_s: 0.0004}
  controller: {offset_s: -0.0031, drift_ppm: 5.0, probe_sigma_s: 0.0001}
  gripper: {offset_s: 0.0042, drift_ppm: 10.0, probe_sigma_s: 0.0005}
  ft_sensor: {offset_s: 0.0017, drift_ppm: 8.0, probe_sigma_s: 0.0002}
  camera_wrist: {offset_s: 0.0210, drift_ppm: 15.0, probe_sigma_s: 0.0008}
  camera_scene: {offset_s: -0.0150, drift_ppm: 15.0, probe_sigma_s: 0.0008}
transport_ms: {device: 2.0, joint_state: 1.0, gripper: 5.0, force: 1.5}
calibration:                  # every block is a calibration epoch (stages/capture_sim.py, CameraMount)
  board: {inner_corners: [7, 4], square_m: 0.03}   # odd corner sum: the print fixes the corner order
  board_views: 24             # free-held board views: scene-camera intrinsics
  fixture: {fixture_id: board_stand_a, version: stand-v1, centre_m: [0.20, 0.0, 0.06], tilt_deg: 20.0}
  fixture_views: 3            # frames of the fixture board: scene-camera extrinsics
  hand_eye_views: 18          # arm poses with the wrist camera on the fixture: wrist intrinsics + hand-eye
  probe_views: 3              # frames of the fixture board per drift probe
  wrist_probe_views: 3        # arm poses per wrist drift probe (the first hand-eye poses, revisited)
  capture_scale: 5            # calibration images at 5x the stream size (480x480): the sensor's native resolution
  pixel_noise: 1.0            # sensor noise on calibration images, std in 8-bit DN
  mount:                      # scene camera: a new mount error per block, then a slow creep within it
    offset_mm: 3.0
    offset_deg: 0.3
    drift_mm_per_min: 0.02
    drift_deg_per_min: 0.002
    loose_blocks: []          # e.g. [{block: 1, drift_mm_per_min: 3.0, drift_deg_per_min: 0.3}]: a loose clamp
  wrist_mount:                # wrist camera bracket (hand-eye, tool frame): re-seated every block, creeps with use
    offset_mm: 1.0
    offset_deg: 0.15
    drift_mm_per_min: 0.01
    drift_deg_per_min: 0.001
    loose_blocks: []          # e.g. [{block: 1, drift_mm_per_min: 1.5, drift_deg_per_min: 0.15}]: a loose clamp
bounded_first_block:          # Gate C: the session's first block under reduced workspace and speed
  enabled: true
  workspace_min_m: [0.30, -0.30, 0.02]
  workspace_max_m: [0.70, 0.30, 0.45]
  velocity_scale: 0.5
label_disagreement_rate: 0.0   # share of episodes whose operator label contradicts the evaluator
scenarios: []                 # scripted events by plan position; see conf/experiment/incidents.yaml
faults: []                    # injected defects by plan position; see conf/experiment/faults.yaml
