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
