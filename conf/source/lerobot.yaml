# A LeRobotDataset v3 directory written by someone else; features are imported verbatim as lerobot.* streams.
kind: lerobot
path: data/import/lerobot
