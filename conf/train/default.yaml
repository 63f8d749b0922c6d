# One ACT checkpoint per split question, so each held-out manifest is scored by a policy that never saw it.
splits: ${oc.dict.keys:split.splits}  # every question the split stage asks (conf/split/splits)
# CPU-sized: 5 checkpoints x 120 steps keep the default run near ten minutes on two cores;
# `experiment=study` trains longer.
steps: 120
batch_size: 8
lr: 1.0e-4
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
# Authority-aware targets (demogate/training_targets.py): which sent actions are imitated, which rows are inputs.
targets:
  authority: [HUMAN_DEMO, HUMAN_CORRECTION]
  action_stream: action.sent
  observation_streams: [joint_state, gripper_state, camera.scene]
  excluded_masks: [pad, missing, stale]
