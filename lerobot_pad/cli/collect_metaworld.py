"""`lerobot-pad-collect-metaworld`: record Meta-World expert demonstrations into a LeRobotDataset.

Each episode steps LeRobot's own Meta-World env with the task's scripted expert, so the dataset holds
what lerobot-eval --env.type=metaworld later shows a policy (see lerobot_pad.datasets.metaworld).

    lerobot-pad-collect-metaworld --tasks easy --dataset.root data/metaworld_easy
    lerobot-pad-collect-metaworld --tasks reach-v3,push-v3 --episodes_per_task 5 --image_size 256 \\
        --instruction paper --depth --dataset.root data/metaworld_two

Rerunning a command with the same --dataset.root continues it: each task gets only its missing episodes. Ctrl-C
or SIGTERM stops after the episode being written and leaves a dataset that loads. The flags are the fields
of `lerobot_pad.datasets.metaworld.CollectConfig`, parsed by LeRobot's parser.
"""

import os
import sys
import warnings

from lerobot_pad.cli.flags import run
from lerobot_pad.datasets.metaworld.config import CollectConfig

PROG = "lerobot-pad-collect-metaworld"
RENAMED = {"--root": "--dataset.root", "--repo_id": "--dataset.repo_id"}


def collect_metaworld(cfg: CollectConfig) -> int:
    """Collects `cfg`'s missing episodes and prints the summary; returns the exit status."""
    from lerobot.utils.utils import init_logging

    from lerobot_pad.datasets.metaworld import BlackFrameError, CollectionError, collect
    from lerobot_pad.metaworld.rendering import RenderingUnavailableError
    from lerobot_pad.metaworld.tasks import UnknownTaskError

    init_logging()
    # LeRobot's stats of the bool feature next.success (as in lerobot/metaworld_mt50) warn at each episode.
    warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
    try:
        summary = collect(cfg)
    except (BlackFrameError, CollectionError, RenderingUnavailableError, UnknownTaskError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    print(summary.report())
    return 130 if summary.interrupted else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `lerobot-pad-collect-metaworld`; returns the exit status."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported
    return run(collect_metaworld, CollectConfig, argv, prog=PROG, doc=__doc__, renamed=RENAMED)


if __name__ == "__main__":
    sys.exit(main())
