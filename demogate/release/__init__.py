"""Immutable, versioned releases: the store, role sign-off, derived versions (``demogate-release``)."""
