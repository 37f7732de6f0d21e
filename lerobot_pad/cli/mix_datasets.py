"""`lerobot-pad-mix-datasets`: one co-training LeRobotDataset from robot demos and action-free video.

    lerobot-pad-mix-datasets --robot data/metaworld_easy --video data/bridge=local/bridge \\
        --dataset.root data/mix --dataset.repo_id local/mix --robot_fraction 0.7 --image_size 64

A few-demo run, 3 robot demos per task and the collection's other episodes of those tasks as video:

    lerobot-pad-mix-datasets --robot data/mw=local/mw --robot_episodes_per_task 3 \\
        --video data/mw=local/mw --video_skip_episodes_per_task 3 \\
        --dataset.root data/mw_3demos --dataset.repo_id local/mw_3demos

See `lerobot_pad.datasets.mixing` for what the output holds and why.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lerobot_pad.cli.flags import Switch, refuse_renamed


def _per_video(values: list | None, count: int, flag: str, default: object) -> list:
    """One value for every --video, or one per --video in order."""
    from lerobot_pad.datasets.mixing.plan import MixingError

    if not values:
        return [default] * count
    if len(values) == 1:
        return values * count
    if len(values) != count:
        raise MixingError(
            f"Give {flag} once (for every --video) or once per --video ({count}), not {len(values)} times."
        )
    return values


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lerobot-pad-mix-datasets",
        description=(
            "Write one LeRobotDataset that co-trains PAD on robot demos and action-free video: lerobot-train "
            "samples frames uniformly, so the robot share of the frames is the sampling ratio. Video frames get "
            "zero state/action and pose_is_pad=True; state/action stats come from the robot frames only. "
            "Rerunning the same command resumes."
        ),
    )
    parser.add_argument(
        "--robot",
        required=True,
        help="Robot dataset (camera, observation.state, action): <root>[=<repo_id>].",
    )
    parser.add_argument(
        "--video",
        action="append",
        required=True,
        help="Video dataset, taken video-only: <root>[=<repo_id>]. Repeatable.",
    )
    parser.add_argument("--dataset.root", dest="root", required=True, type=Path, help="Output dataset folder.")
    parser.add_argument("--dataset.repo_id", dest="repo_id", required=True,
                        help="Repository id recorded in the output.")
    parser.add_argument(
        "--robot_fraction",
        type=float,
        default=0.7,
        help="Share of robot frames (= robot sampling ratio); the paper: 0.7.",
    )
    parser.add_argument(
        "--image_size",
        type=int,
        default=None,
        help="Side of the square output images (default: the robot camera's).",
    )
    parser.add_argument(
        "--robot_camera",
        default=None,
        help="Robot camera key (default: all its colour cameras, the first as observation.image; video frames "
        "mark the others missing).",
    )
    parser.add_argument(
        "--video_camera",
        action="append",
        default=None,
        help="Video camera key, once for all --video or once per --video.",
    )
    parser.add_argument(
        "--video_stride",
        type=int,
        action="append",
        default=None,
        help="Keep every N-th video frame (each becomes one output step at the robot's fps); once or once per --video.",
    )
    parser.add_argument(
        "--robot_episodes_per_task",
        type=int,
        default=None,
        help="Take only the first N robot episodes of each task (a few-demo run; default: all).",
    )
    parser.add_argument(
        "--video_skip_episodes_per_task",
        type=int,
        action="append",
        default=None,
        help="Skip the first N episodes of each task of a video source: with the robot dataset as --video too, "
        "its other episodes become video (once or once per --video).",
    )
    parser.add_argument(
        "--match_fps",
        action=Switch,
        help="Resample every video to the robot's fps (frames repeated or skipped), so that horizons in seconds "
        "(--policy.frame_interval_s) are the same future in every source.",
    )
    parser.add_argument(
        "--max_robot_repeats", type=int, default=10, help="Most times a robot episode is written."
    )
    parser.add_argument("--seed", type=int, default=0, help="Seed of the video episodes' order.")
    parser.add_argument(
        "--video_backend", default="pyav", help="Decoder of video-stored sources (pyav or torchcodec)."
    )
    parser.add_argument("--image_writer_threads", type=int, default=4, help="Threads writing PNG frames.")
    parser.add_argument("--no_progress", action=Switch, help="Hide the progress bar.")
    refuse_renamed(parser, {"--root": "--dataset.root", "--repo_id": "--dataset.repo_id"})
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `lerobot-pad-mix-datasets`; returns the exit status."""
    args = _parser().parse_args(argv)
    from lerobot_pad.datasets.mixing import MixConfig, MixingError, MixJob, SourceSpec  # after parsing: fast --help

    try:
        cameras = _per_video(args.video_camera, len(args.video), "--video_camera", None)
        strides = _per_video(args.video_stride, len(args.video), "--video_stride", 1)
        skips = _per_video(args.video_skip_episodes_per_task, len(args.video), "--video_skip_episodes_per_task", 0)
        config = MixConfig(
            robot=SourceSpec.parse(args.robot, camera=args.robot_camera, per_task=args.robot_episodes_per_task),
            videos=tuple(
                SourceSpec.parse(text, camera, stride, skip_per_task=skip)
                for text, camera, stride, skip in zip(args.video, cameras, strides, skips, strict=True)
            ),
            root=args.root,
            repo_id=args.repo_id,
            robot_fraction=args.robot_fraction,
            image_size=args.image_size,
            max_robot_repeats=args.max_robot_repeats,
            seed=args.seed,
            video_backend=args.video_backend,
            image_writer_threads=args.image_writer_threads,
            progress=not args.no_progress,
            match_fps=args.match_fps,
        )
        job = MixJob(config)
    except MixingError as err:
        print(f"lerobot-pad-mix-datasets: error: {err}", file=sys.stderr)
        return 2
    print(job.describe(), flush=True)
    summary = job.run()
    print(summary.report())
    return 130 if summary.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
