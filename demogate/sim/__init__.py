"""Simulated teleoperation cell (MuJoCo): the hardware stand-in behind capture_sim.

- scene: robot/peg/scene specs and registries (ROBOTS, PEGS, SCENES), MjSpec model assembly (build_model).
- operator: scripted operator intent (OperatorSpec, ScriptedOperator) and the 6-DoF teleop device.
- mapper: device -> base frame processors, rotation encodings, Mapper (filter + mink IK), MAPPER_VERSION.
- safety: SafetyProjection (joint limit, workspace, rate, force) with rejection codes.
- controller: JointController feeding sent targets to the position servos.
- episode: simulate_episode(EpisodeSimSpec) -> SimEpisode, every stream in true simulation time.
- kinematics: ForwardKinematics for offline metrics and shadow replay.
- evaluator: physical insertion success from simulator state.
- board: rendered chessboard views and ground-truth camera intrinsics/extrinsics.

Import `demogate.sim.episode` or `demogate.sim.board` before mujoco is first imported elsewhere, or set
MUJOCO_GL=egl yourself: offscreen rendering has no display here.
"""
