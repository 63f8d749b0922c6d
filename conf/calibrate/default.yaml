camera: scene
algorithm: opencv.calibrateCamera
probe_threshold_px: 1.0       # closing drift probe RMS reprojection limit
min_views: 6
fix_aspect_ratio: true
distortion: k1k2
