"""Simulated teleoperation cell: MuJoCo scene, operator, device, mapper, safety, controller, episodes."""
