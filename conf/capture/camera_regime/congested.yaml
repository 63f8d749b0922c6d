# Seed 001, congested link: ~27% drops in bursts, gaps up to ~900 ms, late and repeated deliveries.
name: congested
drop_probability: 0.05
transport_ms: 45.0
transport_jitter_ms: 12.0
exposure_ms: 8.0
burst_probability: 0.04
burst_max_frames: 15
reorder_probability: 0.02
duplicate_probability: 0.01
decode_ms: 6.0               # driver decode after delivery (a loaded host stretches it)
decode_jitter_ms: 4.0
