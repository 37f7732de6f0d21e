"""`lerobot-pad-convert-bridge`: the BridgeData-v2 raw release -> a LeRobotDataset (v3) for PAD.

    lerobot-pad-convert-bridge --raw_dir data/bridge_raw --dataset.root data/bridge --image_size 256
    lerobot-pad-convert-bridge --raw_dir data/bridge_raw --dataset.root data/bridge_video --image_size 256 --video_only

What is read, aligned, skipped and written: `lerobot_pad.datasets.bridge`. Rerunning a command resumes it. The
flags are the fields of `lerobot_pad.datasets.bridge.ConvertConfig`, parsed by LeRobot's parser.
"""

import sys
import warnings

from lerobot_pad.cli.flags import run
from lerobot_pad.datasets.bridge.config import ConvertConfig

PROG = "lerobot-pad-convert-bridge"
RENAMED = {"--root": "--dataset.root", "--repo_id": "--dataset.repo_id"}


def convert_bridge(cfg: ConvertConfig) -> int:
    """Converts `cfg`'s trajectories not yet in the dataset and prints the summary; returns the exit status."""
    from lerobot.utils.utils import init_logging

    from lerobot_pad.datasets.bridge.conversion import BridgeError, convert

    init_logging()
    # LeRobot's stats of the bool feature pose_is_pad warn at each episode.
    warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
    try:
        summary = convert(cfg)
    except BridgeError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    print(summary.report())
    return 130 if summary.interrupted else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `lerobot-pad-convert-bridge`; returns the exit status."""
    return run(convert_bridge, ConvertConfig, argv, prog=PROG, doc=__doc__, renamed=RENAMED)


if __name__ == "__main__":
    sys.exit(main())
