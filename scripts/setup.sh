#!/usr/bin/env bash
# Sets up a fresh machine: a virtual environment with lerobot_policy_pad and the lab beside it (both editable)
# and everything they need
# (LeRobot with Meta-World and the pinned mujoco, the offline text encoder, pictures, pytest and ruff).
#
# LeRobot line: LEROBOT_PAD_LEROBOT=0.4 (LeRobot 0.4.4, Python 3.10-3.11) or 0.7 (the newest 0.7.x,
# Python 3.12+), or the flag --lerobot=0.4|0.7; by default the newest line the interpreter supports.
# Interpreter: $PYTHON, else python3; the 0.7 line also looks for python3.12/3.13 on PATH and under pyenv.
# Environment folder: LEROBOT_PAD_VENV (default .venv); it remembers its line and refuses another one.
# Idempotent: a second run only checks that everything is installed.
set -euo pipefail
cd "$(dirname "$0")/.."

LINE=${LEROBOT_PAD_LEROBOT:-auto}
for arg in "$@"; do
    case "$arg" in
        --lerobot=*) LINE=${arg#--lerobot=} ;;
        *) echo "setup.sh: unknown argument $arg (takes --lerobot=0.4|0.7)" >&2; exit 2 ;;
    esac
done
case "$LINE" in
    auto|0.4|0.7) ;;
    *) echo "setup.sh: LeRobot line must be 0.4 or 0.7, got '$LINE' (LEROBOT_PAD_LEROBOT or --lerobot)." >&2; exit 2 ;;
esac
VENV=${LEROBOT_PAD_VENV:-.venv}

minor_of() { "$1" -c 'import sys; print(sys.version_info[0] * 100 + sys.version_info[1])' 2>/dev/null; }

# The first interpreter among the candidates whose version lies in [$1, $2] (as 3xx: 310 is Python 3.10).
find_python() {
    local low=$1 high=$2 candidate version
    local candidates=("${PYTHON:-python3}")
    if [ -z "${PYTHON:-}" ] && [ "$low" -ge 312 ]; then
        candidates+=(python3.12 python3.13)
        if command -v pyenv >/dev/null; then
            for candidate in "$(pyenv root)"/versions/3.12*/bin/python3 "$(pyenv root)"/versions/3.13*/bin/python3; do
                candidates+=("$candidate")
            done
        fi
    fi
    for candidate in "${candidates[@]}"; do
        command -v "$candidate" >/dev/null 2>&1 || [ -x "$candidate" ] || continue
        version=$(minor_of "$candidate") || continue
        if [ -n "$version" ] && [ "$version" -ge "$low" ] && [ "$version" -le "$high" ]; then
            echo "$candidate"
            return 0
        fi
    done
    return 1
}

if [ -x "$VENV/bin/python" ]; then
    PY="$VENV/bin/python"
    if [ -f "$VENV/lerobot-pad-line" ]; then
        HAVE=$(cat "$VENV/lerobot-pad-line")
        if [ "$LINE" != auto ] && [ "$LINE" != "$HAVE" ]; then
            echo "$VENV holds the LeRobot $HAVE line, not $LINE: remove it, or set LEROBOT_PAD_VENV to another" \
                 "folder (e.g. LEROBOT_PAD_VENV=.venv-lerobot-$LINE)." >&2
            exit 1
        fi
        LINE=$HAVE
    fi
fi
if [ "$LINE" = auto ]; then
    chosen=${PY:-${PYTHON:-python3}}
    base=$(minor_of "$chosen") || base=0
    if [ -z "$base" ] || [ "$base" -lt 310 ]; then
        echo "lerobot-pad needs Python >= 3.10; $chosen is $("$chosen" --version 2>&1)." >&2
        exit 1
    fi
    if [ "$base" -ge 312 ]; then LINE=0.7; else LINE=0.4; fi
fi
if [ "$LINE" = 0.4 ]; then
    LEROBOT='lerobot>=0.4.4,<0.5'
    PY=${PY:-$(find_python 310 399)} || { echo "LeRobot 0.4.4 needs Python 3.10 or 3.11; none found (set PYTHON)." >&2; exit 1; }
else
    LEROBOT='lerobot[training,remote]>=0.7,<0.8'  # remote: lerobot-policy-server and --inference.type=remote
    PY=${PY:-$(find_python 312 399)} || {
        echo "LeRobot 0.7 needs Python >= 3.12; none found on PATH or under pyenv (set PYTHON=<python3.12>)." >&2
        exit 1
    }
fi
echo "lerobot-pad environment $VENV: LeRobot $LINE line ($LEROBOT), $("$PY" --version 2>&1)"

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
if ! [ -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c \
    'import importlib.util, sys; sys.exit(importlib.util.find_spec("torch") is None)' 2>/dev/null; then
    free_kb=$(df -Pk . | awk 'NR==2 {print $4}')
    if [ -n "$free_kb" ] && [ "$free_kb" -lt $((NEED_GB * 1024 * 1024)) ]; then
        echo "lerobot-pad's environment needs about ${NEED_GB} GB free in $(pwd); df reports" \
             "$((free_kb / 1024 / 1024)) GB. Free some space (old clones' .venv, pip's cache)" \
             "or set LEROBOT_PAD_SETUP_NEED_GB to override." >&2
        exit 1
    fi
fi

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
echo "$LINE" > "$VENV/lerobot-pad-line"
# One resolution for LeRobot, the plugin and the lab beside it (lab/: the comparison, the recipe, CPU
# accounting; its tests run with the plugin's), so pip picks versions all accept.
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "$LEROBOT" -e ".[metaworld,text,viz,test]" -e ./lab
"$VENV/bin/python" -m pip check --disable-pip-version-check >/dev/null || {
    echo "pip check reports broken requirements:" >&2
    "$VENV/bin/python" -m pip check >&2
    exit 1
}
echo "environment ready: $(pwd)/$VENV (LeRobot $("$VENV/bin/python" -c 'from importlib.metadata import version; print(version("lerobot"))'))"
