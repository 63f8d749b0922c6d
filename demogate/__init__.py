"""demogate: shared library of the pipeline stages."""
