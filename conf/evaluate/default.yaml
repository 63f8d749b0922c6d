splits: ${train.splits}  # each question's own checkpoint on its own held-out manifest
max_frames_per_episode: 400
closed_loop:
  enabled: true
  # blocking: a chunk is queried, its n_action_steps actions run one per frame, then the next is queried;
  # temporal_ensemble: a query every frame, overlapping chunks averaged (about 7x slower on the CPU).
  execution: blocking
  temporal_ensemble_coeff: 0.01
  max_duration_s: ${task.termination.max_duration_s}
  seed: 2027  # trial layouts come from their own seed stream and never repeat a capture seed
  assist_after_s: null  # e.g. 8.0: a scripted operator takes over a policy that has not grasped by then
  stop_on_force_limit: true  # the projection's force gate trips a protective stop, as on the robot
  success_hold_s: 0.5
  conditions:
    # New layouts (every initial-state bin, unseen peg poses) with the objects the policy trained on.
    new_layouts:
      policy_split: split_in_domain
      objects: train
      trials: 15
    # Object instances held out of the new-object question's training.
    held_out_object:
      policy_split: split_new_object
      objects: test
      trials: 15
