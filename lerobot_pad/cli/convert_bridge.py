"""`lerobot-pad-convert-bridge`: the BridgeData-v2 raw release -> a LeRobotDataset (v3) for PAD.

    lerobot-pad-convert-bridge --raw_dir data/bridge_raw --dataset.root data/bridge --image_size 256
    lerobot-pad-convert-bridge --raw_dir data/bridge_raw --dataset.root data/bridge_video --image_size 256 --video_only

What is read, aligned, skipped and written: `lerobot_pad.datasets.bridge`. Rerunning a command resumes it.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from lerobot_pad.cli.flags import Switch, refuse_renamed
from lerobot_pad.datasets.bridge.raw import DEFAULT_CAMERA, DEFAULT_REPO_ID


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lerobot-pad-convert-bridge",
        description=(
            "Convert the BridgeData-v2 raw release (<raw_dir>/.../<YYYY-MM-DD_HH-MM-SS>/raw/traj_group*/traj*/) "
            "into a LeRobotDataset: one episode per trajectory, fps 5, observation.image, observation.state "
            "(7-d full_state), action (7-d), the lang.txt instruction as task, pose_is_pad. Aligned as the "
            "official scripts align (one step of camera latency before 2021-07-23). Bad trajectories are "
            "skipped and listed in <root>/meta/bridge_skipped.jsonl. Rerunning with the same --dataset.root resumes."
        ),
    )
    parser.add_argument(
        "--raw_dir",
        required=True,
        help="The raw release folder (above its 4 levels), or any folder under it.",
    )
    parser.add_argument("--dataset.root", dest="root", default=None,
                        help="Dataset folder (default: $HF_LEROBOT_HOME/<repo_id>).")
    parser.add_argument("--dataset.repo_id", dest="repo_id", default=DEFAULT_REPO_ID,
                        help="Repository id recorded in the dataset.")
    parser.add_argument(
        "--camera",
        default=DEFAULT_CAMERA,
        help="Raw camera folder written as observation.image (images0 = fixed camera).",
    )
    parser.add_argument(
        "--image_size",
        type=int,
        default=None,
        help="Squash frames to SxS (Lanczos; PAD's images are square, 256 for the SD-VAE). Default: native size "
        "(640x480), which every trajectory must then share.",
    )
    parser.add_argument(
        "--video_only",
        action=Switch,
        help="Frames and instructions only: pose_is_pad True, observation.state and action zeros (PAD pads and "
        "masks the pose of such frames).",
    )
    parser.add_argument(
        "--encode_videos",
        action=Switch,
        help="Store observation.image as AV1 video instead of PNG frames (much smaller; lossy; decoding needs "
        "video_backend='pyav' on this machine). Not to be confused with --video_only.",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="Processes reading and decoding trajectories (0: in the main process). The main process writes.",
    )
    parser.add_argument(
        "--max_trajectories",
        type=int,
        default=None,
        help="Convert only the first N trajectories in path order (for quick tries; rerun with a larger N to extend).",
    )
    parser.add_argument("--no_progress", action=Switch, help="Hide the progress bar.")
    refuse_renamed(parser, {"--root": "--dataset.root", "--repo_id": "--dataset.repo_id"})
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `lerobot-pad-convert-bridge`; returns the exit status."""
    args = _parser().parse_args(argv)
    from lerobot.utils.utils import init_logging  # after parsing: --help answers without LeRobot

    from lerobot_pad.datasets.bridge.conversion import BridgeError, ConvertConfig, convert

    init_logging()
    # LeRobot's stats of the bool feature pose_is_pad warn at each episode.
    warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
    config = ConvertConfig(
        raw_dir=args.raw_dir,
        root=args.root,
        repo_id=args.repo_id,
        camera=args.camera,
        image_size=args.image_size,
        video_only=args.video_only,
        encode_videos=args.encode_videos,
        workers=args.workers,
        max_trajectories=args.max_trajectories,
        progress=not args.no_progress,
    )
    try:
        summary = convert(config)
    except BridgeError as err:
        print(f"lerobot-pad-convert-bridge: error: {err}", file=sys.stderr)
        return 2
    print(summary.report())
    return 130 if summary.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
