# Composed by Hydra into params.yaml (`dvc exp run` recomposes; `python scripts/compose_params.py` does it by hand).
defaults:
  - robot: panda
  - task: peg_insertion
  - capture: default
  - ingest: default
  - calibrate: default
  - align: default
  - qa: default
  - split: default
  - convert: default
  - train: default
  - evaluate: default
  - report: default
  - source: capture_sim
  - _self_
  - experiment: null

# Per-episode work (capture_sim, ingest, align, gates A-D, convert's shards) runs through this executor: a local pool,
# or Ray (`-S executor.kind=ray`, a local cluster; `-S executor.ray_address=ray://head:10001` for an existing one).
# Outputs are byte-identical whichever runs them.
executor:
  kind: process
  workers: 2
  ray_address: null
