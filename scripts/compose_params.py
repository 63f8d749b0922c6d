"""Compose conf/ into params.yaml exactly as `dvc exp run` does (same DVC function).

Plain `dvc repro` never recomposes, so after editing conf/ run this (optionally
with Hydra overrides, e.g. `robot=ur5e experiment=tiny`) or use `dvc exp run -S ...`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from dvc.utils.hydra import compose_and_dump

ROOT = Path(__file__).resolve().parents[1]


def compose(output: Path, overrides: list[str]) -> None:
    compose_and_dump(output, str(ROOT / "conf"), None, "config", str(ROOT), overrides)


if __name__ == "__main__":
    compose(ROOT / "params.yaml", sys.argv[1:])
