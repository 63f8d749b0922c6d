repo_id: demogate/peg_insertion
version: 1.0.0
parent_version: null
video_codec: libx264
release_store: releases  # published versions; git-ignored, tracked with `dvc add` (see README, Releases)
