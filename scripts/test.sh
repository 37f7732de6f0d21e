#!/usr/bin/env bash
# The test command of the README: sets up the environment if needed (scripts/setup.sh: the newest LeRobot
# line this Python supports, or LEROBOT_PAD_LEROBOT=0.4|0.7, in LEROBOT_PAD_VENV or .venv), checks the
# code with ruff and runs the test suite on the CPU. Arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
VENV=${LEROBOT_PAD_VENV:-.venv}
"$VENV/bin/ruff" check --quiet .
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1 WANDB_MODE=disabled TOKENIZERS_PARALLELISM=false
# The console scripts the tests run (lerobot-train, lerobot-pad-*) are the environment's own.
export PATH="$(pwd)/$VENV/bin:$PATH"
exec "$VENV/bin/python" -m pytest -q "$@"
