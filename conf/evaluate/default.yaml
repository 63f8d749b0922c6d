splits: [split_in_domain]
max_frames_per_episode: 400
