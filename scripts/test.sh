#!/usr/bin/env bash
# Set up the environment if needed and run the test suite (slow end-to-end DAG tests included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_env.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}" HF_HUB_OFFLINE=1 DVC_SITE_CACHE_DIR="$PWD/.dvc/site_cache"
exec .venv/bin/python -m pytest "$@"
