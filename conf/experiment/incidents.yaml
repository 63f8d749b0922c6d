# @package _global_
# The default session plus the incidents of seed 000 section 4: an intervention-assisted episode,
# a controller stall (watchdog), a protective stop after a successful insertion, an E-stop, and
# operators whose success label sometimes contradicts the evaluator.
capture:
  label_disagreement_rate: 0.1
  scenarios:
    - {episode: 1, intervention: {}}
    - {episode: 2, controller_stall: [1.0, 0.2]}
    - {episode: 5, protective_stop_at_s: 12.5}
    - {episode: 6, estop_at_s: 9.0}
