"""Contracts for every artifact that crosses a stage boundary.

Each model carries a ``schema_version`` literal so a reader can refuse a file
written under another contract instead of misreading it.
"""
