"""What the project's dataset writers (Meta-World collector, Bridge converter, mixer, generated datasets)
share: finding the dataset already at their output, its feature signature, opening it with the local cause
of a failure (LeRobot falls back to the Hub when local files do not load, and its error then hides why),
saving one whole episode quietly, and writing a generated dataset in one go. Appending and closing are
`lerobot_pad.compat.resume_dataset` / `finish_dataset`."""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.utils import SuppressProgressBars
from tqdm import tqdm

from lerobot_pad.compat import DEFAULT_FEATURES, load_info
from lerobot_pad.thread_priority import scheduling_policy_kept


def feature_signature(features: dict[str, dict[str, Any]]) -> dict[str, tuple]:
    """{key: (dtype, shape, names)} of the features a writer chose (LeRobot's own index columns left out)."""
    return {
        key: (ft["dtype"], tuple(ft["shape"]), ft.get("names"))
        for key, ft in features.items()
        if key not in DEFAULT_FEATURES
    }


def open_local(repo_id: str, root: Path, error: type[Exception], advice: str, **kwargs: Any) -> LeRobotDataset:
    """LeRobotDataset(repo_id, root=root, **kwargs), or `error` naming the local cause and `advice`."""
    try:
        return LeRobotDataset(repo_id, root=root, **kwargs)
    except Exception as err:
        cause: BaseException = err
        while cause.__context__ is not None:  # the Hub fallback's error hides the local one
            cause = cause.__context__
        raise error(
            f"The LeRobot dataset at {root} does not load ({type(cause).__name__}: {cause}); {advice}"
        ) from err


def existing_info(root: Path, error: type[Exception]) -> dict[str, Any] | None:
    """The info.json of the LeRobot dataset at `root`; None when `root` is absent or an empty folder.

    Raises:
        error: `root` holds something that is not a LeRobot dataset.
    """
    if not root.exists() or (root.is_dir() and not any(root.iterdir())):
        return None
    if not (root / "meta" / "info.json").is_file():
        raise error(f"{root} exists and is not a LeRobot dataset; nothing was written. Pick a new or empty "
                    "--dataset.root.")
    return load_info(root)


def save_episode(dataset: LeRobotDataset) -> None:
    """`dataset.save_episode()` without the per-episode "Map" bars of `datasets`, which garble ours, and
    without the real-time scheduling its video encoder can leave behind (lerobot_pad.thread_priority)."""
    with SuppressProgressBars(), scheduling_policy_kept():
        dataset.save_episode()


def write_generated(
    root: str | Path,
    repo_id: str,
    fps: int,
    features: dict[str, dict[str, Any]],
    episodes: int,
    episode_frames: Callable[[int], Iterable[dict[str, Any]]],
    overwrite: bool = False,
    desc: str = "episodes",
    **create: Any,
) -> LeRobotDataset:
    """A generated LeRobotDataset written at `root` (images stored as PNG frames): episode i holds the
    frames `episode_frames(i)` yields. An existing `root` is replaced only with `overwrite`."""
    root = Path(root)
    if root.exists():
        if not overwrite:
            raise FileExistsError(f"{root} exists; pass overwrite=True (--overwrite) to replace it.")
        shutil.rmtree(root)
    dataset = LeRobotDataset.create(repo_id, fps, features, root=root, use_videos=False, **create)
    for episode in tqdm(range(episodes), desc=desc, unit="episode"):
        for frame in episode_frames(episode):
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return dataset
