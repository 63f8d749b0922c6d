# @package _global_
# HDF5 episodes in the layout of seed 001 section 4.1: one file per episode, or a directory of them.
# Converted into the raw episode model with provenance `converted`; what the layout lacks is marked.
defaults:
  - override /split/splits: in_domain   # the files name no operator, object or scene to hold out

source:
  kind: hdf5
  path: data/import/hdf5
  robot: null                   # null: take metadata/robot_type from the file (seed 001 writes the legacy dobot_cr3)
  camera: scene                 # seed 001's colour camera is fixed and calibrated to base_link
  camera_fps: 30.0              # the rate that recorder targeted
  frame: base_link
  units:                        # the files state no units: declared here, recorded as a declaration
    position: mm                # Dobot ToolVectorActual
    rotation: deg
    rotation_convention: euler_xyz
    gripper: unknown            # Modbus register counts; no physical unit known
    timestamps: s               # ROS time
  collection_plan: {}           # no plan is known for recordings made elsewhere
# Closed-loop trials run the simulated cell; recordings from another cell have no simulator to replay them in.
evaluate:
  closed_loop:
    enabled: false
