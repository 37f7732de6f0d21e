"""The settings of a BridgeData-v2 conversion, `ConvertConfig`: the dataclass `lerobot-pad-convert-bridge`
parses with LeRobot's draccus (each field is a flag, the comment above it the flag's help). Plain Python: the
script's --help reads it without importing LeRobot."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lerobot_pad.datasets.bridge.raw import DEFAULT_CAMERA, DEFAULT_REPO_ID, BridgeError
from lerobot_pad.datasets.settings import OutputDataset, switch


@dataclass
class BridgeOutput(OutputDataset):
    """The dataset written (LeRobot's --dataset.* names)."""

    # Repository id recorded in the dataset.
    repo_id: str = DEFAULT_REPO_ID


@dataclass
class ConvertConfig:
    """Convert the BridgeData-v2 raw release (<raw_dir>/.../<YYYY-MM-DD_HH-MM-SS>/raw/traj_group*/traj*/) into a
    LeRobotDataset: one episode per trajectory, fps 5, observation.image, observation.state (7-d full_state),
    action (7-d), the lang.txt instruction as task, pose_is_pad. Aligned as the official scripts align (one
    step of camera latency before 2021-07-23). Bad trajectories are skipped and listed in
    <root>/meta/bridge_skipped.jsonl. Rerunning with the same --dataset.root resumes."""

    # The raw release folder (above its 4 levels), or any folder under it.
    raw_dir: Path
    dataset: BridgeOutput = field(default_factory=lambda: BridgeOutput())
    # Raw camera folder written as observation.image (images0 = fixed camera).
    camera: str = DEFAULT_CAMERA
    # Squash frames to SxS (Lanczos; PAD's images are square, 256 for the SD-VAE). Default: native size (640x480),
    # which every trajectory must then share.
    image_size: int | None = None
    # Frames and instructions only: pose_is_pad True, observation.state and action zeros (PAD pads and masks the
    # pose of such frames).
    video_only: bool = switch()
    # Store observation.image as AV1 video instead of PNG frames (much smaller; lossy; decoding needs
    # video_backend='pyav' where torchcodec cannot load FFmpeg). Not to be confused with --video_only.
    encode_videos: bool = switch()
    # Processes reading and decoding trajectories (0: in the main process). The main process writes.
    workers: int = 2
    # Convert only the first N trajectories in path order (for quick tries; rerun with a larger N to extend).
    max_trajectories: int | None = None
    # Hide the progress bar.
    no_progress: bool = switch()

    def __post_init__(self) -> None:
        self.raw_dir = Path(self.raw_dir)

    @property
    def dataset_root(self) -> Path:
        return self.dataset.folder

    @property
    def settings(self) -> dict[str, Any]:
        """What bridge_conversion.json records, and a rerun must repeat."""
        return {
            "camera": self.camera,
            "image_size": self.image_size,
            "video_only": self.video_only,
            "encode_videos": self.encode_videos,
        }

    def validate(self) -> None:
        """Raises BridgeError naming the bad value."""
        if not re.fullmatch(r"images\d+", self.camera):
            raise BridgeError(
                f"--camera must name an RGB camera folder (images0, images1, ...), got {self.camera!r}."
            )
        if self.image_size is not None and not 8 <= self.image_size <= 4096:
            raise BridgeError(f"--image_size must be between 8 and 4096, got {self.image_size}.")
        if self.workers < 0:
            raise BridgeError(f"--workers must be 0 (read in this process) or more, got {self.workers}.")
        if self.max_trajectories is not None and self.max_trajectories < 1:
            raise BridgeError(f"--max_trajectories must be at least 1, got {self.max_trajectories}.")
