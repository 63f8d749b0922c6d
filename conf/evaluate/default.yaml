splits: ${train.splits}  # each question's own checkpoint on its own held-out manifest
max_frames_per_episode: 400
