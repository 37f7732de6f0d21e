"""One co-training LeRobotDataset from a robot dataset and action-free video datasets, for PAD.

PAD co-trains one denoiser on robot demonstrations and on video without actions (the authors sample
robot:video 70:30 and multiply the pose loss of video samples by 0). `lerobot-train` takes one dataset,
samples its frames uniformly and has no weighted sampler, and LeRobot's `merge_datasets` keeps only the
features all inputs share, so this module writes the mixture as one dataset:

    lerobot-pad-mix-datasets --robot data/metaworld_easy --video data/bridge=local/bridge \\
        --dataset.root data/mix --dataset.repo_id local/mix --robot_fraction 0.7 --image_size 64

`plan` holds the request and the plan (pure Python), `sources` reads the input datasets, `output` says
what the mixture holds (its features and statistics) and `job` writes it. Every public name is importable
from here; those of the modules that need LeRobot load on first use, so that the CLI answers --help
without it.
"""

from __future__ import annotations

import importlib

from lerobot_pad.datasets.mixing.plan import (  # noqa: F401 (the package's names)
    FRACTION_TOLERANCE,
    ROBOT,
    MixConfig,
    MixingError,
    MixPlan,
    MixSettings,
    PlanMismatchError,
    PlannedEpisode,
    SourceSpec,
    plan_mix,
)

_LAZY = {
    "READ_CHUNK": "sources", "Source": "sources", "main_camera": "sources",
    "STATS": "output", "mix_features": "output", "write_robot_only_stats": "output",
    "MIX_INFO": "job", "PLAN_COLUMNS": "job", "MixSummary": "job", "MixJob": "job", "mix_datasets": "job",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"lerobot_pad.datasets.mixing.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'lerobot_pad.datasets.mixing' has no attribute {name!r}")
