"""The latent cache of PAD's frozen encoders during training: every stored frame of the dataset is decoded
and encoded once per dataset (and encoder), not k+1 times per training sample.

    lerobot-pad-cache-latents (lerobot_pad.cli.cache_latents) builds it ahead, or the first training
    forward builds it (a tqdm bar). With the cache on, LeRobot loads only the current row of each
    observation key and of the action (PadConfig.observation_delta_indices and action_delta_indices are
    None) and PadPolicy.forward completes the sample from the cache (`TrainingLatents.sample`):

    batch["index"], batch["episode_index"] -> EpisodeBounds -> (B, k+1) global frame indices
        -> LatentStore.check(thumbnail of the batch's current frame) -> LatentStore.gather -> latents
        (the camera's store, and the extra modality's when there is one; the k future states, for
        pose_target="state", or the action chunk, for "action", from the dataset's column, read once)

A batch that still holds the k+1 decoded frames (a dataset opened with PadConfig.frame_delta_indices) is
checked on all of them and served too (`TrainingLatents.latents`).

Only training batches carry "index", and only a policy built with the dataset's metadata (LeRobot's
make_policy during lerobot-train) has a cache: execution (select_action on env frames) never uses it.
The key (`cache_key`) names everything the latents depend on; see lerobot_pad.latents.store.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_pad.configuration_pad import PadConfig, cache_root
from lerobot_pad.latents.frames import EpisodeBounds, dataset_identity, encode_dataset_frames, read_column
from lerobot_pad.latents.store import FORMAT, THUMBNAIL, LatentStore, module_fingerprint, open_or_build
from lerobot_pad.model.image_encoders import PixelEncoder, VaeEncoder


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


def cache_key(config: PadConfig, meta, encoder: PixelEncoder | VaeEncoder, camera_key: str | None = None) -> dict:
    """Everything the cached latents of `camera_key` (default: the policy's camera) depend on, as JSON
    values (compared with the stored key.json)."""
    key = {
        "format": FORMAT,
        "dataset": dataset_identity(meta),
        "camera": camera_key or config.camera_key,
        "image_size": encoder.size,
        "encoder": encoder_identity(encoder, config.vae),
        "latent_shape": [encoder.latent_channels, encoder.latent_size, encoder.latent_size],
        "dtype": config.latent_cache_dtype,
        "thumbnail": THUMBNAIL,
    }
    return json.loads(json.dumps(key, sort_keys=True))


def open_latent_caches(
    config: PadConfig,
    meta,
    encoders: dict[str, PixelEncoder | VaeEncoder],
    root: Path | None = None,
    batch_size: int = 32,
    num_workers: int = 0,
) -> dict[str, LatentStore]:
    """The caches of the dataset of `meta`, one per camera of `encoders` ({camera: its encoder}), those
    missing built now in one pass over the dataset. An encoder sees the frames' first `latent_channels`
    channels (the extra modality's depth is stored as 3 equal channels and encoded as one)."""
    root = root or cache_root(config)
    if root is None:
        raise ValueError("The latent cache is off (latent_cache=off): pass a folder or 'auto' to use one.")
    keys = list(encoders)

    def encoding(encoder: PixelEncoder | VaeEncoder) -> Callable[[Tensor], Tensor]:
        parameter = next(encoder.parameters(), None)
        device = parameter.device if parameter is not None else torch.device("cpu")

        @torch.no_grad()
        def encode(frames: Tensor) -> Tensor:
            with torch.autocast(device.type, enabled=False):  # the latents do not depend on the caller's autocast
                return encoder.encode(frames[:, : encoder.latent_channels].to(device)).float()

        return encode

    def open_from(i: int, writers: dict) -> dict[str, LatentStore]:
        """Stores keys[i:], each built store's writer waiting (its lock held) until the one pass that
        the innermost level makes for every writer gathered."""
        if i == len(keys):
            if writers:
                sinks = {k: (encoding(encoders[k]), w.add) for k, w in writers.items()}
                with torch.random.fork_rng(devices=[]):  # a build on first use keeps the training's random stream
                    encode_dataset_frames(meta, sinks, batch_size, num_workers)
            return {}
        key, encoder, inner = keys[i], encoders[keys[i]], None

        def fill(writer) -> None:
            nonlocal inner
            inner = open_from(i + 1, {**writers, key: writer})

        shape = (encoder.latent_channels, encoder.latent_size, encoder.latent_size)
        store = open_or_build(root, cache_key(config, meta, encoder, key), f"{meta.repo_id}-{key}",
                              int(meta.total_frames), shape, config.latent_cache_dtype, fill, logging.info,
                              int(config.input_features[key].shape[0]))
        if inner is None:  # built before: the others go on without it
            inner = open_from(i + 1, writers)
        logging.info("PAD latent cache: %s (%d frames, %.1f MB)", store.folder, len(store), store.nbytes / 1e6)
        return {key: store, **inner}

    return open_from(0, {})


def open_latent_cache(
    config: PadConfig,
    meta,
    encoder: PixelEncoder | VaeEncoder,
    root: Path | None = None,
    batch_size: int = 32,
    num_workers: int = 0,
    camera_key: str | None = None,
) -> LatentStore:
    """The cache of `camera_key`'s frames (default: the policy's main camera) encoded by `encoder`."""
    key = camera_key or config.camera_key
    return open_latent_caches(config, meta, {key: encoder}, root, batch_size, num_workers)[key]


@dataclass
class SampleLatents:
    """A training sample's k+1 frames as the denoiser sees them (now first), and its pose targets when
    they came from the cache (future states or action chunk)."""

    image: Tensor  # (B, k+1, C, h, N*w) latents of the cameras' frames side by side: now, then the k future ones
    extra: Tensor | None  # (B, k+1, Ce, he, we) latents of the extra modality; None: the batch has none
    future_states: Tensor | None  # (B, k, S) observation.state at the k future frames; None unless
    # pose_target="state". From TrainingLatents.sample unnormalised (the dataset's column); PadPolicy
    # normalises them as LeRobot's preprocessor normalises the batch.
    actions: Tensor | None = None  # (B, horizon, A) the action chunk from now; None unless pose_target=
    # "action" and the sample came from the cache (else the batch holds it). Unnormalised from
    # TrainingLatents.sample, normalised by PadPolicy, like future_states.


class TrainingLatents:
    """PadPolicy's view of the cache: the latents of a training batch's k+1 frames. Opens (or builds) the
    stores (and reads the episode bounds) on first use: each camera's (`stores`), the extra modality's
    (`extra_store`)."""

    def __init__(self, config: PadConfig, meta, encoder: PixelEncoder | VaeEncoder, extra: PixelEncoder | None = None):
        self.config, self.meta, self.encoder, self.extra_encoder = config, meta, encoder, extra
        self.bounds: EpisodeBounds | None = None
        self.stores: dict[str, LatentStore] = {}
        self.extra_store: LatentStore | None = None
        self._columns: dict[str, Tensor] = {}  # (total_frames, D) observation.state / action, unnormalised

    @property
    def store(self) -> LatentStore | None:
        """The main camera's store, once opened."""
        return self.stores.get(self.config.camera_key)

    @classmethod
    def for_policy(cls, config: PadConfig, meta, encoder, extra: PixelEncoder | None = None) -> TrainingLatents | None:
        return None if meta is None or cache_root(config) is None else cls(config, meta, encoder, extra)

    @staticmethod
    def serves(batch: dict[str, Tensor]) -> bool:
        """Whether `batch` is a dataset sample the cache can complete (it carries its frame indices)."""
        return "index" in batch and "episode_index" in batch

    def _open(self) -> None:
        """Opens every camera's store and the extra modality's (when the dataset has it), building those
        missing in one pass over the dataset."""
        c = self.config
        encoders = dict.fromkeys(c.camera_keys, self.encoder)
        if c.extra_feature and self.extra_encoder is not None and c.extra_feature in self.meta.features:
            encoders[c.extra_feature] = self.extra_encoder
        stores = open_latent_caches(c, self.meta, encoders)
        self.extra_store = stores.pop(c.extra_feature, None) if c.extra_feature else None
        self.stores = stores

    def _image_store(self, camera: str | None = None) -> LatentStore:
        if not self.stores:
            self._open()
        return self.stores[camera or self.config.camera_key]

    def _extra_store(self) -> LatentStore:
        if not self.stores:
            self._open()
        if self.extra_store is None:
            raise KeyError(f"{self.config.extra_feature!r} is not a feature of the dataset {self.meta.repo_id}.")
        return self.extra_store

    def _frame_indices(self, batch: dict[str, Tensor], deltas: list[int] | None = None) -> Tensor:
        """(B, T) global indices of the batch's frames at `deltas` (default: the k+1 frames of a sample),
        clamped to each sample's episode as LeRobot does."""
        if self.bounds is None:
            self.bounds = EpisodeBounds(self.meta)
        deltas = self.config.frame_delta_indices if deltas is None else deltas
        return self.bounds.frame_indices(batch["index"], batch["episode_index"], deltas)

    def _column(self, key: str) -> Tensor:
        if key not in self._columns:
            self._columns[key] = read_column(self.meta, key)
        return self._columns[key]

    def latents(self, batch: dict[str, Tensor], frames: Tensor, camera: str | None = None) -> Tensor | None:
        """frames (B, k+1, 3, H, W) of the batch's `camera` (default: the main one) -> their latents
        (B, k+1, C, h, w), checked, or None."""
        if not self.serves(batch):
            return None
        store = self._image_store(camera)
        indices = self._frame_indices(batch)
        store.check(indices, frames)
        return store.gather(indices).to(device=frames.device, dtype=frames.dtype)

    def sample(self, batch: dict[str, Tensor]) -> SampleLatents:
        """A batch holding only the current frame (B, 3, H, W) of each observation key -> its k+1 latents
        (and its future states or action chunk), after checking the current frames against the stores."""
        c = self.config
        frame = batch[c.camera_key]  # (B, 3, H, W)
        indices = self._frame_indices(batch)  # (B, k+1)
        latents = []
        for camera in c.camera_keys:
            store = self._image_store(camera)
            store.check(indices[:, 0], batch[camera])
            latents.append(store.gather(indices).to(device=frame.device, dtype=frame.dtype))
        image = torch.cat(latents, dim=-1)  # (B, k+1, C, h, N*w)
        extra = None
        if c.extra_feature and c.extra_feature in batch:
            extra_store = self._extra_store()
            extra_store.check(indices[:, 0], batch[c.extra_feature])
            extra = extra_store.gather(indices).to(device=frame.device, dtype=frame.dtype)
        future_states = actions = None
        if c.pose_target == "state":
            future_states = self._column(OBS_STATE)[indices[:, 1:]].to(device=frame.device, dtype=frame.dtype)
        else:  # (B, horizon, A): the rows LeRobot's action delta timestamps load, clamped to the episode
            rows = self._frame_indices(batch, c.action_chunk_indices)
            actions = self._column(ACTION)[rows].to(device=frame.device, dtype=frame.dtype)
        return SampleLatents(image, extra, future_states, actions)
