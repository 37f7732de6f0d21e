"""The lab's tests reuse the plugin's test helpers (tiny configs, demo checkpoints, fixtures): the plugin's
tests/conftest.py is loaded under a name of its own and its names are re-exported here, so that both a lab
test's `from conftest import ...` and the plugin test modules a lab test imports find them; its test
folder joins the import path for those modules."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

PLUGIN_TESTS = Path(__file__).resolve().parents[2] / "tests"
if str(PLUGIN_TESTS) not in sys.path:
    sys.path.append(str(PLUGIN_TESTS))

_spec = importlib.util.spec_from_file_location("lerobot_pad_plugin_conftest", PLUGIN_TESTS / "conftest.py")
_plugin = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = _plugin
_spec.loader.exec_module(_plugin)
globals().update({name: value for name, value in vars(_plugin).items() if not name.startswith("__")})
