repo_id: demogate/peg_insertion
version: 1.0.0
parent_version: null
video_codec: libx264
# Consecutive episodes one executor task writes with LeRobot's writer (decoding, encoding, episode stats);
# the stage then joins the shards. Sets the parallel grain: the default run's 12 episodes make two tasks.
episodes_per_shard: 6
release_store: releases  # published versions; git-ignored, tracked with `dvc add` (see README, Releases)
