# Validation tolerances of ingest; the stream dictionary itself lives in schemas/streams.py.
max_seq_gap_fraction: 0.5     # a stream missing more than this share of its samples is malformed
