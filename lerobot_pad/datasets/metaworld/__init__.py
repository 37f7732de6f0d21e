"""Meta-World expert demonstrations recorded through LeRobot's own Meta-World env into a LeRobotDataset.

The dataset holds what lerobot-eval --env.type=metaworld later shows a policy (the corner2 image, the
4-d state, the 4-d action, the env's task strings, at 80 fps), as lerobot/metaworld_mt50 does, and
optionally the same camera's depth (`DEPTH` of lerobot_pad.features). Modules, one idea each:
`recording` (env, expert, worker pool), `writer` (features, resumable appending), `summary` (tallies,
report, progress bars), `collect` (a run). The command line is lerobot_pad.cli.collect_metaworld.

Importing this package imports neither mujoco nor metaworld (see `recording`).
"""

from lerobot_pad.datasets.metaworld.collect import CollectConfig, collect
from lerobot_pad.datasets.metaworld.recording import (
    DEPTH_FAR,
    DEPTH_NEAR,
    ENV_FPS,
    ENV_IMAGE_SIZE,
    BlackFrameError,
    EpisodeRequest,
    ExpertRecorder,
    RecordedEpisode,
    RecordingSettings,
    SlotResult,
    depth_frame,
    episode_seed,
    record_slots,
    resize_image,
    zbuffer_to_metres,
)
from lerobot_pad.datasets.metaworld.summary import CollectionSummary, TaskTally
from lerobot_pad.datasets.metaworld.writer import (
    ROBOT_TYPE,
    SUCCESS,
    TASK_ID,
    CollectionError,
    DatasetMismatchError,
    metaworld_features,
)
from lerobot_pad.metaworld.constants import DEFAULT_REPO_ID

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
