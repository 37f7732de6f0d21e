"""The BridgeData-v2 raw release -> a LeRobotDataset (v3): one episode per trajectory, one frame per
observation (what is read: `bridge.raw`).

Output (LeRobot 0.4.4, fps 5, robot_type widowx): `observation.image` (the camera, (H, W, 3); native
size, or squashed to SxS with Lanczos as the official numpy converter squashes, --image_size S),
`observation.state` (7), `action` (7), the instruction as task, and `pose_is_pad` (bool (1,),
`lerobot_pad.features.POSE_IS_PAD`). "Video only" (--video_only) = the pose modality is marked padding:
pose_is_pad True, observation.state and action zeros of their sizes. The zero placeholders keep the
features LeRobot (stats, train loop) and PAD (which pads and masks the pose token of such frames) need,
so both read a video-only dataset unchanged. The episodes are the same in both modes. Next to LeRobot's
files, meta/ holds:
- bridge_conversion.json: the settings (camera, image size, video only, storage); a rerun must match.
- bridge_sources.jsonl: one line per episode, in order: episode_index, the raw trajectory path relative
  to --raw_dir, frames, latency shift, instruction(s). A rerun skips the trajectories listed there.
- bridge_skipped.jsonl: the trajectories (and collections) the last run did not convert, with a kind
  and the reason; the report printed at the end lists them too.

Resuming: trajectories are taken in natural path order; rerunning the same command converts those not
yet in bridge_sources.jsonl (skipped ones are examined again), so an interrupted and resumed conversion
ends with the dataset an uninterrupted one writes. Ctrl-C or SIGTERM stops after the episode being
written and leaves a dataset that loads; only SIGKILL can leave a broken one. Worker processes read and
decode trajectories; the main process alone writes.

Speed: LeRobot's writer is the bottleneck, not reading; --encode_videos (AV1) writes faster than PNG
frames and is what the full release needs (docs/tools.md has the measured rates).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections import Counter
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE
from tqdm import tqdm

from lerobot_pad.atomic import write_text
from lerobot_pad.compat import finish_dataset, resume_dataset
from lerobot_pad.datasets.bridge.config import ConvertConfig
from lerobot_pad.datasets.bridge.raw import (
    FPS,
    POSE_DIM,
    POSE_NAMES,
    ROBOT_TYPE,
    BridgeError,
    ReadSettings,
    Skip,
    Trajectory,
    TrajectorySkipped,
    find_trajectories,
    read_trajectories,
)
from lerobot_pad.datasets.interrupts import InterruptGuard
from lerobot_pad.datasets.writing import existing_info, feature_signature, open_local, save_episode
from lerobot_pad.features import POSE_IS_PAD

logger = logging.getLogger(__name__)

SETTINGS_FILE = "meta/bridge_conversion.json"
SOURCES_FILE = "meta/bridge_sources.jsonl"
SKIPPED_FILE = "meta/bridge_skipped.jsonl"
IMAGE_WRITER_THREADS = 4


class DatasetMismatchError(BridgeError):
    """The output folder holds something this run must not append to."""


def bridge_features(image_shape: tuple[int, int, int], encode_videos: bool = False) -> dict[str, dict]:
    """The dataset features, with `observation.image` of (H, W, 3) `image_shape`."""
    return {
        OBS_IMAGE: {
            "dtype": "video" if encode_videos else "image",
            "shape": tuple(image_shape),
            "names": ["height", "width", "channels"],
        },
        OBS_STATE: {"dtype": "float32", "shape": (POSE_DIM,), "names": POSE_NAMES},
        ACTION: {"dtype": "float32", "shape": (POSE_DIM,), "names": POSE_NAMES},
        POSE_IS_PAD: {"dtype": "bool", "shape": (1,), "names": None},
    }


@dataclass
class ConversionSummary:
    """What a conversion run did."""

    root: Path
    found: int = 0
    existing_episodes: int = 0
    to_convert: int = 0
    episodes_saved: int = 0
    frames_saved: int = 0
    skips: list[Skip] = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False
    skipped_file: Path | None = None

    def report(self, max_listed: int = 50) -> str:
        """A human-readable account: episodes, speed, the skipped trajectories and what to do next."""
        rate = self.frames_saved / self.seconds if self.seconds > 0 else 0.0
        lines = [
            (
                f"{'Interrupted' if self.interrupted else 'Done'}: {self.episodes_saved} episodes "
                f"({self.frames_saved} frames) written to {self.root} in {self.seconds:.1f} s "
                f"({rate:.1f} frames/s); {self.existing_episodes} were there before, {self.found} "
                f"trajectories found, {self.to_convert} to convert."
            )
        ]
        if self.skips:
            kinds = Counter(skip.kind for skip in self.skips)
            lines.append(
                f"Skipped {len(self.skips)}: " + ", ".join(f"{n} {kind}" for kind, n in sorted(kinds.items()))
            )
            lines += [f"  {skip.name}: {skip.reason}" for skip in self.skips[:max_listed]]
            if len(self.skips) > max_listed:
                lines.append(f"  ... and {len(self.skips) - max_listed} more")
            if self.skipped_file is not None:
                lines.append(f"The list with reasons: {self.skipped_file}")
        if self.interrupted:
            lines.append("Run the same command again to convert the rest.")
        return "\n".join(lines)


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    write_text(path, "".join(json.dumps(row) + "\n" for row in rows))


class _BridgeWriter:
    """The dataset being written: opened or created (at the first trajectory), one whole episode at a time."""

    def __init__(self, config: ConvertConfig):
        self.config = config
        self.root = config.dataset_root
        self.dataset: LeRobotDataset | None = None
        self.image_shape: tuple[int, int, int] | None = None
        self.written: set[str] = set()
        self.created = False
        self.appending = False  # the dataset is open to append episodes (created or resumed)
        self.root_existed = self.root.exists()
        self._open_existing()

    def _open_existing(self) -> None:
        """Opens the dataset at `root` to append to, after checking it was written with these settings.

        Raises:
            DatasetMismatchError: `root` holds something else, a dataset with other features or settings,
                or one that does not load.
        """
        root = self.root
        info = existing_info(root, DatasetMismatchError)
        if info is None:
            return
        if info["total_episodes"] == 0:  # left by a killed run before its first episode
            shutil.rmtree(root)
            return
        found_settings = (
            json.loads((root / SETTINGS_FILE).read_text()) if (root / SETTINGS_FILE).is_file() else None
        )
        if found_settings is None:
            raise DatasetMismatchError(
                f"{root} holds a LeRobot dataset this converter did not write (no {SETTINGS_FILE}); nothing was "
                "written. Pick another --dataset.root."
            )
        if found_settings != self.config.settings:
            raise DatasetMismatchError(
                f"{root} was converted with {found_settings}, this run asks for {self.config.settings}; nothing "
                "was written. Rerun with the options it was converted with, or pick another --dataset.root."
            )
        shape = tuple(info["features"].get(OBS_IMAGE, {}).get("shape", ()))
        expected = feature_signature(bridge_features(shape, self.config.encode_videos))  # type: ignore[arg-type]
        found = feature_signature(info["features"])
        if expected != found or info["fps"] != FPS:
            raise DatasetMismatchError(
                f"{root} holds a dataset with other features or fps ({found}, fps {info['fps']}); nothing was "
                "written. Pick another --dataset.root."
            )
        dataset = open_local(
            self.config.dataset.repo_id, root, DatasetMismatchError,
            "probably left by a run killed with SIGKILL or out of disk; nothing was written. Move it away or "
            "pick another --dataset.root.",
        )
        sources = _read_jsonl(root / SOURCES_FILE)
        if len(sources) < dataset.num_episodes:
            raise DatasetMismatchError(
                f"{root / SOURCES_FILE} lists {len(sources)} trajectories but the dataset holds "
                f"{dataset.num_episodes} episodes, so this run cannot tell which are converted; nothing was "
                "written. Pick another --dataset.root."
            )
        if len(sources) > dataset.num_episodes:  # episodes lost by a killed run: convert them again
            sources = sources[: dataset.num_episodes]
            _write_jsonl(root / SOURCES_FILE, sources)
        self.dataset = dataset
        self.image_shape = shape  # type: ignore[assignment]
        self.written = {row["path"] for row in sources}

    @property
    def num_episodes(self) -> int:
        return self.dataset.num_episodes if self.dataset is not None else 0

    def _ensure_dataset(self, image_shape: tuple[int, int, int]) -> LeRobotDataset:
        if self.dataset is None:
            if self.root.exists():  # empty
                shutil.rmtree(self.root)
            self.dataset = LeRobotDataset.create(
                self.config.dataset.repo_id,
                fps=FPS,
                features=bridge_features(image_shape, self.config.encode_videos),
                root=self.root,
                robot_type=ROBOT_TYPE,
                use_videos=self.config.encode_videos,
                image_writer_threads=IMAGE_WRITER_THREADS,
            )
            (self.root / SETTINGS_FILE).write_text(json.dumps(self.config.settings, indent=2) + "\n")
            self.image_shape = image_shape
            self.created = True
        elif not self.created and not self.appending:  # opened to read what it holds: reopen to append
            self.dataset = resume_dataset(self.config.dataset.repo_id, self.root, IMAGE_WRITER_THREADS)
            self.appending = True
        return self.dataset

    def check(self, trajectory: Trajectory) -> None:
        """Raises TrajectorySkipped when `trajectory`'s frames do not fit the dataset."""
        shape = trajectory.images.shape[1:]
        if self.image_shape is not None and shape != self.image_shape:
            raise TrajectorySkipped(
                "image_size",
                f"frames of {shape[1]}x{shape[0]}, the dataset's are {self.image_shape[1]}x{self.image_shape[0]}; "
                "convert with --image_size S to squash every trajectory to SxS",
            )

    def write(self, trajectory: Trajectory) -> None:
        """Writes `trajectory` as the next episode and records its source; all or nothing."""
        dataset = self._ensure_dataset(trajectory.images.shape[1:])  # type: ignore[arg-type]
        video_only = self.config.video_only
        zeros = np.zeros(POSE_DIM, dtype=np.float32)
        pose_is_pad = np.array([video_only], dtype=bool)
        episode_index = dataset.num_episodes
        try:
            for t in range(trajectory.num_frames):
                dataset.add_frame(
                    {
                        OBS_IMAGE: trajectory.images[t],
                        OBS_STATE: zeros if video_only else trajectory.states[t],
                        ACTION: zeros if video_only else trajectory.actions[t],
                        POSE_IS_PAD: pose_is_pad,
                        "task": trajectory.instruction,
                    }
                )
            save_episode(dataset)
        except BaseException:
            if dataset.num_episodes == episode_index:  # not saved: drop the buffered frames and images
                dataset.clear_episode_buffer()
            raise
        row = {
            "episode_index": episode_index,
            "path": trajectory.source.name,
            "frames": trajectory.num_frames,
            "latency_shift": trajectory.source.latency_shift,
            "instruction": trajectory.instruction,
            "instructions": trajectory.instructions,
        }
        with open(self.root / SOURCES_FILE, "a") as file:
            file.write(json.dumps(row) + "\n")
            file.flush()
            os.fsync(file.fileno())
        self.written.add(trajectory.source.name)

    def close(self, skips: list[Skip]) -> Path | None:
        """Finishes the dataset and writes the skip list; removes a dataset this run created empty.

        Returns the skip list's path (None when no dataset is left).
        """
        if self.dataset is not None:
            finish_dataset(self.dataset)
            # Saved episodes' frames live in the parquet files (images) or videos; what is left is temporary.
            shutil.rmtree(self.root / "images", ignore_errors=True)
        if self.created and self.dataset is not None and self.dataset.num_episodes == 0:
            shutil.rmtree(self.root, ignore_errors=True)
            if self.root_existed:
                self.root.mkdir()
            return None
        if self.dataset is None:
            return None
        path = self.root / SKIPPED_FILE
        _write_jsonl(path, [{"path": s.name, "kind": s.kind, "reason": s.reason} for s in skips])
        return path


def convert(config: ConvertConfig) -> ConversionSummary:
    """Converts the trajectories under `config.raw_dir` not yet in the dataset at `config.dataset_root`.

    Checks the settings and an existing dataset before writing anything. Bad trajectories are skipped
    and listed in the summary (and meta/bridge_skipped.jsonl). An interrupt (SIGINT, SIGTERM) stops the
    run after the episode being written; the dataset then holds every complete episode and loads, and
    the summary says `interrupted`. Any other error propagates after the same cleanup. A run that saves
    no episode into a new dataset leaves no dataset behind.

    Raises:
        BridgeError: A setting is out of range, --raw_dir is not a folder, or the output folder holds
            something this run must not append to.
    """
    config.validate()
    sources, folder_skips = find_trajectories(config.raw_dir)
    if config.max_trajectories is not None:
        sources = sources[: config.max_trajectories]
    writer = _BridgeWriter(config)
    todo = [source for source in sources if source.name not in writer.written]
    summary = ConversionSummary(
        root=writer.root,
        found=len(sources),
        existing_episodes=writer.num_episodes,
        to_convert=len(todo),
        skips=list(folder_skips),
    )
    settings = ReadSettings(config.camera, config.image_size)
    workers = min(config.workers, len(todo))
    logger.info(
        f"Converting {len(todo)} trajectories into {writer.root} with {workers or 'no'} worker processes."
    )
    start = time.perf_counter()
    bar = tqdm(total=len(todo), desc="trajectories", unit="traj", disable=config.no_progress)
    with InterruptGuard() as guard:
        try:
            with closing(read_trajectories(todo, settings, workers)) as results:
                for result in results:
                    try:
                        if result.skip is not None:
                            raise TrajectorySkipped(result.skip.kind, result.skip.reason)
                        assert result.trajectory is not None
                        writer.check(result.trajectory)
                        with guard.deferred():  # an interrupt is raised once the episode is counted
                            writer.write(result.trajectory)
                            summary.episodes_saved += 1
                            summary.frames_saved += result.trajectory.num_frames
                    except TrajectorySkipped as err:
                        summary.skips.append(Skip(result.source.name, err.kind, err.reason))
                    bar.update(1)
                    bar.set_postfix(saved=summary.episodes_saved, skipped=len(summary.skips), refresh=False)
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            bar.close()
            with guard.deferred():
                summary.skipped_file = writer.close(summary.skips)
            summary.seconds = time.perf_counter() - start
    return summary
