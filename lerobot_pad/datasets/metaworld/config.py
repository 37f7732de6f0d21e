"""The settings of a collection run, `CollectConfig`: the dataclass `lerobot-pad-collect-metaworld` parses
with LeRobot's draccus (each field is a flag, the comment above it the flag's help). Plain Python: the script's
--help reads it without importing LeRobot, the simulator or torch."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from lerobot_pad.datasets.settings import OutputDataset, switch
from lerobot_pad.metaworld.constants import DEFAULT_REPO_ID, ENV_IMAGE_SIZE, INSTRUCTION_SOURCES
from lerobot_pad.metaworld.scene import SCENES

if TYPE_CHECKING:
    from lerobot_pad.datasets.metaworld.recording import RecordingSettings


@dataclass
class CollectOutput(OutputDataset):
    """The dataset written (LeRobot's --dataset.* names)."""

    # Repository id recorded in the dataset.
    repo_id: str = DEFAULT_REPO_ID


@dataclass
class CollectConfig:
    """Record Meta-World expert demonstrations through LeRobot's Meta-World env (the pixels, state and
    actions lerobot-eval --env.type=metaworld shows a policy) into a LeRobotDataset. Rerunning with the same
    --dataset.root resumes. MUJOCO_GL defaults to egl."""

    # Comma-separated Meta-World v3 tasks (reach-v3, ...) or groups: easy, medium, hard, very_hard, all (or MT50).
    tasks: str
    # Episodes each task should have (the paper's 50).
    episodes_per_task: int = 50
    dataset: CollectOutput = field(default_factory=lambda: CollectOutput())
    # Base seed of the episodes' initial configurations (see `recording.episode_seed`).
    seed: int = 0
    # Side of observation.image; the env renders 480, smaller sizes are downscaled (antialiased bilinear).
    image_size: int = ENV_IMAGE_SIZE
    # Also record observation.images.depth: the same camera's depth, pixel for pixel, from the same render (no extra
    # cost), at --image_size; distance along the camera axis, DEPTH_NEAR-DEPTH_FAR (0.4-2.0 m) mapped linearly to
    # [0, 1] (clipped), 8 bits, as PNG frames (also with --video) repeated in 3 channels.
    depth: bool = switch()
    # How the env renders: 'default', its own scene; 'fast', without shadows, reflections and multisampling (several
    # times cheaper to render, other pictures: evaluate with lerobot-pad-eval --scene=fast); 'fast_recolored' and
    # 'fast_moved_camera', the fast scene in another place (other table, floor, wall and sky colours; the camera
    # turned 12 degrees about the table's centre), the same episodes (lerobot_pad.metaworld.scene).
    scene: str = "default"
    # Task strings: 'env' = the env's task description, what lerobot-eval gives the policy (and
    # lerobot/metaworld_mt50 holds); 'paper' = the PAD paper's short instructions (lerobot-eval will still give the
    # env's description).
    instruction: str = "env"  # an InstructionSource (draccus 0.10 decodes no Literal)
    # Keep episodes the expert fails (one attempt each). Default: keep successes only, retrying.
    keep_failures: bool = switch()
    # Without --keep_failures: attempts at one episode before giving it up.
    max_attempts: int = 10
    # Cut episodes after this many steps (default: the env's limit, 500). For quick tests.
    max_episode_steps: int | None = None
    # Processes rendering episodes (0: in the main process). The main process writes the dataset.
    workers: int = 2
    # Store observation.image as AV1 video (libsvtav1, lossy) instead of PNG frames. Decoding needs
    # video_backend='pyav' (e.g. lerobot-train --dataset.video_backend=pyav) where torchcodec, LeRobot's default
    # decoder, cannot load FFmpeg's libraries.
    video: bool = switch()
    # Threads writing PNG frames (LeRobot's image writer).
    image_writer_threads: int = 4
    # Hide the progress bars.
    no_progress: bool = switch()

    @property
    def dataset_root(self) -> Path:
        return self.dataset.folder

    @property
    def recording(self) -> RecordingSettings:
        """How each episode is recorded (what the worker processes get)."""
        from lerobot_pad.datasets.metaworld.recording import RecordingSettings

        return RecordingSettings(image_size=self.image_size, seed=self.seed, max_episode_steps=self.max_episode_steps,
                                 keep_failures=self.keep_failures, max_attempts=self.max_attempts, depth=self.depth,
                                 scene=self.scene)

    def validate(self) -> None:
        """Raises CollectionError naming the bad value."""
        from lerobot_pad.datasets.metaworld.writer import CollectionError

        if self.episodes_per_task < 1:
            raise CollectionError(f"--episodes_per_task must be at least 1, got {self.episodes_per_task}.")
        if self.workers < 0:
            raise CollectionError(f"--workers must be 0 (record in this process) or more, got {self.workers}.")
        if not 8 <= self.image_size <= ENV_IMAGE_SIZE:
            raise CollectionError(
                f"--image_size must be between 8 and {ENV_IMAGE_SIZE} (LeRobot's env renders "
                f"{ENV_IMAGE_SIZE}x{ENV_IMAGE_SIZE}), got {self.image_size}."
            )
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise CollectionError(f"--max_episode_steps must be at least 1, got {self.max_episode_steps}.")
        if self.max_attempts < 1:
            raise CollectionError(f"--max_attempts must be at least 1, got {self.max_attempts}.")
        if self.scene not in SCENES:
            raise CollectionError(f"--scene must be one of {SCENES}, got {self.scene!r}.")
        if self.instruction not in INSTRUCTION_SOURCES:
            raise CollectionError(f"--instruction must be one of {INSTRUCTION_SOURCES}, got {self.instruction!r}.")
