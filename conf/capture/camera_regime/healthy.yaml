# Seed 001, healthy link: ~2.6% drops, longest gap ~100 ms.
name: healthy
drop_probability: 0.026
transport_ms: 30.0
transport_jitter_ms: 3.0
exposure_ms: 8.0
burst_probability: 0.0
burst_max_frames: 1
reorder_probability: 0.0
duplicate_probability: 0.0
decode_ms: 4.0               # driver decode after delivery (a loaded host stretches it)
decode_jitter_ms: 1.0
