"""Import a foreign checkpoint as a PAD pretrained_model folder (config.json, model.safetensors and the
LeRobot processors) that `PadPolicy.from_pretrained`, `lerobot-eval --policy.path` and `lerobot-train
--policy.path` (fine-tuning) load:

    lerobot-pad-import-checkpoint --format dit --checkpoint DiT-XL-2-256x256.pt --output_dir pad_xl2
    lerobot-pad-import-checkpoint --format pad-authors --checkpoint bridge-pre.pt --output_dir pad_bridge \\
        --dataset.repo_id=lerobot/metaworld_mt50

Formats:
  dit          facebookresearch/DiT: a bare state dict (the release files) or a train.py checkpoint (its
               "ema" is taken). The label table is dropped, text and pose layers start at zero, the
               patch embedding is widened to the k+1 stacked latents (--patch_init) and the head's
               epsilon rows are copied for every future frame (the variance half dropped).
  pad-authors  Robert-gyj/Prediction_with_Action: {"model": state_dict, "args": Namespace}, every tensor
               mapped (pose token with --policy.pose_embedding=linear, set automatically), the learned
               variance halves dropped, the attention mask rebuilt from args.

--patch_init (dit only):
  replicate    (default) the paper: DiT's kernel in all k+1 slots divided by k+1, so k+1 copies of one
               latent give exactly DiT's patch tokens (undivided, the image content would be k+1 times
               stronger than the position table DiT was trained with).
  noisy_only   the authors' code: DiT's kernel unscaled in the k noisy slots, the clean slot zero.

Sizes come from the file's tensors; heads from --policy.num_heads or the named size they match. Other
config fields: --policy.<field>=<value> (e.g. --policy.n_future_frames=3, --policy.pose_target=state,
--policy.text_encoder=<dir>). Features: --dataset.root/--dataset.repo_id (features and statistics of a
LeRobot dataset), else Meta-World's (--image_key observation.image --image_shape 3,480,480 --state_dim 4
--action_dim 4). The output is written atomically; an existing non-empty one needs --overwrite.
"""

from __future__ import annotations

import argparse
import sys

from lerobot_pad.cli.flags import Switch, refuse_renamed
from lerobot_pad.convert import FORMATS, PATCH_INITS


def _shape(text: str) -> tuple[int, int, int]:
    parts = tuple(int(x) for x in text.replace("x", ",").split(","))
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected C,H,W, got {text!r}")
    return parts  # type: ignore[return-value]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--format", required=True, choices=FORMATS)
    parser.add_argument("--checkpoint", required=True, help="the foreign .pt file")
    parser.add_argument("--output_dir", required=True, help="the pretrained_model folder to write")
    parser.add_argument("--patch_init", choices=PATCH_INITS, default="replicate", help="dit: see above")
    parser.add_argument("--overwrite", action=Switch, help="replace an existing non-empty --output_dir")
    parser.add_argument("--dataset.repo_id", dest="dataset_repo_id", default=None)
    parser.add_argument("--dataset.root", dest="dataset_root", default=None)
    parser.add_argument("--image_key", default="observation.image")
    parser.add_argument("--image_shape", type=_shape, default=(3, 480, 480), help="C,H,W of the camera")
    parser.add_argument("--state_dim", type=int, default=None, help="default: the file's pose size, else 4")
    parser.add_argument("--action_dim", type=int, default=4)
    refuse_renamed(parser, {"--output": "--output_dir"})
    args, policy_args = parser.parse_known_args(argv)
    unknown = [a for a in policy_args if not a.startswith("--policy.")]
    if unknown:
        parser.error(f"unrecognised arguments {unknown} (config fields: --policy.<field>=<value>)")
    from lerobot_pad.convert.common import ConversionError  # after parsing: --help answers without torch
    from lerobot_pad.convert.importer import FeatureDefaults, import_checkpoint

    features = FeatureDefaults(args.state_dim, args.action_dim, args.image_key, args.image_shape)
    try:
        report = import_checkpoint(
            args.format, args.checkpoint, args.output_dir, policy_args, args.patch_init, features,
            args.dataset_repo_id, args.dataset_root, args.overwrite,
        )
    except ConversionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(report.table())
    print(f"wrote {args.output_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
