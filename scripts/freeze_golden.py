"""Freeze gate A's golden reference dumps: one per robot config, from the processors as they are now.

Run only when a processor's output changes on purpose, and bump demogate.parity.GOLDEN_VERSION with it:
    python scripts/freeze_golden.py
"""

from __future__ import annotations

import json
from pathlib import Path

from demogate.parity import GOLDEN_DIR, freeze, golden_file

ROOT = Path(__file__).resolve().parents[1]

if __name__ == "__main__":
    GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
    for config in sorted((ROOT / "conf/robot").glob("*.yaml")):
        path = golden_file(config.stem)
        path.write_text(json.dumps(freeze(config.stem), indent=1) + "\n")
        print(f"wrote {path.relative_to(ROOT)}")
