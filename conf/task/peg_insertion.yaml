card_version: peg_insertion@1.0.0
instruction: Pick up the peg and insert it into the hole of the fixture.
object_family: peg
object_instances:
  peg_square_20: {shape: square, size_mm: 20.0, height_mm: 60.0, mass_kg: 0.05, rgba: [0.85, 0.3, 0.2, 1.0]}
  peg_round_18: {shape: round, size_mm: 18.0, height_mm: 60.0, mass_kg: 0.04, rgba: [0.2, 0.45, 0.85, 1.0]}
fixture_version: hole_fixture@1
hole_clearance_mm: 2.5
success:
  min_depth_mm: 15.0
  max_lateral_mm: 5.0
  max_tilt_deg: 10.0
allowed_contact: [finger-peg, peg-fixture, peg-table]
termination:
  max_duration_s: 25.0
  rule: peg released inside the hole, or max_duration_s elapsed
initial_state_bins:            # name -> index of the simulator's bin grid (4 cm pitch around the nominal pose)
  centre: 0
  plus_x: 1
  minus_x: 2
  plus_y: 3
  minus_y: 4
