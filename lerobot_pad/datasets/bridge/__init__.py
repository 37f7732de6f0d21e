"""BridgeData-v2 -> LeRobotDataset: `raw` reads the raw release (pure NumPy and PIL), `conversion` writes the
dataset. Every public name of both is importable from here; `conversion`'s load on first use, so that
reading the tree (and the CLI's --help) does not import LeRobot.

Bridge already in LeRobot format: community copies on the Hub (256 px, 5 fps, often empty task
strings) can be used directly. A v3 copy (meta/info.json `"codebase_version": "v3.0"`) trains as it is:
`lerobot-train --dataset.repo_id=<user>/<copy> --dataset.root=<folder>`: every camera reaches PAD
(choose some with `--policy.cameras`); a frame whose `<name>_is_pad` flag is True has that camera
masked. A v2.1 copy goes through LeRobot's own converter,
in place (the old files are kept as `<name>_old`):
`python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=<user>/<copy> --root=<parent>
--push-to-hub=false`, where `<parent>/<user>/<copy>` is the local copy (without --root it downloads
from the Hub). A v2.0 copy first needs an earlier LeRobot release's
lerobot.datasets.v21.convert_dataset_v20_to_v21 (0.4.4 ships none). To use such a copy as
video-only data for PAD (no pose, no action), pass it as a --video source of lerobot-pad-mix-datasets,
which writes its frames with pose_is_pad True (zero state and action) mixed with robot data; a dataset
of this converter can go there too.
"""

from __future__ import annotations

import importlib

from lerobot_pad.datasets.bridge.config import BridgeOutput, ConvertConfig  # noqa: F401 (the package's names)
from lerobot_pad.datasets.bridge.raw import (  # noqa: F401 (the package's names)
    DATE_FORMAT,
    DEFAULT_CAMERA,
    DEFAULT_REPO_ID,
    FPS,
    LATENCY_FIXED_ON,
    POSE_DIM,
    POSE_NAMES,
    ROBOT_TYPE,
    BridgeError,
    ReadResult,
    ReadSettings,
    Skip,
    Trajectory,
    TrajectorySkipped,
    TrajectorySource,
    UnsafePickleError,
    align,
    find_trajectories,
    frame_files,
    load_pickle,
    natural_key,
    read_actions,
    read_full_state,
    read_image,
    read_instruction,
    read_or_skip,
    read_trajectories,
    read_trajectory,
)

_CONVERT = ("SETTINGS_FILE", "SOURCES_FILE", "SKIPPED_FILE", "IMAGE_WRITER_THREADS", "DatasetMismatchError",
            "bridge_features", "ConversionSummary", "convert")


def __getattr__(name: str):
    if name in _CONVERT:
        return getattr(importlib.import_module("lerobot_pad.datasets.bridge.conversion"), name)
    raise AttributeError(f"module 'lerobot_pad.datasets.bridge' has no attribute {name!r}")
