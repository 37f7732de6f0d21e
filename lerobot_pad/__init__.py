"""PAD (Prediction with Action, NeurIPS 2024) as a LeRobot policy plugin.

Importing `PadConfig` registers the policy type "pad" with LeRobot, so `lerobot-train --policy.type=pad`
and `lerobot-eval --policy.path=<checkpoint>` find it (LeRobot's plugin discovery imports
`lerobot_policy_pad`, which imports these names). The names load on first use, so that the data and
picture commands do not pay for importing the policy.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from lerobot_pad.configuration_pad import PadConfig
    from lerobot_pad.modeling_pad import PadPolicy
    from lerobot_pad.processor_pad import make_pad_pre_post_processors

_HOMES = {
    "PadConfig": "lerobot_pad.configuration_pad",
    "PadPolicy": "lerobot_pad.modeling_pad",
    "make_pad_pre_post_processors": "lerobot_pad.processor_pad",
}
__all__ = ["PadConfig", "PadPolicy", "make_pad_pre_post_processors"]
try:
    __version__ = version("lerobot_policy_pad")  # the one version string: pyproject.toml's
except PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "0+unknown"


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'lerobot_pad' has no attribute {name!r}")
