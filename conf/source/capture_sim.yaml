# Where ingest reads raw recordings from (`source=hdf5 source.path=...`, `source=lerobot source.path=...`).
# Default: the native raw session capture_sim writes.
kind: capture_sim
path: data/capture
collection_plan:              # what the cell was asked to collect: coverage lists the cells it left empty
  object_instance: ${capture.object_instances}
  initial_state_bin: ${capture.initial_state_bins}
  scene_id: ${capture.scene_ids}
  operator_id: ${capture.roster}
