"""The sources of a co-training mixture, read episode by episode (`Source`): the robot dataset's camera(s),
state, action and depth, or a video dataset's camera; the episodes taken per task; the frames each
episode contributes at the output's rate (every stride-th, or resampled to the robot's fps)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any, Literal

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import decode_video_frames
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE
from PIL import Image

from lerobot_pad.compat import DEFAULT_FEATURES
from lerobot_pad.datasets.mixing.plan import MixingError, SourceSpec
from lerobot_pad.datasets.writing import open_local
from lerobot_pad.features import DEPTH, EXTRA_IS_PAD, POSE_IS_PAD

READ_CHUNK = 64  # frames decoded at a time: bounds memory on long 480x480 episodes


def _open_dataset(spec: SourceSpec, video_backend: str) -> LeRobotDataset:
    if not (spec.root / "meta" / "info.json").is_file():
        raise MixingError(f"{spec.root} is not a LeRobot dataset (no meta/info.json); check the path.")
    return open_local(spec.repo_id, spec.root, MixingError, "repair or re-create it.", video_backend=video_backend)


def _pick_cameras(meta: Any, spec: SourceSpec, role: str, flag: str) -> list[str]:
    """The source's cameras, the main one first: the one `flag` names; else its only colour camera, or
    (the robot) all of its colour cameras."""
    cameras = list(meta.camera_keys)
    if spec.camera is not None:
        if spec.camera not in cameras:
            raise MixingError(f"{role} source {spec.root} has no camera {spec.camera!r}; it has {cameras}.")
        return [spec.camera]
    colour = [key for key in cameras if "depth" not in key]
    if not colour or (len(colour) > 1 and role != "robot"):
        raise MixingError(
            f"{role} source {spec.root} has {len(colour) or 'no'} colour cameras {colour}; "
            + (f"pick one with {flag}." if colour else "a source needs one.")
        )
    return colour


class Source:
    """An input dataset read episode by episode: the camera (and, for the robot, state, action, depth)."""

    def __init__(self, spec: SourceSpec, role: Literal["robot", "video"], video_backend: str,
                 resample_to: float | None = None):
        self.spec, self.role, self.video_backend = spec, role, video_backend
        self.resample_to = resample_to  # an output fps this source is resampled to (None: frame by frame)
        self.dataset = _open_dataset(spec, video_backend)
        meta = self.meta = self.dataset.meta
        flag = "--robot_camera" if role == "robot" else "--video_camera"
        self.camera, *self.other_cameras = _pick_cameras(meta, spec, role, flag)
        self.image_keys = [self.camera, *self.other_cameras]
        self.vector_keys: list[str] = []
        if role == "robot":
            missing = [key for key in (OBS_STATE, ACTION) if key not in meta.features]
            if missing:
                raise MixingError(f"The robot source {spec.root} has no {missing}: it must hold robot demos.")
            if POSE_IS_PAD in meta.features:
                raise MixingError(
                    f"The robot source {spec.root} is already a co-training mixture (it has {POSE_IS_PAD}); "
                    "mix from the original robot dataset."
                )
            self.vector_keys = [OBS_STATE, ACTION] + [k for k in (EXTRA_IS_PAD,) if k in meta.features]
            if DEPTH in meta.features and self.camera != DEPTH:
                self.image_keys.append(DEPTH)
        self.tasks = {
            int(i): str(task) for task, i in zip(meta.tasks.index, meta.tasks["task_index"], strict=True)
        }
        episodes = meta.episodes
        self.episode_ids = episodes_per_task(episodes["tasks"], spec.per_task, spec.skip_per_task)
        if not self.episode_ids:
            raise MixingError(f"{role} source {spec.root}: no episode is left after skipping {spec.skip_per_task} per task.")
        every = list(zip(episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True))
        self.ranges = [every[i] for i in self.episode_ids]  # the taken episodes, by position
        columns = ["index", "timestamp", "task_index", *self.vector_keys]
        columns += [key for key in self.image_keys if meta.features[key]["dtype"] == "image"]
        self._table = self.dataset.hf_dataset.with_format(None).select_columns(columns)

    @property
    def fps(self) -> int:
        return self.meta.fps

    @property
    def seconds_per_step(self) -> float:
        return 1 / self.resample_to if self.resample_to else self.spec.stride / self.fps

    def indices(self, episode: int) -> list[int]:
        """The stored frames (global indices) episode `episode` contributes, one per output step: every
        stride-th, or resampled to `resample_to` fps (the frame at or before each output step's time)."""
        start, end = self.ranges[episode]
        if not self.resample_to:
            return list(range(start, end, self.spec.stride))
        steps = max(1, math.floor((end - start) * self.resample_to / self.fps + 1e-9))
        return [start + min(end - start - 1, math.floor(j * self.fps / self.resample_to + 1e-9)) for j in range(steps)]

    def lengths(self) -> list[int]:
        """Frames each episode contributes (after the stride or the resampling)."""
        return [len(self.indices(episode)) for episode in range(len(self.ranges))]

    def fingerprint(self) -> dict[str, Any]:
        """What identifies this source in `meta/pad_mix.json`."""
        found = {
            "root": str(self.spec.root.resolve()),
            "repo_id": self.spec.repo_id,
            "camera": self.camera,
            "stride": self.spec.stride,
            "fps": self.fps,
            "episodes": len(self.ranges),
            "frames": int(self.meta.total_frames),
        }
        found |= {"other_cameras": self.other_cameras} if self.other_cameras else {}
        if self.spec.per_task is not None or self.spec.skip_per_task:
            found |= {"episodes_taken": self.episode_ids}
        return found | ({"resampled_to_fps": self.resample_to} if self.resample_to else {})

    def frames(self, episode: int) -> Iterator[dict[str, Any]]:
        """The frames of `episode` (every stride-th): PIL images, numpy vectors and the task string."""
        indices = self.indices(episode)
        video_keys = [key for key in self.image_keys if self.meta.features[key]["dtype"] == "video"]
        for offset in range(0, len(indices), READ_CHUNK):
            chunk = indices[offset : offset + READ_CHUNK]
            rows = self._table[chunk]
            if rows["index"] != chunk:
                raise MixingError(
                    f"{self.spec.root}: its frames are not stored in index order; re-create it."
                )
            images = {key: rows[key] for key in self.image_keys if key not in video_keys}
            for key in video_keys:
                images[key] = self._decode(key, self.episode_ids[episode], rows["timestamp"])
            for t in range(len(chunk)):
                frame = {key: images[key][t] for key in self.image_keys}
                frame.update({key: self._vector(key, rows[key][t]) for key in self.vector_keys})
                frame["task"] = self.tasks[int(rows["task_index"][t])]
                yield frame

    def _vector(self, key: str, value: Any) -> np.ndarray:
        feature = self.meta.features[key]  # (1,) features are stored as scalars
        return np.asarray(value, dtype=feature["dtype"]).reshape(feature["shape"])

    def _decode(self, key: str, episode: int, timestamps: list[float]) -> list[Image.Image]:
        start = self.meta.episodes[episode][f"videos/{key}/from_timestamp"]
        path = self.dataset.root / self.meta.get_video_file_path(episode, key)
        frames = decode_video_frames(
            path, [start + ts for ts in timestamps], self.dataset.tolerance_s, self.video_backend
        )
        pixels = (frames.clamp(0, 1) * 255).round().to(torch.uint8)
        return [Image.fromarray(image.permute(1, 2, 0).numpy()) for image in pixels]

    def dropped_features(self) -> list[str]:
        """Features of this source the mixture does not carry."""
        kept = {*self.image_keys, *(self.vector_keys if self.role == "robot" else ())}
        return [key for key in self.meta.features if key not in kept and key not in DEFAULT_FEATURES]


def main_camera(robot: Source) -> str:
    """The output key of the robot's main camera (and of every video frame): `observation.image` for a robot
    with one camera, its own key for a robot whose cameras are all kept."""
    return robot.camera if robot.other_cameras else OBS_IMAGE


def episodes_per_task(tasks: Sequence[Sequence[str]], per_task: int | None, skip_per_task: int) -> list[int]:
    """Indices of the episodes taken: per (first) task, in episode order, `skip_per_task` skipped, then up
    to `per_task` (None: all the others)."""
    seen: dict[str, int] = {}
    chosen = []
    for index, episode_tasks in enumerate(tasks):
        task = episode_tasks[0] if len(episode_tasks) else ""
        rank = seen[task] = seen.get(task, -1) + 1
        if rank >= skip_per_task and (per_task is None or rank < skip_per_task + per_task):
            chosen.append(index)
    return chosen
