"""Importers: foreign recordings converted into the raw episode model (provenance ``converted``).

Each importer reads its source, refuses structural defects with an InputError naming the file and
field, and writes a raw session directory (``session.json`` + ``episodes/<uuid>/``) that ingest then
validates and stores exactly like a native one. What the source does not hold stays absent and is
named (``unknown_fields``, ``not_applicable``), never filled in.
"""

from __future__ import annotations

from pathlib import Path

from demogate.importers.common import ConvertedSession
from schemas.imported import Hdf5Source, LeRobotSource


def import_source(cfg: Hdf5Source | LeRobotSource, work_dir: Path) -> ConvertedSession:
    """Convert the configured foreign source into a raw session under ``work_dir``."""
    if cfg.kind == "hdf5":
        from demogate.importers.hdf5_seed001 import import_hdf5

        return import_hdf5(cfg, work_dir)
    if cfg.kind == "lerobot":
        from demogate.importers.lerobot_foreign import import_lerobot

        return import_lerobot(cfg, work_dir)
    raise ValueError(f"no importer for source kind {cfg.kind!r}")
