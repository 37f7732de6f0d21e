"""Every console script answers --help without importing LeRobot or torch (seconds, not a minute),
and lists its own flags."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

SCRIPTS = {e.name: e.value for e in distribution("lerobot_policy_pad").entry_points if e.group == "console_scripts"}
# draccus CLIs over LeRobot's config classes: their --help is built from those classes
NEEDS_LEROBOT = {"lerobot-pad-cache-latents", "lerobot-pad-import-checkpoint"}

PROBE = """
import sys
sys.argv = [{name!r}, "--help"]
from {module} import {function} as main
try:
    main()
except SystemExit as end:
    assert end.code in (0, None), end.code
heavy = sorted(m for m in ("torch", "lerobot", "mujoco", "transformers") if m in sys.modules)
print("HEAVY=" + ",".join(heavy))
"""


@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - NEEDS_LEROBOT))
def test_help_needs_neither_lerobot_nor_torch(name):
    module, function = SCRIPTS[name].split(":")
    result = subprocess.run([sys.executable, "-c", PROBE.format(name=name, module=module, function=function)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("HEAVY="), result.stdout[-500:]
    assert "usage" in result.stdout.lower() or "--" in result.stdout


def test_the_wrappers_list_their_own_flags():
    for name, flag in (("lerobot-pad-eval", "--episode_log"), ("lerobot-pad-eval", "--max_episodes_rendered"),
                       ("lerobot-pad-train", "--checkpoint_cpu_minutes")):
        out = subprocess.run([str(Path(sys.executable).with_name(name)), "--help"], capture_output=True, text=True,
                             timeout=120).stdout
        assert flag in out and "--help` lists them" in out, (name, out[-500:])


def test_the_offline_tools_take_lerobots_flag_names():
    """--policy.path / --dataset.root / --dataset.repo_id, as lerobot-train and lerobot-eval name them,
    and the older --checkpoint / --dataset_root / --repo_id."""
    from lerobot_pad.cli import evaluate_dataset, imagine

    for parser in (imagine._parser(), evaluate_dataset._parser()):
        lerobot = parser.parse_args(["--policy.path=ckpt", "--dataset.root=data", "--dataset.repo_id=me/d"])
        ours = parser.parse_args(["--checkpoint=ckpt", "--dataset_root=data", "--repo_id=me/d"])
        for args in (lerobot, ours):
            assert (str(args.checkpoint), str(args.dataset_root), args.repo_id) == ("ckpt", "data", "me/d")
