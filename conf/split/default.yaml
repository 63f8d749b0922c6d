# One manifest per generalisation question (seed 000 section 6). A question's holdout unit never crosses
# train/test; `forbid` names further units that must not (a new scene also means a new camera setup, hence a
# new calibration epoch). `reads`: the streams the question's experiments read; a conditional episode is admitted
# only where its missing modality is not among them.
defaults:
  - splits: all_questions   # conf/split/splits: which questions this collection can answer
  - _self_

seed: 13
reads: [camera.scene, camera.wrist, joint_state, gripper_state, action.sent]
coverage:
  dimensions: [object_instance, initial_state_bin, scene_id, operator_id, calibration_epoch, outcome]
  plan: ${source.collection_plan}  # values the collection plan asked for, observed or not
  outcomes: [unassisted_success, assisted_success, failure]
