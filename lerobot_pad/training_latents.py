"""The latent cache of PAD's frozen image encoder during training: every stored frame of the dataset is
encoded once per dataset (and encoder), not k+1 times per training sample.

    lerobot-pad-cache-latents (lerobot_pad.cli.cache_latents) builds it ahead, or the first training
    forward builds it (a tqdm bar); PadPolicy.forward then takes the batch's k+1 latents from it:

    batch["index"], batch["episode_index"] -> EpisodeBounds -> (B, k+1) global frame indices
        -> LatentStore.check(thumbnails of the batch's decoded frames) -> LatentStore.gather -> latents

Only training batches carry "index", and only a policy built with the dataset's metadata (LeRobot's
make_policy during lerobot-train) has a cache: execution (select_action on env frames) never uses it.
The key (`cache_key`) names everything the latents depend on; see lerobot_pad.model.latent_cache.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import torch
from torch import Tensor

from lerobot_pad.configuration_pad import PadConfig
from lerobot_pad.datasets.latent_frames import EpisodeBounds, dataset_identity, encode_dataset_frames
from lerobot_pad.model.image_encoders import PixelEncoder, VaeEncoder
from lerobot_pad.model.latent_cache import FORMAT, THUMBNAIL, LatentStore, module_fingerprint, open_or_build

ENV_DIR = "LEROBOT_PAD_LATENT_CACHE"  # overrides the folder of latent_cache="auto"
OFF = (None, "", "off", "none", "null", "false")


def cache_root(config: PadConfig) -> Path | None:
    """The folder of the caches, or None when the config turns the cache off."""
    setting = config.latent_cache
    if setting is None or str(setting).lower() in OFF:
        return None
    if setting == "auto":
        if config.image_encoder == "pixels":  # its encode is a resize: nothing to save
            return None
        if os.environ.get(ENV_DIR):
            return Path(os.environ[ENV_DIR]).expanduser()
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        return base / "lerobot_pad" / "latents"
    return Path(setting).expanduser()


def encoder_identity(encoder: PixelEncoder | VaeEncoder, name: str) -> dict:
    """What the latents of an image encoder depend on: its kind, its weights and config, its input size."""
    if isinstance(encoder, PixelEncoder):
        return {"kind": "pixels", "size": encoder.size, "channels": encoder.latent_channels}
    local = Path(name).expanduser()
    return {
        "kind": "sd-vae",
        "name": str(local.resolve()) if local.exists() else name,
        "config": {k: v for k, v in sorted(dict(encoder.vae.config).items()) if not k.startswith("_")},
        "weights": module_fingerprint(encoder.vae),
        "scaling_factor": encoder.scaling_factor,
        "size": encoder.size,
    }


def cache_key(config: PadConfig, meta, encoder: PixelEncoder | VaeEncoder) -> dict:
    """Everything the cached latents depend on, as JSON values (compared with the stored key.json)."""
    key = {
        "format": FORMAT,
        "dataset": dataset_identity(meta),
        "camera": config.camera_key,
        "image_size": config.image_size,
        "encoder": encoder_identity(encoder, config.vae),
        "latent_shape": [encoder.latent_channels, encoder.latent_size, encoder.latent_size],
        "dtype": config.latent_cache_dtype,
        "thumbnail": THUMBNAIL,
    }
    return json.loads(json.dumps(key, sort_keys=True))


def open_latent_cache(
    config: PadConfig,
    meta,
    encoder: PixelEncoder | VaeEncoder,
    root: Path | None = None,
    batch_size: int = 32,
    num_workers: int = 0,
) -> LatentStore:
    """The cache of `config`'s camera and encoder for the dataset of `meta`, built now if missing."""
    root = root or cache_root(config)
    if root is None:
        raise ValueError("The latent cache is off (latent_cache=off, or 'auto' with image_encoder=pixels).")
    key = cache_key(config, meta, encoder)
    parameter = next(encoder.parameters(), None)
    device = parameter.device if parameter is not None else torch.device("cpu")

    @torch.no_grad()
    def encode(frames: Tensor) -> Tensor:
        with torch.autocast(device.type, enabled=False):  # the latents do not depend on the caller's autocast
            return encoder.encode(frames.to(device)).float()

    def fill(writer) -> None:
        with torch.random.fork_rng(devices=[]):  # a build on first use leaves the training's random stream as it was
            encode_dataset_frames(meta, config.camera_key, encode, writer.add, batch_size, num_workers)

    shape = (encoder.latent_channels, encoder.latent_size, encoder.latent_size)
    label = f"{meta.repo_id}-{config.camera_key}"
    store = open_or_build(root, key, label, int(meta.total_frames), shape, config.latent_cache_dtype, fill, logging.info)
    logging.info("PAD latent cache: %s (%d frames, %.1f MB)", store.folder, len(store), store.nbytes / 1e6)
    return store


class TrainingLatents:
    """PadPolicy's view of the cache: the latents of a training batch's k+1 frames, or None when the batch
    is not a dataset sample (no "index"). Opens (or builds) the store on first use."""

    def __init__(self, config: PadConfig, meta, encoder: PixelEncoder | VaeEncoder):
        self.config, self.meta, self.encoder = config, meta, encoder
        self.bounds = EpisodeBounds(meta)
        self.store: LatentStore | None = None

    @classmethod
    def for_policy(cls, config: PadConfig, meta, encoder) -> TrainingLatents | None:
        return None if meta is None or cache_root(config) is None else cls(config, meta, encoder)

    def latents(self, batch: dict[str, Tensor], frames: Tensor) -> Tensor | None:
        """frames (B, k+1, 3, H, W) of the batch -> their latents (B, k+1, C, h, w), checked, or None."""
        if "index" not in batch or "episode_index" not in batch:
            return None
        if self.store is None:
            self.store = open_latent_cache(self.config, self.meta, self.encoder)
        indices = self.bounds.frame_indices(batch["index"], batch["episode_index"], self.config.observation_delta_indices)
        self.store.check(indices, frames)
        return self.store.gather(indices).to(device=frames.device, dtype=frames.dtype)
