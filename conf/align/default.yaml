master: camera.wrist
gripper_method: hold          # hold | linear
transport_bound_ms: 10.0      # u_transport of a stream whose t_event is its arrival time (no source stamp)
streams:                      # max_age: beyond it a sample is missing; stale_age: beyond it, stale
  # 20 Hz: a frame older than half a period (25 ms) is an earlier frame reused (mask repeated).
  camera.scene: {max_age_ms: 120.0, stale_age_ms: 60.0}
  joint_state: {max_age_ms: 40.0, stale_age_ms: 20.0, detect_frozen: true}
  gripper_state: {max_age_ms: 250.0, stale_age_ms: 150.0, detect_frozen: true}
  force: {max_age_ms: 40.0, stale_age_ms: 20.0, detect_frozen: true}
  action.sent: {max_age_ms: 60.0, stale_age_ms: 40.0}
  action.mapped: {max_age_ms: 60.0, stale_age_ms: 40.0}
  teleop.raw: {max_age_ms: 40.0, stale_age_ms: 20.0, detect_frozen: true}
clock_steps:                  # a step of a stream's stamps against its seq grid (a drop leaves the grid intact)
  detect: true
  correct: true               # undo clock jumps; a source pause (arrivals stop too) is never undone
  min_step_fraction: 0.25     # of the sample period
  noise_factor: 8.0           # x robust sigma of the stamps around the grid
  persist_samples: 5          # a level must hold this long to be a step, not a lone bad stamp
clock_sync:                   # residual offsets the sync probe missed, from motion cross-correlation
  enabled: true
  reference: action.sent      # host clock: the episode timeline; its domain is never shifted
  search_window_ms: 600.0     # +- lag searched (seed 002's encoder delay was ~333 ms)
  min_correlation: 0.6        # below it the peak is not trusted and the probe stands
  max_sigma_ms: 40.0          # a peak that moves more than this across time blocks is not a clock offset
  significance_z: 3.0         # applied only beyond z sigmas + lag tolerance (and the probe's bound)
  grid_ms: 4.0
  jackknife_blocks: 8
  # Each stream is estimated against a partner already settled. lag_ms is the known delay of the
  # stream's motion behind its partner's (measured on clean commissioning runs, all operators);
  # lag_tolerance_ms how far it varies. Lag-free pairs observe the same physical motion.
  pairs:
    - stream: {name: teleop.raw, signal: speed, column: axes, channels: [0, 1, 2], gate: clutch}
      partner: {name: action.mapped, signal: speed, column: tcp_pos}
      lag_ms: -14.0           # the mapper's 6 Hz low-pass delays mapped behind raw (12-16 ms)
      lag_tolerance_ms: 5.0
    # The arm's position lags the targets by 56-108 ms (posture and speed change it), so TCP speed
    # only finds the lobe; joint effort answers the targets within 56-59 ms on every operator and
    # block, but its correlation has side peaks ~55 ms apart: it is read around the TCP estimate,
    # with the TCP curve added to pick the peak (refine). Where effort shows no clear peak there,
    # the TCP estimate stands with its 30 ms tolerance.
    - stream: {name: joint_state, signal: tcp_speed}
      partner: {name: action.sent, signal: speed, column: joint_target}
      lag_ms: 82.0            # position tracking lag of the controller: 56-108 ms across operators
      lag_tolerance_ms: 30.0
      refine:
        stream: {name: joint_state, signal: speed, column: effort}
        partner: {name: action.sent, signal: speed, column: joint_target}
        lag_ms: 57.0          # servo effort behind the targets: 55.7-58.7 ms (default run, 3 operators)
        lag_tolerance_ms: 3.0
        window_ms: 50.0       # covers the TCP estimate's error (<= 25 ms); the TCP curve picks the lobe
    - stream: {name: gripper_state, signal: speed, column: width}
      partner: {name: action.sent, signal: speed, column: gripper_target}
      lag_ms: 92.0            # finger actuator lag behind the target: 78-102 ms
      lag_tolerance_ms: 15.0
    # The F/T sensor has no motion of its own; its wrench changes with the loads the joints carry
    # (gravity of the tool as the wrist turns, inertia, contact), so it is read against joint effort,
    # same instant. That correlation is weaker than a motion pair's but its true peak is stable to
    # ~1 ms; below 0.4 (a quarter of the default run) it is not trusted: those episodes stay on the
    # probe, with its bound, and say why (status inconclusive).
    - stream: {name: force, signal: speed, column: wrench}
      partner: {name: joint_state, signal: speed, column: effort}
      lag_ms: 1.0             # measured 0-1.5 ms on the default run
      lag_tolerance_ms: 2.0
      min_correlation: 0.4
    - stream: {name: camera.scene, signal: image_motion}
      partner: {name: joint_state, signal: tcp_speed}
    # The lower 40% of the wrist view shows the fingers, which move while the arm stands still.
    - stream: {name: camera.wrist, signal: image_motion, image_rows: [0.0, 0.6]}
      partner: {name: joint_state, signal: tcp_speed}
imported:                     # streams of imported recordings: ages in their own sample periods
  max_age_periods: 1.5        # seed 001 resampled every stream to the camera frame: any value older is missing
  stale_age_periods: 0.75
