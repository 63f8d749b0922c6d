#!/usr/bin/env bash
# Set up the environment if needed and run the default pipeline end to end.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}" HF_HUB_OFFLINE=1 DVC_SITE_CACHE_DIR="$PWD/.dvc/site_cache"
source .venv/bin/activate
[ -d .git ] || { git init -q && git add -A && git commit -qm "initial import"; }
dvc repro "$@"
