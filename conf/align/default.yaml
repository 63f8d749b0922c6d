master: camera.wrist
gripper_method: hold          # hold | linear
streams:                      # max_age: beyond it a sample is missing; stale_age: beyond it, stale
  camera.scene: {max_age_ms: 120.0, stale_age_ms: 60.0}
  joint_state: {max_age_ms: 40.0, stale_age_ms: 20.0}
  gripper_state: {max_age_ms: 250.0, stale_age_ms: 150.0}
  force: {max_age_ms: 40.0, stale_age_ms: 20.0}
  action.sent: {max_age_ms: 60.0, stale_age_ms: 40.0}
  action.mapped: {max_age_ms: 60.0, stale_age_ms: 40.0}
  teleop.raw: {max_age_ms: 40.0, stale_age_ms: 20.0}
