"""A co-training mixture as a plan: the request (`MixConfig`, `SourceSpec`) and which source episode each
output episode is (`plan_mix`), pure Python: no dataset is opened here.

Sampling ratio. Since LeRobot samples frames uniformly, the share of robot frames in the file IS the
robot sampling ratio. The plan reaches `robot_fraction` with whole episodes: each robot episode is
written k times (1 <= k <= max_robot_repeats) and video episodes are taken in a seeded shuffled order
until the video share k * robot_frames * (1 - f) / f is reached (the episode that crosses it is kept when
that lands closer). Among the k that land within `FRACTION_TOLERANCE` of the best achievable fraction, the
one that uses the most video wins (then the smallest). Robot and video episodes are interleaved in
proportion, so any prefix of the file (an interrupted run) is already close to the requested mixture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from lerobot_pad.datasets.settings import switch

FRACTION_TOLERANCE = 0.01  # repeat counts this close to the best fraction compete on the video they use
ROBOT = 0  # source index of the robot dataset in a plan; video sources are 1, 2, ...


class MixingError(RuntimeError):
    """A problem with the mixer's input or output folder, with a message that says how to fix it."""


class PlanMismatchError(MixingError):
    """The output folder holds a mixture made from other sources or settings."""


@dataclass(frozen=True)
class SourceSpec:
    """One input dataset: its folder, the repo id to open it with, the camera, the frame stride and which
    of its episodes are taken (per task, in episode order: `skip_per_task` skipped, then up to
    `per_task`), so that one collection can give a few robot demos and, from its other episodes, video."""

    root: Path
    repo_id: str
    camera: str | None = None  # None: the dataset's only non-depth camera
    stride: int = 1  # keep every stride-th frame (video sources)
    per_task: int | None = None  # None: every episode (after the skipped ones)
    skip_per_task: int = 0

    @classmethod
    def parse(cls, text: str, camera: str | None = None, stride: int = 1, per_task: int | None = None,
              skip_per_task: int = 0) -> SourceSpec:
        """`<root>[=<repo_id>]`; the repo id defaults to local/<folder name>."""
        root, sep, repo_id = text.rpartition("=")
        if not sep:
            root, repo_id = text, ""
        root = root.strip()
        if not root:
            raise MixingError(f"Source {text!r} names no folder: write <root> or <root>=<repo_id>.")
        return cls(Path(root), repo_id.strip() or f"local/{Path(root).name}", camera, stride, per_task, skip_per_task)


@dataclass(frozen=True, kw_only=True)
class MixSettings:
    """How a mixture is made, whatever its sources: the fields `MixConfig` and the CLI's settings
    (`lerobot_pad.cli.mix_datasets.MixDatasetsConfig`, parsed by draccus: each field is a flag, the comment
    above it the flag's help) share."""

    # Share of robot frames (= robot sampling ratio); the paper: 0.7.
    robot_fraction: float = 0.7
    # Side of the square output images (default: the robot camera's).
    image_size: int | None = None
    # Resample every video to the robot's fps (frames repeated or skipped), so that horizons in seconds
    # (--policy.frame_interval_s) are the same future in every source.
    match_fps: bool = switch()
    # Most times a robot episode is written.
    max_robot_repeats: int = 10
    # Take video rendered in another Meta-World scene than the robot demos (demos recorded in one place, video of
    # the place the policy is deployed in; lerobot_pad.metaworld.scene): the mixture records the video's scene, the
    # one to evaluate in, and the robot demos' beside it. Without it, sources of two scenes are refused.
    video_in_another_scene: bool = switch()
    # Seed of the video episodes' order.
    seed: int = 0
    # Decoder of video-stored sources (pyav or torchcodec; torchcodec, LeRobot's default, cannot load FFmpeg on some
    # machines).
    video_backend: str = "pyav"
    # Threads writing PNG frames.
    image_writer_threads: int = 4


@dataclass(frozen=True, kw_only=True)
class MixConfig(MixSettings):
    """A mixing run: the sources as `SourceSpec`s, the output and the shared settings."""

    robot: SourceSpec
    videos: tuple[SourceSpec, ...]
    root: Path
    repo_id: str
    progress: bool = True

    def validate(self) -> None:
        """Raises MixingError naming the bad value."""
        if not 0 < self.robot_fraction < 1:
            raise MixingError(
                f"--robot_fraction must be between 0 and 1 (exclusive), got {self.robot_fraction}; for "
                "robot data alone, train on the robot dataset directly."
            )
        if not self.videos:
            raise MixingError("Give at least one --video source.")
        if self.max_robot_repeats < 1:
            raise MixingError(f"--max_robot_repeats must be at least 1, got {self.max_robot_repeats}.")
        if self.image_size is not None and self.image_size < 8:
            raise MixingError(f"--image_size must be at least 8, got {self.image_size}.")
        for spec in self.videos:
            if spec.stride < 1:
                raise MixingError(f"--video_stride must be at least 1, got {spec.stride} for {spec.root}.")
            if spec.stride > 1 and self.match_fps:
                raise MixingError(
                    f"--video_stride {spec.stride} and --match_fps both set the video's frame rate ({spec.root}): "
                    "--match_fps resamples every video to the robot's fps; drop --video_stride."
                )
        for spec in (self.robot, *self.videos):
            if (spec.per_task is not None and spec.per_task < 1) or spec.skip_per_task < 0:
                raise MixingError(
                    f"{spec.root}: episodes per task must be at least 1 and the skipped ones at least 0 "
                    f"(got {spec.per_task}, {spec.skip_per_task})."
                )
        out = self.root.resolve()
        for spec in (self.robot, *self.videos):
            if spec.root.resolve() == out:
                raise MixingError(f"--dataset.root {self.root} is also a source; write the mixture elsewhere.")


# ---- the plan -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannedEpisode:
    """Output episode = episode `episode` of source `source` (0: robot), its `repeat`-th copy."""

    source: int
    episode: int
    repeat: int
    frames: int


@dataclass(frozen=True)
class MixPlan:
    """Which source episode each output episode is, and what the mixture adds up to."""

    episodes: tuple[PlannedEpisode, ...]
    robot_repeats: int
    robot_episodes: int
    robot_frames: int  # in the output, repeats included
    video_episodes_taken: int
    video_episodes_available: int
    video_frames: int
    video_frames_available: int

    @property
    def robot_fraction(self) -> float:
        return self.robot_frames / (self.robot_frames + self.video_frames)


def _take_video(lengths: Sequence[int], target: Fraction) -> int:
    """How many of `lengths` (in order) to take for `target` frames: until the next one overshoots, that
    one included when it lands closer."""
    total = 0
    for taken, length in enumerate(lengths):
        if total >= target:
            return taken
        if total + length > target:
            return taken + int(total + length - target <= target - total)
        total += length
    return len(lengths)


def plan_mix(
    robot_lengths: Sequence[int],
    video_lengths: Sequence[Sequence[int]],
    robot_fraction: float,
    max_robot_repeats: int = 10,
    seed: int = 0,
) -> MixPlan:
    """The mixture of whole episodes whose robot frame share is closest to `robot_fraction` (see the module
    docstring for the rule). `video_lengths[i]` are the episode lengths of video source i + 1."""
    if not robot_lengths or not any(video_lengths):
        raise MixingError("The robot source and the video sources need at least one episode each.")
    pool = [
        (source + 1, ep, n) for source, lengths in enumerate(video_lengths) for ep, n in enumerate(lengths)
    ]
    order = [pool[i] for i in np.random.default_rng(seed).permutation(len(pool))]
    order_lengths = [n for _, _, n in order]
    robot_total = sum(robot_lengths)
    share = Fraction(robot_fraction).limit_denominator(10**6)
    candidates = []  # (repeats, video episodes taken, video frames, fraction)
    for repeats in range(1, max_robot_repeats + 1):
        taken = _take_video(order_lengths, repeats * robot_total * (1 - share) / share)
        frames = sum(order_lengths[:taken])
        candidates.append((repeats, taken, frames, repeats * robot_total / (repeats * robot_total + frames)))
    best_error = min(abs(fraction - robot_fraction) for *_, fraction in candidates)
    close = [c for c in candidates if abs(c[3] - robot_fraction) <= best_error + FRACTION_TOLERANCE]
    repeats, taken, video_total, _ = max(close, key=lambda c: (c[2], -c[0]))

    robot_stream = [
        PlannedEpisode(ROBOT, ep, r, n) for r in range(repeats) for ep, n in enumerate(robot_lengths)
    ]
    video_stream = [PlannedEpisode(source, ep, 0, n) for source, ep, n in order[:taken]]
    episodes: list[PlannedEpisode] = []
    i = j = robot_done = video_done = 0
    while i < len(robot_stream) or j < len(video_stream):  # interleave in proportion, robot first on ties
        robot_next = j == len(video_stream) or (
            i < len(robot_stream) and robot_done * max(video_total, 1) <= video_done * repeats * robot_total
        )
        if robot_next:
            episodes.append(robot_stream[i])
            robot_done += robot_stream[i].frames
            i += 1
        else:
            episodes.append(video_stream[j])
            video_done += video_stream[j].frames
            j += 1
    return MixPlan(
        episodes=tuple(episodes),
        robot_repeats=repeats,
        robot_episodes=len(robot_lengths),
        robot_frames=repeats * robot_total,
        video_episodes_taken=taken,
        video_episodes_available=len(pool),
        video_frames=video_total,
        video_frames_available=sum(order_lengths),
    )


# ---- output features and statistics ---------------------------------------------------------------
