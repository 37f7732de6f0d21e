"""Encode every stored frame of each camera a PAD policy sees once with its frozen image encoder (and of
its extra modality, `--policy.extra_feature`, with the extra encoder), into the latent cache lerobot-train
then reads (lerobot_pad.latents.training; the first training step builds it otherwise). The policy is
named as lerobot-train names it:

    lerobot-pad-cache-latents --dataset.repo_id=<repo> [--dataset.root=<dir>] --policy.path=<pretrained_model>
    lerobot-pad-cache-latents --dataset.repo_id=<repo> --policy.type=pad --policy.model_size=XL/2 \\
        [--policy.vae=<id or dir>] [--policy.image_size=256] [--policy.latent_cache=<dir>] [--batch_size=32]

Only the frozen encoders are built (not the DiT). Prints the cache folder(s).
"""


import functools
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from lerobot_pad.cli.flags import answer_help

HELP = """
Flags: --dataset.repo_id, --dataset.root, --dataset.revision (LeRobot's dataset flags); --policy.path or
--policy.type=pad with --policy.<field>=... (lerobot-train's policy flags); --batch_size=32 (frames per
encoder call); --num_workers=0 (DataLoader workers decoding the frames); --device (where the encoder runs,
default: the policy's)."""

# No `from __future__ import annotations`: the config class is made in a function (so that --help answers
# before LeRobot is imported), and draccus reads its field types as objects.


@functools.cache
def config_class() -> type:
    """The CLI's config: `--dataset.*` (LeRobot's DatasetConfig), `--policy.*` (a PAD config, by type or
    path), `--batch_size` (frames per encoder call), `--num_workers` (DataLoader workers decoding frames),
    `--device` (where the encoder runs; default: the policy's)."""
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.policies import PreTrainedConfig

    import lerobot_pad.configuration_pad  # noqa: F401  (registers --policy.type=pad)

    @dataclass
    class CacheLatentsConfig:
        dataset: DatasetConfig
        policy: PreTrainedConfig | None = None
        batch_size: int = 32
        num_workers: int = 0
        device: str | None = None

        @classmethod
        def __get_path_fields__(cls) -> list[str]:
            return ["policy"]

    return CacheLatentsConfig


def parse(argv: list[str]):
    """The CLI's config (`config_class()`) from `argv`."""
    import draccus
    from lerobot.configs import parser
    from lerobot.configs.policies import PreTrainedConfig

    path = parser.get_path_arg("policy", argv)
    cfg = draccus.parse(config_class=config_class(), args=parser.filter_path_args(["policy"], argv))
    if path:
        cfg.policy = PreTrainedConfig.from_pretrained(path, cli_overrides=parser.get_cli_overrides("policy", argv))
    if cfg.policy is None:
        raise SystemExit("Name the policy: --policy.path=<pretrained_model> or --policy.type=pad --policy.<field>=...")
    if cfg.policy.type != "pad":
        raise SystemExit(f"--policy is a {cfg.policy.type!r} policy; the latent cache is PAD's (--policy.type=pad).")
    return cfg


def cache_latents(cfg) -> list[Path]:
    """Builds (or finds) the latent caches of `cfg` (from `parse`); returns their folders."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_pad.compat import dataset_to_policy_features
    from lerobot_pad.latents.training import cache_root, open_latent_caches
    from lerobot_pad.model.image_encoders import PixelEncoder, load_image_encoder

    config = cfg.policy
    meta = LeRobotDatasetMetadata(cfg.dataset.repo_id, root=cfg.dataset.root, revision=cfg.dataset.revision)
    if not config.input_features:  # a fresh --policy.type=pad: the dataset's features, as make_policy does
        features = dataset_to_policy_features(meta.features)
        config.input_features = {k: f for k, f in features.items() if k != "action"}
        config.output_features = {k: f for k, f in features.items() if k == "action"}
    config.validate_features()
    if cache_root(config) is None:
        raise SystemExit(
            f"The latent cache is off for this policy (latent_cache={config.latent_cache!r}): pass "
            "--policy.latent_cache=auto or --policy.latent_cache=<dir>."
        )
    image = load_image_encoder(config.image_encoder, config.vae, config.image_size)
    encoders = dict.fromkeys(config.camera_keys, image)  # every camera the policy sees, one encoder
    if config.extra_feature:
        encoders[config.extra_feature] = PixelEncoder(config.extra_channels, config.extra_size)
    for encoder in encoders.values():
        encoder.to(cfg.device or config.device or "cpu")
    stores = open_latent_caches(config, meta, encoders, batch_size=cfg.batch_size, num_workers=cfg.num_workers)
    return [store.folder for store in stores.values()]


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    answer_help(argv, __doc__ + HELP, "lerobot-train")
    # force: an import (LeRobot's import_utils logs at import time) may have configured the root logger already.
    logging.basicConfig(level=logging.INFO, format="%(message)s", force=True)
    cfg = parse(argv)
    for folder in cache_latents(cfg):
        print(f"latent cache: {folder}")


if __name__ == "__main__":
    main()
