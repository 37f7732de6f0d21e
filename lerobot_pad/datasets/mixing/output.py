"""What a co-training mixture holds: its features (the square main camera, the robot's other cameras
flagged, state, action, depth and the modality flags) and its normalisation statistics, rewritten from
LeRobot's per-episode stats so that state, action and depth span the robot episodes only."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
from lerobot.datasets.compute_stats import aggregate_stats
from lerobot.datasets.utils import serialize_dict
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_pad.atomic import write_text
from lerobot_pad.datasets.mixing.sources import Source, main_camera
from lerobot_pad.features import DEPTH, EXTRA_IS_PAD, POSE_IS_PAD, camera_is_pad

STATS = Path("meta") / "stats.json"


def _square(shape: Sequence[int], size: int) -> tuple[int, int, int]:
    channels = shape[2] if len(shape) == 3 else 3
    return (size, size, channels)


def mix_features(robot: Source, image_size: int) -> dict[str, dict[str, Any]]:
    """The features of the mixture: the square main camera (and the robot's other ones, flagged), the
    robot's state and action, the modality flags."""
    square = {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    features = {
        main_camera(robot): dict(square),
        **{camera: dict(square) for camera in robot.other_cameras},
        OBS_STATE: dict(robot.meta.features[OBS_STATE]),
        ACTION: dict(robot.meta.features[ACTION]),
        POSE_IS_PAD: {"dtype": "bool", "shape": (1,), "names": None},
        **{camera_is_pad(camera): {"dtype": "bool", "shape": (1,), "names": None} for camera in robot.other_cameras},
    }
    if DEPTH in robot.image_keys:
        depth = robot.meta.features[DEPTH]
        features[DEPTH] = {
            "dtype": "image",
            "shape": _square(depth["shape"], image_size),
            "names": depth["names"],
        }
        features[EXTRA_IS_PAD] = {"dtype": "bool", "shape": (1,), "names": None}
    for key in (OBS_STATE, ACTION):
        features[key]["shape"] = tuple(features[key]["shape"])
        features[key].pop("info", None)
    return features


def _episode_stats(root: Path) -> list[dict[str, dict[str, np.ndarray]]]:
    """LeRobot's per-episode stats of the dataset at `root`, in episode order (from meta/episodes)."""
    table = pq.read_table(sorted(str(p) for p in (root / "meta" / "episodes").glob("*/*.parquet")))
    columns = [name for name in table.column_names if name.startswith("stats/")]
    rows = table.select(["episode_index", *columns]).to_pylist()
    rows.sort(key=lambda row: row["episode_index"])
    stats = []
    for row in rows:
        episode: dict[str, dict[str, np.ndarray]] = {}
        for name in columns:
            _, feature, stat = name.split("/")
            episode.setdefault(feature, {})[stat] = np.asarray(row[name])
        stats.append(episode)
    return stats


def write_robot_only_stats(root: Path, keys: Sequence[str] = (OBS_STATE, ACTION, DEPTH)) -> dict[str, Any]:
    """Rewrites `root`/meta/stats.json: `keys` aggregated over the robot episodes (`pose_is_pad` never
    True), every other feature over all episodes, with LeRobot's `aggregate_stats`. Returns the stats."""
    per_episode = _episode_stats(root)
    stats = aggregate_stats(per_episode)
    robot = [ep for ep in per_episode if float(np.max(ep[POSE_IS_PAD]["max"])) == 0.0]
    if robot:
        robot_stats = aggregate_stats(robot)
        stats.update({key: robot_stats[key] for key in keys if key in robot_stats})
    write_text(root / STATS, json.dumps(serialize_dict(stats), indent=4, ensure_ascii=False))
    return stats
