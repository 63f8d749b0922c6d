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

# The report test screenshots report.html in headless Chromium. Chromium is a system package, not part of the
# venv, so it is checked on every run (a file test, cheap) and installed only where it is missing.
ensure_chromium() {
  [ -x /usr/bin/chromium ] && return 0
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
      sudo="sudo -n"
    else
      echo "setup: /usr/bin/chromium is missing and this user can neither apt-get (not root) nor sudo;" \
           "install Debian's chromium package (apt-get install chromium) or the report screenshot test fails" >&2
      return 0
    fi
  fi
  echo "setup: installing Debian's chromium (headless report test)" >&2
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq \
    && $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null \
    || { echo "setup: apt-get could not install chromium (see above)" >&2; exit 1; }
  [ -x /usr/bin/chromium ] || { echo "setup: chromium install finished but /usr/bin/chromium is absent" >&2; exit 1; }
}
ensure_chromium

# An editable install gets no bytecode, and a shell with PYTHONDONTWRITEBYTECODE never writes any, so every
# process would compile the project's modules again (a wheel's are compiled at install). Compile them here;
# a module edited later is recompiled in memory as usual.
compile_project() {
  .venv/bin/python -m compileall -q -j 0 demogate schemas stages benchmarks scripts >/dev/null \
    || echo "setup: compileall failed (the project still runs, compiling at import)" >&2
}

stamp=".venv/.demogate-lock-sha256"
want=$(sha256sum requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  compile_project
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
compile_project
