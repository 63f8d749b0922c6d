#!/usr/bin/env bash
# Create benchmarks/peers/.venv holding the peer dataset checkers of requirements.txt.
# Usage: bash benchmarks/peers/setup.sh   (idempotent; needs Python >= 3.10 and the PyPI registry)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python_bin="${PEERS_PYTHON:-}"
if [[ -z "$python_bin" ]]; then
    for candidate in python3.12 "$HOME/.pyenv/versions/3.12.1/bin/python3" python3; do
        if command -v "$candidate" >/dev/null 2>&1; then python_bin="$candidate"; break; fi
    done
fi
if [[ -z "$python_bin" ]] || ! "$python_bin" -c 'import sys; sys.exit(sys.version_info < (3, 10))'; then
    echo "setup.sh: no Python >= 3.10 found (set PEERS_PYTHON)" >&2
    exit 1
fi
if [[ ! -x "$here/.venv/bin/python" ]]; then
    "$python_bin" -m venv "$here/.venv"
fi
"$here/.venv/bin/python" -m pip install -q --upgrade pip
"$here/.venv/bin/python" -m pip install -q -r "$here/requirements.txt"
# A torch or lerobot in the peer venv would mean a peer pulled the multi-GB stack we meant to avoid.
if "$here/.venv/bin/python" -c 'import importlib.util, sys; sys.exit(not any(importlib.util.find_spec(m) for m in ("torch", "lerobot")))'; then
    echo "setup.sh: torch or lerobot ended up in the peer venv; check requirements.txt" >&2
    exit 1
fi
for tool in lerobot-doctor robovet rda; do
    [[ -x "$here/.venv/bin/$tool" ]] || { echo "setup.sh: $tool not installed" >&2; exit 1; }
done
du -sh "$here/.venv"
