# Every question of seed 000 section 6 this cell can pose: two scenes, three operators, two objects.
split_in_domain: {holdout_unit: episode, test_fraction: 0.25}
split_new_object: {holdout_unit: object_instance, test_fraction: 0.5}
split_new_operator: {holdout_unit: operator_id, test_fraction: 0.33}
split_new_scene: {holdout_unit: scene_id, test_fraction: 0.5, forbid: [calibration_epoch]}
split_new_epoch: {holdout_unit: calibration_epoch, test_fraction: 0.33}
