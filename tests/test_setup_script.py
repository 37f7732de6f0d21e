"""scripts/setup.sh refuses a fresh install on a disk without the room for it, before pip starts."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

SETUP = Path(__file__).resolve().parents[1] / "scripts" / "setup.sh"


def _copy_setup(tmp_path: Path) -> Path:
    (tmp_path / "scripts").mkdir()
    shutil.copy(SETUP, tmp_path / "scripts" / "setup.sh")
    return tmp_path


def _run(root: Path, need_gb: int) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "LEROBOT_PAD_SETUP_NEED_GB": str(need_gb)}
    return subprocess.run(["bash", "scripts/setup.sh"], cwd=root, env=env, capture_output=True, text=True,
                          timeout=60)


def test_fresh_install_without_room_is_refused_with_the_space_named(tmp_path: Path) -> None:
    root = _copy_setup(tmp_path)
    result = _run(root, need_gb=10**6)  # no disk here has a petabyte free
    assert result.returncode == 1
    assert "needs about 1000000 GB free" in result.stderr and "LEROBOT_PAD_SETUP_NEED_GB" in result.stderr
    assert not (root / ".venv").exists(), "the check must come before the venv is made"


def test_the_check_passes_when_the_room_is_there(tmp_path: Path) -> None:
    root = _copy_setup(tmp_path)
    # No pyproject.toml here, so pip fails after the check: the check itself let the install start.
    result = _run(root, need_gb=0)
    assert "GB free" not in result.stderr
    assert (root / ".venv" / "bin" / "python").exists()
