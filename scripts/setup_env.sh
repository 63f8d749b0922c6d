#!/usr/bin/env bash
# Create .venv (Python 3.12) from requirements.lock if it is missing or stale. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {
  for candidate in "${PYTHON:-}" python3.12 "$HOME/.pyenv/versions/$(cat .python-version 2>/dev/null)/bin/python" python3; do
    [ -n "$candidate" ] || continue
    if command -v "$candidate" >/dev/null 2>&1 && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
      echo "$candidate"; return 0
    fi
  done
  return 1
}

stamp=".venv/.demogate-lock-sha256"
want=$(sha256sum requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
py=$(find_python) || { echo "setup: Python 3.12 not found (lerobot 0.6 needs >= 3.12); install it or set PYTHON=" >&2; exit 1; }
echo "setup: creating .venv with $($py --version)" >&2
[ -x .venv/bin/python ] || "$py" -m venv .venv
# The lock pins every package, so nothing is resolved at install time (robosuite comes in as assets only:
# its own pins clash with mink and numpy 2, and none of its Python code is imported).
.venv/bin/pip install --quiet --no-deps -r requirements.lock
.venv/bin/pip install --quiet --no-deps --no-build-isolation -e .
.venv/bin/python -c "import lerobot, mujoco, mink, pycolmap, cv2, av, dvc, hydra, torch" || { echo "setup: import check failed" >&2; exit 1; }
echo "$want" > "$stamp"
