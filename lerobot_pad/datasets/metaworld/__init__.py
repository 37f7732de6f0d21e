"""Meta-World expert demonstrations recorded through LeRobot's own Meta-World env into a LeRobotDataset.

The dataset holds what lerobot-eval --env.type=metaworld later shows a policy (the corner2 image, the
4-d state, the 4-d action, the env's task strings, at 80 fps), as lerobot/metaworld_mt50 does, and
optionally the same camera's depth (`DEPTH` of lerobot_pad.features). Modules, one idea each:
`recording` (env, expert, worker pool), `writer` (features, resumable appending), `summary` (tallies,
report, progress bars), `collect` (a run). The command line is lerobot_pad.cli.collect_metaworld.

Importing this package imports neither LeRobot, mujoco nor metaworld (see `recording`).
"""

from __future__ import annotations

import importlib

from lerobot_pad.datasets.metaworld.config import CollectConfig, CollectOutput
from lerobot_pad.metaworld.constants import DEFAULT_REPO_ID, DEPTH_FAR, DEPTH_NEAR, ENV_IMAGE_SIZE

# The other names load on first use, so that the settings (and the CLI's --help) do not import LeRobot.
_LAZY = {
    "collect": "collect",
    "ENV_FPS": "recording", "BlackFrameError": "recording", "EpisodeRequest": "recording",
    "ExpertRecorder": "recording", "RecordedEpisode": "recording", "RecordingSettings": "recording",
    "SlotResult": "recording", "depth_frame": "recording", "episode_seed": "recording", "record_slots": "recording",
    "resize_image": "recording", "zbuffer_to_metres": "recording",
    "CollectionSummary": "summary", "TaskTally": "summary",
    "ROBOT_TYPE": "writer", "SUCCESS": "writer", "TASK_ID": "writer", "CollectionError": "writer",
    "DatasetMismatchError": "writer", "metaworld_features": "writer",
}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f"lerobot_pad.datasets.metaworld.{_LAZY[name]}"), name)
        globals()[name] = value  # also over the submodule `collect`, which importing it set here
        return value
    raise AttributeError(f"module 'lerobot_pad.datasets.metaworld' has no attribute {name!r}")


__all__ = [
    "DEFAULT_REPO_ID",
    "DEPTH_FAR",
    "DEPTH_NEAR",
    "ENV_FPS",
    "ENV_IMAGE_SIZE",
    "ROBOT_TYPE",
    "SUCCESS",
    "TASK_ID",
    "BlackFrameError",
    "CollectConfig",
    "CollectOutput",
    "CollectionError",
    "CollectionSummary",
    "DatasetMismatchError",
    "EpisodeRequest",
    "ExpertRecorder",
    "RecordedEpisode",
    "RecordingSettings",
    "SlotResult",
    "TaskTally",
    "collect",
    "depth_frame",
    "episode_seed",
    "metaworld_features",
    "record_slots",
    "resize_image",
    "zbuffer_to_metres",
]
