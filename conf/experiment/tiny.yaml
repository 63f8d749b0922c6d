# @package _global_
defaults:
  - override /split/splits: single_scene

# Smallest run that still exercises every stage: used by the end-to-end tests.
capture:
  episodes_per_cell: 1
  scene_ids: [cell_a]
  roster: [op_alice, op_bob]
  operators:
    op_alice: {speed_scale: 1.4, tremor_mm: 0.3, overshoot_mm: 3.0, hesitation_s: 0.0}
    op_bob: {speed_scale: 1.4, tremor_mm: 0.6, overshoot_mm: 6.0, hesitation_s: 0.0}
  calibration: {board_views: 24, probe_views: 2}
calibrate:
  min_views: 6
convert:
  episodes_per_shard: 1  # a shard per episode, so the tests join several on the pool
train:
  steps: 2
  batch_size: 2
  dim_model: 32
  dim_feedforward: 64
  n_heads: 2
evaluate:
  max_frames_per_episode: 20
  closed_loop:
    max_duration_s: 3.0
    conditions:
      new_layouts: {trials: 2}
      held_out_object: {trials: 1}
