# Where ingest reads raw recordings from (`source=hdf5 source.path=...`, `source=lerobot source.path=...`).
# Default: the native raw session capture_sim writes.
kind: capture_sim
path: data/capture
