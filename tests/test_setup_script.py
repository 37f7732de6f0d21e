"""scripts/setup.sh: which LeRobot line and interpreter it picks, and the disk check before pip starts."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SETUP = Path(__file__).resolve().parents[1] / "scripts" / "setup.sh"
IMPOSSIBLE_GB = 10**6  # no disk here has a petabyte free: the run stops at the disk check, before any install


def _copy_setup(tmp_path: Path) -> Path:
    (tmp_path / "scripts").mkdir()
    shutil.copy(SETUP, tmp_path / "scripts" / "setup.sh")
    return tmp_path


def _run(root: Path, need_gb: int, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if not k.startswith("LEROBOT_PAD_") and k != "PYTHON"}
    return subprocess.run(["bash", "scripts/setup.sh", *args], cwd=root, capture_output=True, text=True, timeout=60,
                          env={**base, "LEROBOT_PAD_SETUP_NEED_GB": str(need_gb), **env})


def _python_of(minor: int) -> str | None:
    """An interpreter of Python 3.<minor> on this machine (pyenv or PATH) that runs, if there is one."""
    pyenv_root = Path(os.environ.get("PYENV_ROOT", Path.home() / ".pyenv"))
    candidates = [str(p) for p in sorted(pyenv_root.glob(f"versions/3.{minor}*/bin/python3"))]
    candidates += [found] if (found := shutil.which(f"python3.{minor}")) else []
    for candidate in candidates:
        probe = subprocess.run([candidate, "-c", "import sys; print(sys.version_info[1])"], capture_output=True,
                               text=True)
        if probe.returncode == 0 and probe.stdout.strip() == str(minor):
            return candidate
    return None


def test_fresh_install_without_room_is_refused_with_the_space_named(tmp_path: Path) -> None:
    root = _copy_setup(tmp_path)
    result = _run(root, IMPOSSIBLE_GB, PYTHON=sys.executable)
    assert result.returncode == 1
    assert "needs about 1000000 GB free" in result.stderr and "LEROBOT_PAD_SETUP_NEED_GB" in result.stderr
    assert not (root / ".venv").exists(), "the check must come before the venv is made"


def test_the_check_passes_when_the_room_is_there(tmp_path: Path) -> None:
    root = _copy_setup(tmp_path)
    # No pyproject.toml here, so pip fails after the check: the check itself let the install start.
    result = _run(root, 0, PYTHON=sys.executable)
    assert "GB free" not in result.stderr
    assert (root / ".venv" / "bin" / "python").exists()
    assert (root / ".venv" / "lerobot-pad-line").read_text().strip() in ("0.4", "0.7")


@pytest.mark.parametrize(("minor", "line"), [(11, "0.4"), (12, "0.7")])
def test_the_newest_line_the_interpreter_supports_is_picked_and_named(tmp_path: Path, minor: int, line: str) -> None:
    python = _python_of(minor)
    if python is None:
        pytest.skip(f"no Python 3.{minor} on this machine")
    result = _run(_copy_setup(tmp_path), IMPOSSIBLE_GB, PYTHON=python)
    assert f"LeRobot {line} line" in result.stdout, result.stdout + result.stderr


def test_a_named_line_and_the_flag_win_over_the_interpreter(tmp_path: Path) -> None:
    python = _python_of(12)
    if python is None:
        pytest.skip("no Python 3.12 on this machine")
    root = _copy_setup(tmp_path)
    assert "LeRobot 0.4 line" in _run(root, IMPOSSIBLE_GB, PYTHON=python, LEROBOT_PAD_LEROBOT="0.4").stdout
    assert "LeRobot 0.4 line" in _run(root, IMPOSSIBLE_GB, "--lerobot=0.4", PYTHON=python).stdout


def test_a_line_the_interpreter_cannot_run_is_refused(tmp_path: Path) -> None:
    python = _python_of(11)
    if python is None:
        pytest.skip("no Python 3.11 on this machine")
    result = _run(_copy_setup(tmp_path), IMPOSSIBLE_GB, "--lerobot=0.7", PYTHON=python)
    assert result.returncode == 1 and "LeRobot 0.7 needs Python >= 3.12" in result.stderr


def test_an_unknown_line_is_refused_with_the_choices(tmp_path: Path) -> None:
    result = _run(_copy_setup(tmp_path), IMPOSSIBLE_GB, LEROBOT_PAD_LEROBOT="0.5")
    assert result.returncode == 2 and "must be 0.4 or 0.7" in result.stderr


def test_an_environment_of_the_other_line_is_not_reused(tmp_path: Path) -> None:
    root = _copy_setup(tmp_path)
    (root / ".venv" / "bin").mkdir(parents=True)
    (root / ".venv" / "bin" / "python").symlink_to(sys.executable)
    (root / ".venv" / "lerobot-pad-line").write_text("0.4\n")
    result = _run(root, IMPOSSIBLE_GB, LEROBOT_PAD_LEROBOT="0.7")
    assert result.returncode == 1 and "holds the LeRobot 0.4 line" in result.stderr
    assert "LEROBOT_PAD_VENV" in result.stderr
