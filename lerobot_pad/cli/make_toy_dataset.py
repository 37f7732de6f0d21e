"""Write a generated LeRobotDataset for smoke runs and tests:

    --robot point  the tiny toy (a point robot reaching the corner its instruction names; one camera,
                   10 fps; lerobot_pad.datasets.toy)
    --robot so100  an SO-100-shaped recording as lerobot-record writes it (front and wrist cameras,
                   30 fps, 6 joints; lerobot_pad.datasets.so100_like)

    lerobot-pad-make-toy-dataset --dataset.root /tmp/pad_toy --dataset.num_episodes 8
    lerobot-pad-make-toy-dataset --robot so100 --dataset.root /tmp/so100_like --dataset.num_episodes 6
"""

from __future__ import annotations

import argparse

from lerobot_pad.cli.flags import Switch, refuse_renamed
from lerobot_pad.datasets.so100_like import SO100_REPO_ID, make_so100_like_dataset
from lerobot_pad.datasets.toy import TOY_REPO_ID, make_toy_dataset


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", choices=("point", "so100"), default="point", help="which dataset (see above)")
    parser.add_argument("--dataset.root", dest="root", required=True, help="output folder of the dataset")
    parser.add_argument("--dataset.repo_id", dest="repo_id", default=None,
                        help=f"default: {TOY_REPO_ID} / {SO100_REPO_ID}")
    parser.add_argument("--dataset.num_episodes", dest="episodes", type=int, default=None,
                        help="number of episodes (default: 8 / 6)")
    parser.add_argument("--length", type=int, default=None, help="frames per episode (default: 24 / 60)")
    parser.add_argument("--image_size", type=int, default=48, help="side of the point robot's square camera")
    parser.add_argument("--height", type=int, default=48, help="so100: camera height (an SO-100 records 480)")
    parser.add_argument("--width", type=int, default=64, help="so100: camera width (an SO-100 records 640)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action=Switch, help="replace an existing dataset at --dataset.root")
    refuse_renamed(parser, {"--root": "--dataset.root", "--repo_id": "--dataset.repo_id",
                            "--episodes": "--dataset.num_episodes"})
    args = parser.parse_args(argv)
    if args.robot == "so100":
        dataset = make_so100_like_dataset(
            args.root, args.repo_id or SO100_REPO_ID, args.episodes or 6, args.length or 60, args.height, args.width,
            seed=args.seed, overwrite=args.overwrite,
        )
    else:
        dataset = make_toy_dataset(
            args.root, args.repo_id or TOY_REPO_ID, args.episodes or 8, args.length or 24, args.image_size,
            seed=args.seed, overwrite=args.overwrite,
        )
    print(f"wrote {dataset.meta.total_episodes} episodes, {dataset.meta.total_frames} frames to {args.root}")


if __name__ == "__main__":
    main()
