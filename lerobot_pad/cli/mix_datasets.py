"""`lerobot-pad-mix-datasets`: one co-training LeRobotDataset from robot demos and action-free video.

    lerobot-pad-mix-datasets --robot data/metaworld_easy --video data/bridge=local/bridge \\
        --dataset.root data/mix --dataset.repo_id local/mix --robot_fraction 0.7 --image_size 64

Several video sources are one list, as LeRobot's flags take lists; a per-video flag takes one value for
every video or a list of one per video, in order. A few-demo run, 3 robot demos per task and the
collection's other episodes of those tasks as video, beside Bridge:

    lerobot-pad-mix-datasets --robot data/mw=local/mw --robot_episodes_per_task 3 \\
        --video='[data/mw=local/mw,data/bridge=local/bridge]' --video_skip_episodes_per_task='[3,0]' \\
        --dataset.root data/mw_3demos --dataset.repo_id local/mw_3demos

See `lerobot_pad.datasets.mixing` for what the output holds and why.
"""

import dataclasses
import sys
from dataclasses import dataclass

from lerobot_pad.cli.flags import run
from lerobot_pad.datasets.mixing.plan import MixConfig, MixingError, MixSettings, SourceSpec
from lerobot_pad.datasets.settings import OutputDataset, switch

PROG = "lerobot-pad-mix-datasets"
RENAMED = {"--root": "--dataset.root", "--repo_id": "--dataset.repo_id"}
# The per-video flags, each a list (or one value for every video); the example shows the list form.
LISTS = {"--video": "--video='[data/a=local/a,data/b=local/b]'", "--video_camera": "--video_camera='[top,wrist]'",
         "--video_stride": "--video_stride='[1,4]'", "--video_skip_episodes_per_task": "--video_skip_episodes_per_task='[3,0]'"}


@dataclass(frozen=True, kw_only=True)
class MixDatasetsConfig(MixSettings):
    """Write one LeRobotDataset that co-trains PAD on robot demos and action-free video: lerobot-train samples
    frames uniformly, so the robot share of the frames is the sampling ratio. Video frames get zero
    state/action and pose_is_pad=True; state/action stats come from the robot frames only. Rerunning the
    same command resumes."""

    # Robot dataset (camera, observation.state, action): <root>[=<repo_id>] (repo id default: local/<folder>).
    robot: str
    # Video datasets, taken video-only: <root>[=<repo_id>], or a list of them: '[<root>=<repo_id>,...]'.
    video: list[str] | str
    # The output dataset (--dataset.root and --dataset.repo_id are both needed).
    dataset: OutputDataset
    # Robot camera key (default: all its colour cameras, the first as observation.image; video frames mark the
    # others missing).
    robot_camera: str | None = None
    # Take only the first N robot episodes of each task (a few-demo run; default: all).
    robot_episodes_per_task: int | None = None
    # Video camera key: one for every --video, or a list of one per --video.
    video_camera: list[str] | str | None = None
    # Keep every N-th video frame (each becomes one output step at the robot's fps): one for every --video or
    # a list of one per --video.
    video_stride: list[int] | int = 1
    # Skip the first N episodes of each task of a video source (with the robot dataset as --video too, its other
    # episodes become video): one for every --video or a list of one per --video.
    video_skip_episodes_per_task: list[int] | int = 0
    # Hide the progress bar.
    no_progress: bool = switch()

    def mix_config(self) -> MixConfig:
        """The `MixConfig` these flags ask for. Raises MixingError naming a flag given the wrong number of
        times."""
        videos = self.video if isinstance(self.video, list) else [self.video]
        cameras = _per_video(self.video_camera, len(videos), "--video_camera")
        strides = _per_video(self.video_stride, len(videos), "--video_stride")
        skips = _per_video(self.video_skip_episodes_per_task, len(videos), "--video_skip_episodes_per_task")
        if self.dataset.root is None:
            raise MixingError("Name the output folder: --dataset.root=<dir> (and --dataset.repo_id=<id>).")
        shared = {f.name: getattr(self, f.name) for f in dataclasses.fields(MixSettings)}
        return MixConfig(
            robot=SourceSpec.parse(self.robot, camera=self.robot_camera, per_task=self.robot_episodes_per_task),
            videos=tuple(SourceSpec.parse(text, camera, stride, skip_per_task=skip)
                         for text, camera, stride, skip in zip(videos, cameras, strides, skips, strict=True)),
            root=self.dataset.root, repo_id=self.dataset.repo_id, progress=not self.no_progress, **shared,
        )


def _per_video(value: list | object, count: int, flag: str) -> list:
    """One value for every --video, or a list of one per --video in order."""
    if not isinstance(value, list):
        return [value] * count
    if len(value) == 1:
        return value * count
    if len(value) != count:
        raise MixingError(f"Give {flag} one value (for every --video) or a list of one per --video ({count}), "
                          f"not {len(value)}.")
    return value


def mix_datasets(cfg: MixDatasetsConfig) -> int:
    """Writes (or completes) the mixture `cfg` asks for; returns the exit status."""
    from lerobot_pad.datasets.mixing import MixJob

    try:
        job = MixJob(cfg.mix_config())
    except MixingError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    print(job.describe(), flush=True)
    summary = job.run()
    print(summary.report())
    return 130 if summary.interrupted else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `lerobot-pad-mix-datasets`; returns the exit status."""
    return run(mix_datasets, MixDatasetsConfig, argv, prog=PROG, doc=__doc__, renamed=RENAMED, lists=LISTS)


if __name__ == "__main__":
    sys.exit(main())
