"""The LeRobotDataset the collector writes: its features, and appending whole episodes to it safely.

The features and the task strings are those of the public dataset lerobot/metaworld_mt50, at the env's
80 fps, plus the optional depth camera. An existing dataset is appended to only when it has the same
features and instructions; each task's saved episodes are counted so a rerun records only the missing
ones. The caller writes one episode at a time (`write_episode`, with interrupts deferred) and finishes
with `close_dataset`, which leaves a dataset that loads and holds only the episodes saved whole.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE, REWARD

from lerobot_pad.compat import finish_dataset
from lerobot_pad.datasets.metaworld.recording import ENV_FPS, RecordedEpisode
from lerobot_pad.datasets.writing import existing_info, feature_signature, open_local, save_episode
from lerobot_pad.features import DEPTH
from lerobot_pad.metaworld.tasks import ALL_TASKS, TASK_NAME_TO_ID

ROBOT_TYPE = "metaworld"  # as in lerobot/metaworld_mt50
SUCCESS = "next.success"
TASK_ID = "task_id"


class CollectionError(RuntimeError):
    """A problem with the collector's input or surroundings, with a message that says how to fix it."""


class DatasetMismatchError(CollectionError):
    """The output folder holds something this run must not append to."""


def metaworld_features(
    image_size: int, video: bool = False, depth: bool = False
) -> dict[str, dict[str, Any]]:
    """The dataset features, those of lerobot/metaworld_mt50 with (H, W, 3) images of `image_size`.

    observation.environment_state is the env's raw 39-d observation (what the scripted expert reads) and
    task_id LeRobot's Meta-World task id (`TASK_NAME_TO_ID`), which also tells the tasks of a dataset
    apart when several share an instruction.

    With `depth`, `DEPTH` holds the camera's depth (`recording.depth_frame`, in [0, 1]) in all three
    channels of an (H, W, 3) image: LeRobot 0.4.4 writes and computes statistics of 3-channel images only
    (its image writer rejects (H, W, 1) arrays). It stays PNG frames (lossless) with `video` too, where a
    lossy codec would blur it. LeRobotDataset gives it back as a (3, H, W) float tensor, channels equal.
    """
    image = {"shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    features = {
        OBS_IMAGE: {"dtype": "video" if video else "image", **image},
        OBS_STATE: {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "gripper"]},
        OBS_ENV_STATE: {"dtype": "float32", "shape": (39,), "names": None},
        ACTION: {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "gripper"]},
        REWARD: {"dtype": "float32", "shape": (1,), "names": None},
        SUCCESS: {"dtype": "bool", "shape": (1,), "names": None},
        TASK_ID: {"dtype": "int16", "shape": (1,), "names": None},
    }
    if depth:
        features[DEPTH] = {"dtype": "image", **image}
    return features


def create_dataset(
    repo_id: str, root: Path, features: dict[str, dict[str, Any]], image_writer_threads: int
) -> LeRobotDataset:
    """A new, empty dataset at `root` (which must not exist)."""
    use_videos = any(ft["dtype"] == "video" for ft in features.values())
    return LeRobotDataset.create(
        repo_id,
        fps=ENV_FPS,
        features=features,
        root=root,
        robot_type=ROBOT_TYPE,
        use_videos=use_videos,
        image_writer_threads=image_writer_threads,
    )


def open_existing_dataset(
    repo_id: str, root: Path, features: dict[str, dict[str, Any]]
) -> LeRobotDataset | None:
    """The dataset at `root` to append to, None when there is none (or one without episodes).

    Raises:
        DatasetMismatchError: `root` holds something else, a dataset with other features, or one that
            does not load.
    """
    info = _existing_dataset_info(root, features)
    if info is None or info["total_episodes"] == 0:
        return None
    return open_local(
        repo_id, root, DatasetMismatchError,
        "probably left by a run killed with SIGKILL or out of disk; nothing was written. Move it away or pick "
        "another --dataset.root.",
    )


def _existing_dataset_info(root: Path, features: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The info.json of the dataset at `root` (None: no dataset there, `root` absent or empty).

    Raises:
        DatasetMismatchError: `root` holds something else, or a dataset with other features or fps.
    """
    info = existing_info(root, DatasetMismatchError)
    if info is None:
        return None
    expected, found = feature_signature(features), feature_signature(info["features"])
    if expected != found or info["fps"] != ENV_FPS:
        differences = [
            f"{key}: found {found.get(key, 'nothing')}, this run writes {expected.get(key, 'nothing')}"
            for key in sorted(set(expected) | set(found))
            if expected.get(key) != found.get(key)
        ]
        if info["fps"] != ENV_FPS:
            differences.append(f"fps: found {info['fps']}, this run writes {ENV_FPS}")
        raise DatasetMismatchError(
            f"{root} holds a dataset with other features, so this run will not append to it and wrote "
            f"nothing ({'; '.join(differences)}). Rerun with the --image_size / --video / --depth it was "
            "collected with, or pick another --dataset.root."
        )
    return info


def saved_episodes_per_task(dataset: LeRobotDataset, instructions: dict[str, str]) -> dict[str, int]:
    """How many episodes of each Meta-World task `dataset` holds, checking their instructions.

    Raises:
        DatasetMismatchError: A task's episodes carry another instruction than this run's.
    """
    frames = dataset.hf_dataset.data  # the arrow table: reading two integer columns loads no image
    episode_of_frame = frames.column("episode_index").to_numpy()
    task_id_of_frame = frames.column(TASK_ID).to_numpy()
    episode_indices, first_frames = np.unique(episode_of_frame, return_index=True)
    task_of_episode = {
        int(episode): ALL_TASKS[int(task_id_of_frame[frame])]
        for episode, frame in zip(episode_indices, first_frames, strict=True)
    }
    counts = dict.fromkeys(ALL_TASKS, 0)
    for episode, labels in zip(
        dataset.meta.episodes["episode_index"], dataset.meta.episodes["tasks"], strict=True
    ):
        task = task_of_episode[episode]
        counts[task] += 1
        if task in instructions and list(labels) != [instructions[task]]:
            raise DatasetMismatchError(
                f"The {task} episodes in {dataset.root} are labelled {list(labels)}, this run would label "
                f"them {instructions[task]!r}; nothing was written. Rerun with the --instruction the dataset "
                "was collected with, or pick another --dataset.root."
            )
    return counts


def write_episode(dataset: LeRobotDataset, episode: RecordedEpisode, instruction: str) -> None:
    """Adds the frames of `episode` and saves it; run it where an interrupt is deferred."""
    task_id = np.array([TASK_NAME_TO_ID[episode.task]], dtype=np.int16)
    for t in range(episode.num_frames):
        frame = {
            OBS_IMAGE: episode.images[t],
            OBS_STATE: episode.states[t],
            OBS_ENV_STATE: episode.environment_states[t],
            ACTION: episode.actions[t],
            REWARD: episode.rewards[t : t + 1],
            SUCCESS: episode.successes[t : t + 1],
            TASK_ID: task_id,
            "task": instruction,
        }
        if episode.depths is not None:
            frame[DEPTH] = np.repeat(episode.depths[t][..., None], 3, axis=-1)
        dataset.add_frame(frame)
    save_episode(dataset)


def close_dataset(dataset: LeRobotDataset) -> None:
    """Finishes the image writes, closes the parquet files and drops unsaved frames' temporary images."""
    finish_dataset(dataset)
    # Saved episodes' frames live in the parquet files (images) or videos; what is left is temporary.
    shutil.rmtree(dataset.root / "images", ignore_errors=True)
