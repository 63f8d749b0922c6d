# Calibration epochs from each block's captures (stages/calibrate.py).
min_views: 6                  # views with a detected board needed for a camera's intrinsics
fix_aspect_ratio: true
distortion: k1k2
ransac_max_error_px: 4.0      # pycolmap absolute-pose inlier threshold (capture px)
hand_eye_method: park         # OpenCV calibrateHandEye method
hand_eye_min_views: 6
probe:                        # a drift probe fails when any measure exceeds its limit
  max_reprojection_px: 1.0    # fixture corners under the epoch's K + extrinsics, capture px (0.2 px at 96x96)
  max_translation_mm: 1.0     # re-estimated camera centre vs the epoch's
  max_rotation_deg: 0.1
wrist_probe:                  # the wrist camera from the arm's probe poses, against the block's hand-eye epoch
  max_reprojection_px: 1.0    # fixture corners through forward kinematics x hand-eye, capture px
  max_translation_mm: 1.0     # re-estimated hand-eye (camera centre in the gripper frame) vs the epoch's
  max_rotation_deg: 0.1
operator: calibration_owner   # recorded where a capture names no operator
