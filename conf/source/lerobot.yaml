# @package _global_
# A LeRobotDataset v3 directory written by someone else; features are imported verbatim as lerobot.* streams.
defaults:
  - override /split/splits: in_domain   # the files name no operator, object or scene to hold out

source:
  kind: lerobot
  path: data/import/lerobot
  collection_plan: {}           # no plan is known for recordings made elsewhere
# Closed-loop trials run the simulated cell; recordings from another cell have no simulator to replay them in.
evaluate:
  closed_loop:
    enabled: false
