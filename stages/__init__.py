"""Pipeline stages: one module per DVC stage, each `python -m stages.<name>`."""
