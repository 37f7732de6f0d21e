"""Offline check of a PAD checkpoint on LeRobotDataset frames (e.g. held-out demos): how good are its
predictions, each against the baseline that needs no model?

    lerobot-pad-evaluate-dataset --policy.path=outputs/.../pretrained_model \\
        --dataset.root=outputs/metaworld_cpu/heldout --dataset.repo_id=local/metaworld_cpu_heldout \\
        --policy.num_inference_steps=20 [--dataset.episodes="[0,3,5]"]

Prints, over up to --max_frames frames spread evenly over the dataset:
  - poses, with action targets: mean absolute error of the first predicted action and of the whole
    chunk (robot units) vs always predicting the dataset's mean action;
  - poses, with state targets: distance in cm between the first predicted future hand position and the
    true one vs the "stay where you are" baseline (the true displacement), the cosine between predicted
    and true displacement (what the pose controller executes), and the gripper-opening error;
  - images: mean squared error, pixels in [0, 1] at the model's resolution, of each of the k predicted
    future frames vs the true frame and vs copying the current frame (a model that learned nothing
    about motion can at best match the copy baseline).
A ratio below 1 means PAD beats the baseline. --modes adds PAD's other questions: the poses of the
inverse-dynamics mode (given the true future frames) and the frames of the forward-dynamics mode (given
the true actions or future states), against the same truths. --json writes the figures to a file.

A LeRobot diffusion-policy checkpoint is measured the same way (its actions only: first action and its
executed chunk of n_action_steps), on the same frames, so the two policies' action errors compare directly.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_pad.cli.flags import Switch, episode_list, refuse_renamed

RENAMED = {"--checkpoint": "--policy.path", "--dataset_root": "--dataset.root", "--repo_id": "--dataset.repo_id",
           "--episodes": "--dataset.episodes", "--num_inference_steps": "--policy.num_inference_steps",
           "--solver": "--policy.solver"}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lerobot-pad-evaluate-dataset", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy.path", dest="checkpoint", type=Path, required=True,
                        help="a PAD or diffusion-policy pretrained_model folder")
    parser.add_argument("--dataset.root", dest="dataset_root", type=Path, required=True)
    parser.add_argument("--dataset.repo_id", dest="repo_id", default=None,
                        help="default: the checkpoint's training dataset")
    parser.add_argument("--dataset.episodes", dest="episodes", type=episode_list, default=None,
                        help='only these episodes (e.g. held-out ones), as LeRobot takes them: "[0,3,5]" '
                        "(default: all)")
    parser.add_argument("--policy.num_inference_steps", dest="num_inference_steps", type=int, default=None,
                        help="solver steps per prediction (default: the checkpoint's)")
    parser.add_argument("--policy.solver", dest="solver", default=None, choices=["ddim", "dpmsolver++", "unipc"],
                        help="PAD: the sampler (default: the checkpoint's)")
    parser.add_argument("--max_frames", type=int, default=64)
    parser.add_argument("--batch_size", type=int, default=16)
    parser.add_argument("--modes", action=Switch, help="PAD: also inverse- and forward-dynamics figures")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    refuse_renamed(parser, RENAMED)
    return parser


def main(argv: list[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    from lerobot_pad.evaluation.offline import UnsupportedCheckpointError, checkpoint_quality, report  # fast --help

    try:
        result = checkpoint_quality(
            args.checkpoint, args.dataset_root, args.repo_id, args.episodes, args.num_inference_steps,
            args.max_frames, args.batch_size, modes=args.modes, solver=args.solver,
        )
    except UnsupportedCheckpointError as e:
        raise SystemExit(str(e)) from None
    print(report(result))
    if args.json:
        from lerobot_pad.atomic import write_text

        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_text(args.json, json.dumps(result, indent=2))  # whole or not at all


if __name__ == "__main__":
    main()
