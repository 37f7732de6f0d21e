"""PadPolicy's door: a LeRobot batch turned into what the joint denoiser takes, with the frozen encoders,
the latent cache and the normalisers handed in.

    training(batch)    -> (current, present, text, clean): the clean current value and presence (B,) of
                          each modality, the instruction embedding, and the clean future values to learn
    observation(batch) -> (current, present, text): what acting conditions on
    analysis(batch, m) -> (current, present, text, given): the analysis modes' conditioning, where the
                          batch's own future frames or pose targets are given to the denoiser

A training batch holds the k+1 frames of each camera (B, k+1, C, H, W), or only the current one when
the latent cache serves the k future latents (B, C, H, W); an observation holds the current one. The
cameras' latents are laid side by side along the width, (B, T, Cl, h, N*h), the image modality of
several cameras; the presence bundle then holds `CAMERAS` (B, N) beside each modality's (B,).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_pad.configuration_pad import PadConfig
from lerobot_pad.features import EXTRA_IS_PAD, POSE_IS_PAD, camera_is_pad
from lerobot_pad.latents.training import SampleLatents, TrainingLatents
from lerobot_pad.model.augment import draw_shifts, shift_frames
from lerobot_pad.model.dit import CAMERAS, EXTRA, IMAGE, POSE, JointDiTSpec, camera_columns
from lerobot_pad.model.image_encoders import PixelEncoder, VaeEncoder
from lerobot_pad.model.text_encoders import TextEncoder

Bundle = dict[str, Tensor]  # {modality: tensor}


@dataclass(frozen=True)
class Rows:
    """What a batch holds per sample, decided once at the door (`PadInputs.rows`): `frames`, the k+1 rows
    of every observation key (cameras, state, extra: (B, k+1, ...), LeRobot's delta frames) or only the
    current one ((B, ...): execution, or training with the latent cache); `chunk`, the action chunk
    (B, horizon, A) or no chunk."""

    frames: bool
    chunk: bool


@dataclass
class FrozenEncoders:
    """Frozen pretrained encoders. Kept outside the module tree so that they are not saved into
    model.safetensors, not optimised and not wrapped by DDP; the checkpoint names them instead."""

    image: PixelEncoder | VaeEncoder
    text: TextEncoder
    extra: PixelEncoder | None


class PadInputs:
    """LeRobot batches -> the denoiser's bundles. `normalize_state` / `normalize_action` map robot units
    to the policy's space (the latent cache serves raw dataset values)."""

    def __init__(self, config: PadConfig, spec: JointDiTSpec, encoders: FrozenEncoders,
                 latent_cache: TrainingLatents | None, normalize_state: Callable[[Tensor], Tensor],
                 normalize_action: Callable[[Tensor], Tensor]) -> None:
        self.config, self.spec, self.encoders, self.latent_cache = config, spec, encoders, latent_cache
        self.normalize_state, self.normalize_action = normalize_state, normalize_action

    # --- the doors -----------------------------------------------------------------------------------
    def training(self, batch: dict[str, Tensor], shift: bool) -> tuple[Bundle, Bundle, Tensor, Bundle]:
        """(current, present, text, clean) of a training batch; `shift`: apply config.random_shift."""
        rows = self.rows(batch)
        sample = self.sample_latents(batch, rows=rows)  # the k+1 latents, encoded now or from the cache
        if shift and self.config.random_shift > 0:
            sample = self.randomly_shifted(sample)
        current, present, text = self.conditioning(batch, sample, rows=rows)
        return current, present, text, self.targets(batch, present, sample=sample, rows=rows)

    def observation(self, batch: dict[str, Tensor]) -> tuple[Bundle, Bundle, Tensor]:
        """(current, present, text) of an observation: the current frame encoded, no cache involved."""
        return self.conditioning(batch)

    def analysis(self, batch: dict[str, Tensor], mode: str) -> tuple[Bundle, Bundle, Tensor, Bundle]:
        """(current, present, text, given) for "forward_dynamics" (the batch's pose targets given),
        "inverse_dynamics" (its future frames given) or "video" (nothing given)."""
        rows = self.rows(batch)
        # Inverse dynamics is given the future frames: their latents and the current one in one pass.
        sample = self.sample_latents(batch, rows=rows) if mode == "inverse_dynamics" else None
        current, present, text = self.conditioning(batch, sample, rows=rows)
        given = {}
        if mode in ("forward_dynamics", "inverse_dynamics"):
            only = (POSE,) if mode == "forward_dynamics" else (IMAGE, EXTRA)
            given = self.targets(batch, present, only, sample=sample, rows=rows)
        return current, present, text, given

    def rows(self, batch: dict[str, Tensor]) -> Rows:
        """Whether the batch holds each sample's k+1 observation rows and its action chunk (see `Rows`),
        checked against every key that must agree."""
        c = self.config
        self.check_cameras(batch)
        if OBS_STATE not in batch:
            raise KeyError(f"PAD needs {OBS_STATE!r} in the batch; got keys {sorted(batch)}.")
        shapes = {key: tuple(batch[key].shape) for key in c.camera_keys}
        if any(len(shape) not in (4, 5) for shape in shapes.values()) or len({len(v) for v in shapes.values()}) > 1:
            raise ValueError(f"PAD's cameras should each be (B, 3, H, W), or (B, k+1, 3, H, W) with the policy's "
                             f"delta frames, all alike; got {shapes}.")
        frames = len(shapes[c.camera_key]) == 5
        if batch[OBS_STATE].ndim != (3 if frames else 2):
            raise ValueError(f"{OBS_STATE} is {tuple(batch[OBS_STATE].shape)} beside cameras {shapes}: a batch holds "
                             "the k+1 rows of every observation key (LeRobot's delta frames) or only the current one.")
        action = batch.get(ACTION)
        return Rows(frames=frames, chunk=action is not None and action.ndim == 3)

    # --- the pieces ----------------------------------------------------------------------------------
    def current_pose(self, batch: dict[str, Tensor], rows: Rows | None = None) -> Tensor:
        """The current observation.state, (B, S): the first of the delta frames in training (the only one
        with the latent cache), the only one at execution. The one place that decides which state row is "now"."""
        rows = rows or self.rows(batch)
        state = batch[OBS_STATE][:, 0] if rows.frames else batch[OBS_STATE]
        if state.shape[-1] != self.config.state_dim:
            raise ValueError(
                f"observation.state has size {state.shape[-1]} but this policy was built for {self.config.state_dim}: "
                "use a checkpoint trained on the same robot, or fine-tune this one on that robot's data."
            )
        return state

    def sample_latents(self, batch: dict[str, Tensor], rows: Rows | None = None) -> SampleLatents:
        """The latents of a training batch's k+1 frames: encoded now (or taken from the latent cache,
        checked) when the batch holds the k+1 decoded frames; from the latent cache, with the pose targets
        (future states or action chunk), when it holds only the current one (LeRobot loads that when the
        cache is on)."""
        c, rows = self.config, rows or self.rows(batch)
        if not rows.frames:  # (B, 3, H, W): only the current frame
            return self.cached_sample(batch)
        latents = []
        for key in c.camera_keys:
            frames = batch[key]  # (B, k+1, 3, H, W)
            if frames.shape[1] != c.n_future_frames + 1:
                raise ValueError(
                    f"{key} should hold k+1={c.n_future_frames + 1} frames per sample (or only the current "
                    f"one, with the latent cache), got {tuple(frames.shape)}: load the dataset with the policy's "
                    "delta timestamps (LeRobot's make_dataset does; lerobot_pad.loading.open_dataset loads the k+1)."
                )
            cached = None if self.latent_cache is None else self.latent_cache.latents(batch, frames, key)
            latents.append(_encode(self.encoders.image, frames) if cached is None else cached)
        image = torch.cat(latents, dim=-1)  # (B, k+1, Cl, h, N*h)
        frames = batch[c.camera_key]
        extra = self.extra_frames(batch)  # (B, k+1, Ce, H, W)
        if extra is not None and (extra.ndim != 5 or extra.shape[1] != frames.shape[1]):  # (B, k+1, Ce, H, W)
            raise ValueError(f"{c.extra_feature} should hold the k+1 frames of {c.camera_key}, got {tuple(extra.shape)}.")
        future_states = batch[OBS_STATE][:, 1:] if c.pose_target == "state" else None  # (B, k, S)
        return SampleLatents(image, None if extra is None else _encode(self.encoders.extra, extra), future_states)

    def randomly_shifted(self, sample: SampleLatents) -> SampleLatents:
        """The sample's k+1 frames moved by one random offset per sample and camera (config.random_shift),
        each camera within its own tile; the extra modality by the main camera's offset, scaled to its size."""
        most, image = self.config.random_shift, sample.image  # (B, T, C, h, N*h)
        cameras = image.shape[-1] // image.shape[-2]
        shifts = [draw_shifts(image.shape[0], most, image.device) for _ in range(cameras)]  # (B, 2) each
        tiles = image.chunk(cameras, dim=-1)
        image = torch.cat([shift_frames(tile, shift, most) for tile, shift in zip(tiles, shifts, strict=True)], dim=-1)
        extra = sample.extra
        if extra is not None:
            scale = extra.shape[-2] / sample.image.shape[-2]
            extra = shift_frames(extra, torch.round(shifts[0] * scale), round(most * scale))
        return replace(sample, image=image, extra=extra)

    def cached_sample(self, batch: dict[str, Tensor]) -> SampleLatents:
        """A batch holding only the current frame of each observation key, completed from the latent cache."""
        c = self.config
        if self.latent_cache is None or not TrainingLatents.serves(batch):
            why = "the policy was built without dataset_meta" if self.latent_cache is None else (
                "the batch has no 'index' / 'episode_index' of a LeRobotDataset sample")
            raise ValueError(
                f"{c.camera_key} holds only the current frame {tuple(batch[c.camera_key].shape)}, as LeRobot loads a "
                f"dataset when the latent cache is on (latent_cache={c.latent_cache!r}), but {why}, so there is no "
                "cache to take the k future frames from: build the policy with dataset_meta (LeRobot's make_policy "
                "does), or train with --policy.latent_cache=off so that LeRobot loads the k+1 frames."
            )
        cached = self.latent_cache.sample(batch)
        states = None if cached.future_states is None else self.normalize_state(cached.future_states)
        actions = None if cached.actions is None else self.normalize_action(cached.actions)
        return replace(cached, future_states=states, actions=actions)

    def conditioning(
        self, batch: dict[str, Tensor], sample: SampleLatents | None = None, rows: Rows | None = None
    ) -> tuple[dict[str, Tensor], dict[str, Tensor], Tensor]:
        """(current, present, text): the clean current value and the presence (B,) of each modality,
        and the instruction embedding (B, text_dim). sample: the batch's latents when the caller has them
        (training), else the current frames are encoded."""
        c, rows = self.config, rows or self.rows(batch)
        if sample is None:
            now = [batch[key][:, 0] if rows.frames else batch[key] for key in c.camera_keys]  # (B, 3, H, W)
            for key, image in zip(c.camera_keys, now, strict=True):
                if image.shape[1] != 3:
                    raise ValueError(f"{key} has {image.shape[1]} channels; PAD expects RGB (B, 3, H, W).")
            image_now = torch.cat([_encode(self.encoders.image, image[:, None])[:, 0] for image in now], dim=-1)
        else:
            image_now = sample.image[:, 0]  # (B, Cl, h, N*h)
        b, device, dtype = image_now.shape[0], image_now.device, batch[c.camera_key].dtype
        pose_present = _presence(batch.get(POSE_IS_PAD), b, device)
        present = {IMAGE: torch.ones(b, device=device), POSE: pose_present}
        cameras = self.camera_presence(batch, b, device)
        if cameras is not None:  # a missing camera's filler pixels condition nothing
            present[CAMERAS] = cameras
            image_now = image_now * camera_columns(cameras, image_now.shape[-1])
        current = {
            IMAGE: image_now.to(dtype),
            POSE: self.current_pose(batch, rows).to(dtype) * pose_present[:, None],  # (B, S); video-only: zeros
        }
        if c.extra_feature:
            # A batch without the key (e.g. LeRobot's Meta-World env gives no depth) has no extra modality.
            if sample is not None:
                extra_now = None if sample.extra is None else sample.extra[:, 0]
            else:
                extra = self.extra_frames(batch)
                extra = None if extra is None else extra[:, :1] if rows.frames else extra[:, None]
                extra_now = None if extra is None else _encode(self.encoders.extra, extra)[:, 0]
            if extra_now is None:
                present[EXTRA] = torch.zeros(b, device=device)
                current[EXTRA] = torch.zeros(b, *self.extra_latent_shape(1)[1:], device=device, dtype=dtype)
            else:
                present[EXTRA] = _presence(batch.get(EXTRA_IS_PAD), b, device)
                current[EXTRA] = extra_now.to(dtype) * present[EXTRA][:, None, None, None]
        tasks = batch.get("task")
        tasks = [""] * b if tasks is None else [tasks] * b if isinstance(tasks, str) else list(tasks)
        text = self.encoders.text(tasks).to(device=device, dtype=dtype)  # (B, text_dim)
        return current, present, text

    def targets(
        self,
        batch: dict[str, Tensor],
        present: dict[str, Tensor],
        only: tuple[str, ...] = (IMAGE, POSE, EXTRA),
        sample: SampleLatents | None = None,
        rows: Rows | None = None,
    ) -> dict[str, Tensor]:
        """The clean future values the denoiser learns, of the modalities in `only`: image (B, k*C, h, w)
        from the k future frames, pose (B, n*d) from the action chunk or the future states, extra
        (B, k*Ce, he, we). sample: the batch's latents when the caller has them (else made here if needed)."""
        c, rows, out = self.config, rows or self.rows(batch), {}
        dtype = batch[c.camera_key].dtype
        # Pose targets a batch holds itself (the action chunk, or the k+1 delta states) need no latents:
        # forward dynamics asks for the poses only, and should not encode the k+1 frames to get them.
        key, in_batch = (ACTION if c.pose_target == "action" else OBS_STATE), None
        if POSE in only:
            if key not in batch:
                raise KeyError(f"PAD needs {key!r} in the batch for its pose targets; got keys {sorted(batch)}.")
            held = rows.chunk if c.pose_target == "action" else rows.frames
            in_batch = batch[key] if held else None  # (B, horizon, A) or (B, k+1, S)
            if in_batch is not None and c.pose_target == "state":
                in_batch = in_batch[:, 1:]  # (B, k, S)
        needs_sample = IMAGE in only or (EXTRA in only and c.extra_feature) or (POSE in only and in_batch is None)
        if sample is None and needs_sample:
            sample = self.sample_latents(batch, rows=rows)
        if IMAGE in only:
            out[IMAGE] = sample.image[:, 1:].flatten(1, 2).to(dtype)
        if POSE in only:
            poses = in_batch
            if poses is None:  # only the current row: the latent cache took the targets from the dataset
                poses = sample.actions if c.pose_target == "action" else sample.future_states
            if poses is None:
                what = "the action chunk" if c.pose_target == "action" else "the k+1 delta states"
                raise ValueError(
                    f"{key} should hold {what} per sample, got {tuple(batch[key].shape)}: load the dataset with "
                    "the policy's delta timestamps (lerobot_pad.loading.frame_delta_timestamps), or train with the "
                    "latent cache of a policy built with dataset_meta."
                )
            out[POSE] = poses.flatten(1).to(dtype) * present[POSE][:, None]  # video-only: zeros
        if EXTRA in only and c.extra_feature:
            if sample.extra is None:  # a batch without the extra key: zeros (masked by its presence)
                b, device = batch[c.camera_key].shape[0], batch[c.camera_key].device
                out[EXTRA] = torch.zeros(b, *self.extra_latent_shape(c.n_future_frames), dtype=dtype,
                                         device=device).flatten(1, 2)
            else:
                out[EXTRA] = sample.extra[:, 1:].flatten(1, 2).to(dtype)  # (B, k*Ce, he, we)
        return out

    def check_cameras(self, batch: dict[str, Tensor]) -> None:
        if missing := [key for key in self.config.camera_keys if key not in batch]:
            raise KeyError(
                f"PAD needs the cameras {missing} in the batch (it was trained on {self.config.camera_keys}); "
                f"got keys {sorted(batch)}. A robot or env must give every camera the policy saw."
            )

    def camera_presence(self, batch: dict[str, Tensor], batch_size: int, device: torch.device) -> Tensor | None:
        """(B, N) float, 1 = the sample has this camera, from its `<camera>_is_pad` flags; None when the
        batch flags none (every camera present)."""
        flags = [batch.get(camera_is_pad(key)) for key in self.config.camera_keys]
        if all(flag is None for flag in flags):
            return None
        return torch.stack([_presence(flag, batch_size, device) for flag in flags], dim=1)

    def extra_frames(self, batch: dict[str, Tensor]) -> Tensor | None:
        """The extra modality's frames, (B, [T,] Ce, H, W), its first `extra_channels` channels; None when
        the batch lacks the key."""
        extra = batch.get(self.config.extra_feature)
        return None if extra is None else extra[..., : self.config.extra_channels, :, :]

    def extra_latent_shape(self, frames: int) -> tuple[int, int, int, int]:
        s = self.spec
        return (frames, s.extra_channels, s.extra_size, s.extra_size)


def _encode(encoder: PixelEncoder | VaeEncoder, frames: Tensor) -> Tensor:
    """(B, T, C, H, W) in [0, 1] -> (B, T, Cl, h, w) latents."""
    latents = encoder.encode(frames.flatten(0, 1))
    return latents.view(*frames.shape[:2], *latents.shape[1:])


def _presence(is_pad: Tensor | None, batch_size: int, device: torch.device) -> Tensor:
    """(B,) float, 1 = present, from a dataset's `<modality>_is_pad` flags (absent: all present)."""
    if is_pad is None:
        return torch.ones(batch_size, device=device)
    return (~is_pad.to(device).bool().reshape(batch_size, -1)[:, 0]).float()
