"""`lerobot-pad-collect-metaworld`: record Meta-World expert demonstrations into a LeRobotDataset.

Each episode steps LeRobot's own Meta-World env with the task's scripted expert, so the dataset holds
what lerobot-eval --env.type=metaworld later shows a policy (see lerobot_pad.datasets.metaworld).

    lerobot-pad-collect-metaworld --tasks easy --dataset.root data/metaworld_easy
    lerobot-pad-collect-metaworld --tasks reach-v3,push-v3 --episodes_per_task 5 --image_size 256 \\
        --instruction paper --depth --dataset.root data/metaworld_two

Rerunning a command with the same --dataset.root continues it: each task gets only its missing episodes. Ctrl-C
or SIGTERM stops after the episode being written and leaves a dataset that loads.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from lerobot_pad.cli.flags import Switch, refuse_renamed
from lerobot_pad.features import DEPTH
from lerobot_pad.metaworld.constants import DEFAULT_REPO_ID, DEPTH_FAR, DEPTH_NEAR, ENV_IMAGE_SIZE, INSTRUCTION_SOURCES
from lerobot_pad.metaworld.scene import SCENES


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lerobot-pad-collect-metaworld",
        description=(
            "Record Meta-World expert demonstrations through LeRobot's Meta-World env (the pixels, state "
            "and actions lerobot-eval --env.type=metaworld shows a policy) into a LeRobotDataset. "
            "Rerunning with the same --dataset.root resumes. MUJOCO_GL defaults to egl."
        ),
    )
    parser.add_argument(
        "--tasks",
        required=True,
        help="Comma-separated Meta-World v3 tasks (reach-v3, ...) or groups: easy, medium, hard, very_hard, "
        "all (or MT50).",
    )
    parser.add_argument(
        "--episodes_per_task", type=int, default=50, help="Episodes each task should have (the paper's 50)."
    )
    parser.add_argument("--dataset.root", dest="root", default=None,
                        help="Dataset folder (default: $HF_LEROBOT_HOME/<repo_id>).")
    parser.add_argument("--dataset.repo_id", dest="repo_id", default=DEFAULT_REPO_ID,
                        help="Repository id recorded in the dataset.")
    parser.add_argument(
        "--seed", type=int, default=0, help="Base seed of the episodes' initial configurations."
    )
    parser.add_argument(
        "--image_size",
        type=int,
        default=ENV_IMAGE_SIZE,
        help=f"Side of observation.image; the env renders {ENV_IMAGE_SIZE}, smaller sizes are downscaled.",
    )
    parser.add_argument(
        "--depth",
        action=Switch,
        help=f"Also record {DEPTH}: the same camera's depth, pixel for pixel, from the same render (no "
        f"extra cost), at --image_size; distance along the camera axis, {DEPTH_NEAR}-{DEPTH_FAR} m mapped "
        "linearly to [0, 1] (clipped), 8 bits, as PNG frames (also with --video) repeated in 3 channels.",
    )
    parser.add_argument(
        "--scene",
        choices=SCENES,
        default="default",
        help="How the env renders: 'default', its own scene; 'fast', without shadows, reflections and "
        "multisampling (several times cheaper to render, other pictures: evaluate with lerobot-pad-eval "
        "--scene=fast).",
    )
    parser.add_argument(
        "--instruction",
        choices=INSTRUCTION_SOURCES,
        default="env",
        help="Task strings: 'env' = the env's task description, what lerobot-eval gives the policy (and "
        "lerobot/metaworld_mt50 holds); 'paper' = the PAD paper's short instructions (lerobot-eval will "
        "still give the env's description).",
    )
    parser.add_argument(
        "--keep_failures",
        action=Switch,
        help="Keep episodes the expert fails (one attempt each). Default: keep successes only, retrying.",
    )
    parser.add_argument(
        "--max_attempts",
        type=int,
        default=10,
        help="Without --keep_failures: attempts at one episode before giving it up.",
    )
    parser.add_argument(
        "--max_episode_steps",
        type=int,
        default=None,
        help="Cut episodes after this many steps (default: the env's limit, 500). For quick tests.",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="Processes rendering episodes (0: in the main process). The main process writes the dataset.",
    )
    parser.add_argument(
        "--video",
        action=Switch,
        help="Store observation.image as AV1 video (libsvtav1, lossy) instead of PNG frames. Encoding works "
        "here; decoding needs video_backend='pyav' (e.g. lerobot-train --dataset.video_backend=pyav) because "
        "torchcodec, LeRobot's default decoder, cannot load FFmpeg's libraries on this machine.",
    )
    parser.add_argument(
        "--image_writer_threads",
        type=int,
        default=4,
        help="Threads writing PNG frames (LeRobot's image writer).",
    )
    parser.add_argument("--no_progress", action=Switch, help="Hide the progress bars.")
    refuse_renamed(parser, {"--root": "--dataset.root", "--repo_id": "--dataset.repo_id"})
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `lerobot-pad-collect-metaworld`; returns the exit status."""
    args = _parser().parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from lerobot.utils.utils import init_logging  # after parsing: --help answers without LeRobot

    from lerobot_pad.datasets.metaworld import (
        BlackFrameError,
        CollectConfig,
        CollectionError,
        RecordingSettings,
        collect,
    )
    from lerobot_pad.metaworld.rendering import RenderingUnavailableError
    from lerobot_pad.metaworld.tasks import UnknownTaskError

    init_logging()
    # LeRobot's stats of the bool feature next.success (as in lerobot/metaworld_mt50) warn at each episode.
    warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
    config = CollectConfig(
        tasks=args.tasks,
        episodes_per_task=args.episodes_per_task,
        root=args.root,
        repo_id=args.repo_id,
        instruction=args.instruction,
        workers=args.workers,
        video=args.video,
        image_writer_threads=args.image_writer_threads,
        progress=not args.no_progress,
        recording=RecordingSettings(
            image_size=args.image_size,
            seed=args.seed,
            max_episode_steps=args.max_episode_steps,
            keep_failures=args.keep_failures,
            max_attempts=args.max_attempts,
            depth=args.depth,
            scene=args.scene,
        ),
    )
    try:
        summary = collect(config)
    except (BlackFrameError, CollectionError, RenderingUnavailableError, UnknownTaskError) as err:
        print(f"lerobot-pad-collect-metaworld: error: {err}", file=sys.stderr)
        return 2
    print(summary.report())
    return 130 if summary.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
