"""Write the tiny generated toy LeRobotDataset (a point robot reaching the corner its instruction names;
see lerobot_pad.datasets.toy) for smoke runs and tests:

    lerobot-pad-make-toy-dataset --root /tmp/pad_toy --episodes 8
"""

from __future__ import annotations

import argparse

from lerobot_pad.datasets.toy import TOY_REPO_ID, make_toy_dataset


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True, help="output folder of the dataset")
    parser.add_argument("--repo_id", default=TOY_REPO_ID)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--length", type=int, default=24, help="frames per episode")
    parser.add_argument("--image_size", type=int, default=48)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --root")
    args = parser.parse_args(argv)
    dataset = make_toy_dataset(
        args.root, args.repo_id, args.episodes, args.length, args.image_size, seed=args.seed, overwrite=args.overwrite
    )
    print(f"wrote {dataset.meta.total_episodes} episodes, {dataset.meta.total_frames} frames to {args.root}")


if __name__ == "__main__":
    main()
