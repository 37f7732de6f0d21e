#!/usr/bin/env bash
# Sets up a fresh machine: a virtual environment in .venv with lerobot_policy_pad (editable) and
# everything it needs (LeRobot 0.4.4 with Meta-World, pinned mujoco, the offline text encoder, pytest).
# Idempotent: a second run only checks that everything is installed.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] < (3, 10))'; then
    echo "lerobot-pad needs Python >= 3.10 (LeRobot 0.4.4); $PYTHON is $("$PYTHON" --version 2>&1)." >&2
    exit 1
fi

# Headless MuJoCo rendering (MUJOCO_GL=egl) needs libEGL; Debian/Ubuntu ship it as libegl1.
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; then
    if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
        apt-get update -qq && apt-get install -y -qq libegl1 libgl1 >/dev/null
    else
        echo "warning: libEGL not found; install libegl1 (apt) for MUJOCO_GL=egl rendering." >&2
    fi
fi

# A fresh install takes about 9 GB (PyTorch's x86_64 wheel is a CUDA build); pip out of space fails
# half-way with "[Errno 28] No space left on device", so say it first.
NEED_GB=${LEROBOT_PAD_SETUP_NEED_GB:-10}
if ! [ -x .venv/bin/python ] || ! .venv/bin/python -c \
    'import importlib.util, sys; sys.exit(importlib.util.find_spec("torch") is None)' 2>/dev/null; then
    free_kb=$(df -Pk . | awk 'NR==2 {print $4}')
    if [ -n "$free_kb" ] && [ "$free_kb" -lt $((NEED_GB * 1024 * 1024)) ]; then
        echo "lerobot-pad's environment needs about ${NEED_GB} GB free in $(pwd); df reports" \
             "$((free_kb / 1024 / 1024)) GB. Free some space (old clones' .venv, pip's cache)" \
             "or set LEROBOT_PAD_SETUP_NEED_GB to override." >&2
        exit 1
    fi
fi

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[test]"
.venv/bin/python -m pip check --disable-pip-version-check >/dev/null || {
    echo "pip check reports broken requirements:" >&2
    .venv/bin/python -m pip check >&2
    exit 1
}
echo "environment ready: $(pwd)/.venv"
