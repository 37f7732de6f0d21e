"""PAD policy: the LeRobot glue around PAD's joint diffusion over images and poses.

    training  : LeRobot batch (frames now, t+i, ..., t+k*i; or only now, the rest from the latent cache)
                -> frozen encoders -> the modality bundle -> PadDiffusion.compute_loss -> weighted by the
                lambda ramp -> (loss, logged losses)
    execution : observation -> PadDiffusion.sample -> PadPrediction -> executor -> (B, action_dim)

PadPolicy is the only place that knows LeRobot's batch keys. Normalisation is LeRobot's: its processors
normalise the batches, and the pose controller's maps to robot units are LeRobot's normaliser steps with
the statistics kept in the checkpoint.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, replace

import torch
from huggingface_hub import ModelCard
from lerobot.configs.types import NormalizationMode
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import NormalizerProcessorStep, TransitionKey, UnnormalizerProcessorStep
from lerobot.processor.converters import create_transition
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_pad.checkpoints import (
    check_checkpoint_shapes,
    dataset_fingerprint,
    feature_shapes,
    keep_legacy_position_layout,
    load_matching_tensors,
    model_card_text,
    summarize,
    take_dataset_features,
)
from lerobot_pad.configuration_pad import PadConfig
from lerobot_pad.control.executors import RobotUnits, make_executor
from lerobot_pad.diffusion import NoiseSchedule, PadDiffusion, PadPrediction
from lerobot_pad.feature_stats import FeatureStats, normalizer_step
from lerobot_pad.features import EXTRA_IS_PAD, POSE_IS_PAD
from lerobot_pad.model.augment import draw_shifts, shift_frames
from lerobot_pad.model.dit import EXTRA, IMAGE, POSE, JointDiT, JointDiTSpec
from lerobot_pad.model.ema import DenoiserEma
from lerobot_pad.model.image_encoders import PixelEncoder, VaeEncoder, load_image_encoder
from lerobot_pad.model.text_encoders import TextEncoder, load_text_encoder
from lerobot_pad.training_latents import SampleLatents, TrainingLatents


@dataclass
class FrozenEncoders:
    """Frozen pretrained encoders. Kept outside the module tree so that they are not saved into
    model.safetensors, not optimised and not wrapped by DDP; the checkpoint names them instead."""

    image: PixelEncoder | VaeEncoder
    text: TextEncoder
    extra: PixelEncoder | None


class PadPolicy(PreTrainedPolicy):
    """PAD: one DiT denoising future image latents and future poses jointly (Guo et al., 2024)."""

    config_class = PadConfig
    name = "pad"

    def __init__(self, config: PadConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        if dataset_meta is not None:
            take_dataset_features(config, dataset_meta)
        config.validate_features()
        self.config = config
        image = load_image_encoder(config.image_encoder, config.vae, config.image_size)
        extra = PixelEncoder(config.extra_channels, config.extra_size) if config.extra_feature else None
        self.encoders = FrozenEncoders(image, load_text_encoder(config.text_encoder, config.text_max_length), extra)
        # The dataset's encoded frames, when training on one (config.latent_cache); never at execution.
        self._latent_cache = TrainingLatents.for_policy(config, dataset_meta, image, extra)
        self.spec = JointDiTSpec(
            depth=config.depth,
            hidden_size=config.hidden_size,
            num_heads=config.num_heads,
            mlp_ratio=config.mlp_ratio,
            n_future=config.n_future_frames,
            latent_channels=image.latent_channels,
            latent_size=image.latent_size,
            patch_size=config.patch_size,
            pose_current_dim=config.state_dim,
            pose_target_dim=self.pose_shape[0] * self.pose_shape[1],
            text_dim=self.encoders.text.dim,
            extra_channels=config.extra_channels,
            extra_size=config.extra_size,
            extra_patch_size=config.extra_patch_size,
            image_attends_to_other_modalities=config.image_attends_to_other_modalities,
            pose_timestep=config.noise_levels == "independent",
            pose_embedding=config.pose_embedding,
            position_layout=config.position_layout,
            pose_keypoints=config.pose_keypoints,
        )
        _check_patch_size(config, image)
        if 2 * config.random_shift >= image.latent_size:
            raise ValueError(
                f"random_shift={config.random_shift} latent pixels moves the {image.latent_size}x{image.latent_size} "
                f"latents by half their size or more: use at most {max(0, (image.latent_size - 1) // 2)} (e.g. 2)."
            )
        pose_mode = config.normalization_mapping["ACTION" if config.pose_target == "action" else "STATE"]
        self.diffusion = PadDiffusion(
            JointDiT(self.spec),
            NoiseSchedule(
                config.num_train_timesteps, config.beta_schedule, config.beta_start, config.beta_end,
                config.prediction_type, config.noise_levels, dict(config.noise_level_mix), config.snr_gamma,
            ),
            clip={
                IMAGE: config.clip_sample and config.image_encoder == "pixels",
                POSE: config.clip_sample and NormalizationMode(pose_mode) is NormalizationMode.MIN_MAX,
                EXTRA: config.clip_sample,
            },
            clip_range=config.clip_sample_range,
            solver=config.solver,
        )
        # The weights PAD acts with once trained (config.ema_decay > 0): an average of the denoiser's.
        self.ema = DenoiserEma(self.diffusion.model, config.ema_decay) if config.ema_decay > 0 else None
        # Optimiser steps taken: drives the loss-weight ramp; saved in model.safetensors so it survives
        # save / load and --resume=true.
        self.register_buffer("optimizer_steps", torch.zeros((), dtype=torch.long))
        self.state_stats = FeatureStats(config.state_dim, (dataset_stats or {}).get(OBS_STATE))
        self.action_stats = FeatureStats(config.action_dim, (dataset_stats or {}).get(ACTION))
        # Given statistics win over a checkpoint's (fine-tuning: LeRobot normalises with the new ones).
        self._given_stats = dataset_stats
        self._checkpoint_dataset = config.trained_on
        if dataset_meta is not None:
            config.trained_on = dataset_fingerprint(dataset_meta, (OBS_STATE, ACTION))
        self._adapting = dataset_meta is not None  # a checkpoint loaded now is fine-tuned on this dataset
        self.executor = make_executor(config, RobotUnits(self.unnormalize_state, self.normalize_action))
        self.last_prediction: PadPrediction | None = None
        self._loss_sums: dict[str, float] = {}  # per-modality losses since the last log
        self._loss_count = 0
        self.reset()

    # --- shapes and units ----------------------------------------------------------------------------
    @property
    def model(self) -> JointDiT:
        return self.diffusion.model

    @property
    def acting_model(self) -> JointDiT:
        """The denoiser `predict` samples with: the weights' average once it has been updated, else the model."""
        return self.ema.module if self.ema is not None and self.ema.started else self.diffusion.model

    @property
    def pose_shape(self) -> tuple[int, int]:
        """(n, d) of the pose targets: the action chunk or the k future states."""
        c = self.config
        return (c.action_horizon, c.action_dim) if c.pose_target == "action" else (c.n_future_frames, c.state_dim)

    def _apply(self, fn, recurse: bool = True):
        super()._apply(fn, recurse)  # .to(device) etc. also move the frozen encoders
        for encoder in (self.encoders.image, self.encoders.text, self.encoders.extra):
            if encoder is not None:
                encoder._apply(fn, recurse)
        return self

    def unnormalize_state(self, state: Tensor) -> Tensor:
        """observation.state (or predicted future states) from the policy's space to robot units."""
        step = normalizer_step(UnnormalizerProcessorStep, self.config, OBS_STATE, self.state_stats)
        return step(create_transition(observation={OBS_STATE: state}))[TransitionKey.OBSERVATION][OBS_STATE]

    def normalize_state(self, state: Tensor) -> Tensor:
        """observation.state in robot units to the policy's space, as LeRobot's preprocessor does."""
        step = normalizer_step(NormalizerProcessorStep, self.config, OBS_STATE, self.state_stats)
        return step(create_transition(observation={OBS_STATE: state}))[TransitionKey.OBSERVATION][OBS_STATE]

    def normalize_action(self, action: Tensor) -> Tensor:
        """An action in robot units to the policy's space (the postprocessor undoes it)."""
        step = normalizer_step(NormalizerProcessorStep, self.config, ACTION, self.action_stats)
        return step(create_transition(action=action))[TransitionKey.ACTION]

    # --- LeRobot API ---------------------------------------------------------------------------------
    def get_optim_params(self) -> dict:
        return self.diffusion.parameters()

    def reset(self) -> None:
        self.executor.reset()

    def update(self) -> None:
        """Called by LeRobot's train loop after every optimiser step."""
        self.optimizer_steps += 1
        if self.ema is not None:
            self.ema.update_parameters(self.diffusion.model)
        freq = self.config.loss_log_freq
        if freq > 0 and self._loss_sums and int(self.optimizer_steps) % freq == 0:
            if int(os.environ.get("RANK", "0")) == 0:
                means = ", ".join(f"{k} {v / self._loss_count:.4f}" for k, v in self._loss_sums.items())
                logging.info("PAD step %d, mean over %d batches: %s", int(self.optimizer_steps), self._loss_count, means)
            self._loss_sums, self._loss_count = {}, 0

    def loss_weights(self) -> tuple[float, float, float]:
        """(lambda_image, lambda_pose, lambda_extra) at the current optimiser step."""
        c = self.config
        frac = 1.0 if c.loss_weight_ramp_steps <= 0 else min(1.0, self.optimizer_steps.item() / c.loss_weight_ramp_steps)
        pose = c.pose_loss_weight_start + (c.pose_loss_weight_end - c.pose_loss_weight_start) * frac
        extra = c.extra_loss_weight_start + (c.extra_loss_weight_end - c.extra_loss_weight_start) * frac
        return c.image_loss_weight, pose, extra

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        c = self.config
        sample = self._sample_latents(batch)  # the k+1 latents, decoded now or from the cache
        if self.training and c.random_shift > 0:
            sample = self._randomly_shifted(sample)
        current, present, text = self._conditioning(batch, sample)
        clean = self._targets(batch, present, sample=sample)
        terms = self.diffusion.compute_loss(clean, current, present, text)
        w_image, w_pose, w_extra = self.loss_weights()
        weights = {IMAGE: w_image, POSE: w_pose, EXTRA: w_extra}
        info = {f"{n}_loss": v.item() for n, v in terms.means().items()} | {"pose_loss_weight": w_pose}
        if c.extra_feature:
            info["extra_loss_weight"] = w_extra
        if self.training:
            for k, v in info.items():
                self._loss_sums[k] = self._loss_sums.get(k, 0.0) + v
            self._loss_count += 1
        return terms.combine(weights, reduction), info

    @torch.no_grad()
    def predict(
        self, batch: dict[str, Tensor], num_inference_steps: int | None = None, mode: str = "policy"
    ) -> PadPrediction:
        """One joint denoising from the current observation: future poses and image latents.

        mode (see `PREDICT_MODES`): "policy" denoises both from noise (what select_action runs);
        "forward_dynamics" denoises the frames given the batch's pose targets (its action chunk, or its future
        states); "inverse_dynamics" the pose targets given the batch's future frames (and extra frames);
        "video" the frames alone. The conditioning modes need a training-style batch (the k+1 frames and
        the actions, as `lerobot_pad.loading.open_dataset` loads them with `config.frame_delta_indices`; or
        only the current frame with the latent cache of a policy built with the dataset's metadata), and
        return the given modality as it is.
        Modes other than "policy" are what a model trained with `noise_levels="independent"` learned; a
        shared-noise model runs them by inpainting, less well.
        """
        c, s = self.config, self.spec
        # Inverse dynamics is given the future frames: their latents and the current one in one pass.
        sample = self._sample_latents(batch) if mode == "inverse_dynamics" else None
        current, present, text = self._conditioning(batch, sample)
        shapes = {
            IMAGE: (s.n_future * s.latent_channels, s.latent_size, s.latent_size),
            POSE: (s.pose_target_dim,),
        }
        if c.extra_feature:
            shapes[EXTRA] = (s.n_future * s.extra_channels, s.extra_size, s.extra_size)
        given = {}
        if mode in ("forward_dynamics", "inverse_dynamics"):
            only = (POSE,) if mode == "forward_dynamics" else (IMAGE, EXTRA)
            targets = self._targets(batch, present, only, sample=sample)
            given = {n: v for n, v in targets.items() if n in shapes}
        steps = num_inference_steps or c.num_inference_steps
        b, n = text.shape[0], c.plan_samples if mode == "policy" else 1
        if n > 1:  # n draws per observation in one batch: (B*n, ...), each observation's n in a row
            current = {k: v.repeat_interleave(n, 0) for k, v in current.items()}
            present = {k: v.repeat_interleave(n, 0) for k, v in present.items()}
            text = text.repeat_interleave(n, 0)
        x = self.diffusion.sample(shapes, current, present, text, steps, mode=mode, given=given, model=self.acting_model)
        if n > 1:  # the poses' mean over the n draws; the first draw's frames
            x = {k: v.view(b, n, *v.shape[1:]).mean(1) if k == POSE else v.view(b, n, *v.shape[1:])[:, 0]
                 for k, v in x.items()}
        return PadPrediction(
            poses=x[POSE].view(b, *self.pose_shape),
            image_latents=x[IMAGE].view(b, s.n_future, s.latent_channels, s.latent_size, s.latent_size),
            extra_latents=x[EXTRA].view(b, s.n_future, s.extra_channels, s.extra_size, s.extra_size)
            if c.extra_feature
            else None,
        )

    @torch.no_grad()
    def decode_frames(self, prediction: PadPrediction) -> Tensor:
        """Predicted future frames as images in [0, 1]: (B, k, 3, S, S)."""
        latents = prediction.image_latents
        frames = self.encoders.image.decode(latents.flatten(0, 1))
        return frames.view(*latents.shape[:2], *frames.shape[1:])

    @torch.no_grad()
    def predict_action_chunk(
        self, batch: dict[str, Tensor], num_inference_steps: int | None = None, **kwargs
    ) -> Tensor:
        """(B, action_horizon, action_dim) normalised actions (pose_target="action")."""
        if self.config.pose_target != "action":
            raise NotImplementedError(
                "With pose_target='state' PAD predicts future poses, not actions: use select_action, whose "
                "executor turns them into actions, or predict() for the raw poses."
            )
        self.last_prediction = self.predict(batch, num_inference_steps)
        return self.last_prediction.poses

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, action_dim) normalised; replans when the executor has run out of plan."""
        self.eval()
        pose = self._current_pose(batch)
        if self.executor.needs_plan(pose):
            self.last_prediction = self.predict(batch)
            self.executor.set_plan(self.last_prediction, pose)
        return self.executor.next_action(pose)

    # --- batch -> modality bundle --------------------------------------------------------------------
    def _current_pose(self, batch: dict[str, Tensor]) -> Tensor:
        """The current observation.state, (B, S): the first of the delta frames in training (the only one
        with the latent cache), the only one at execution. The one place that decides which state row is "now"."""
        if OBS_STATE not in batch:
            raise KeyError(f"PAD needs {OBS_STATE!r} in the batch; got keys {sorted(batch)}.")
        state = batch[OBS_STATE]
        state = state[:, 0] if state.ndim == 3 else state
        if state.shape[-1] != self.config.state_dim:
            raise ValueError(
                f"observation.state has size {state.shape[-1]} but this policy was built for {self.config.state_dim}: "
                "use a checkpoint trained on the same robot, or fine-tune this one on that robot's data."
            )
        return state

    def _sample_latents(self, batch: dict[str, Tensor]) -> SampleLatents:
        """The latents of a training batch's k+1 frames: encoded now (or taken from the latent cache,
        checked) when the batch holds the k+1 decoded frames; from the latent cache, with the pose targets
        (future states or action chunk), when it holds only the current one (LeRobot loads that when the
        cache is on)."""
        c = self.config
        if c.camera_key not in batch:
            raise KeyError(f"PAD needs {c.camera_key!r} in the batch; got keys {sorted(batch)}.")
        frames = batch[c.camera_key]  # (B, k+1, 3, H, W), or (B, 3, H, W): only the current frame
        if frames.ndim == 4:
            return self._cached_sample(batch)
        if frames.ndim != 5 or frames.shape[1] != c.n_future_frames + 1:
            raise ValueError(
                f"{c.camera_key} should hold k+1={c.n_future_frames + 1} frames per sample (or only the current "
                f"one, with the latent cache), got {tuple(frames.shape)}: load the dataset with the policy's "
                "delta timestamps (LeRobot's make_dataset does; lerobot_pad.loading.open_dataset loads the k+1)."
            )
        cached = None if self._latent_cache is None else self._latent_cache.latents(batch, frames)
        image = _encode(self.encoders.image, frames) if cached is None else cached
        extra = self._extra_frames(batch)  # (B, k+1, Ce, H, W)
        if extra is not None and (extra.ndim != 5 or extra.shape[1] != frames.shape[1]):
            raise ValueError(f"{c.extra_feature} should hold the k+1 frames of {c.camera_key}, got {tuple(extra.shape)}.")
        states = batch.get(OBS_STATE)
        future_states = states[:, 1:] if c.pose_target == "state" and states is not None and states.ndim == 3 else None
        return SampleLatents(image, None if extra is None else _encode(self.encoders.extra, extra), future_states)

    def _randomly_shifted(self, sample: SampleLatents) -> SampleLatents:
        """The sample's k+1 frames moved by one random offset per sample (config.random_shift); the extra
        modality's by the same fraction of its size."""
        most = self.config.random_shift
        shifts = draw_shifts(sample.image.shape[0], most, sample.image.device)  # (B, 2)
        extra = sample.extra
        if extra is not None:
            scale = extra.shape[-1] / sample.image.shape[-1]
            extra = shift_frames(extra, torch.round(shifts * scale), round(most * scale))
        return replace(sample, image=shift_frames(sample.image, shifts, most), extra=extra)

    def _cached_sample(self, batch: dict[str, Tensor]) -> SampleLatents:
        """A batch holding only the current frame of each observation key, completed from the latent cache."""
        c = self.config
        if self._latent_cache is None or not TrainingLatents.serves(batch):
            why = "the policy was built without dataset_meta" if self._latent_cache is None else (
                "the batch has no 'index' / 'episode_index' of a LeRobotDataset sample")
            raise ValueError(
                f"{c.camera_key} holds only the current frame {tuple(batch[c.camera_key].shape)}, as LeRobot loads a "
                f"dataset when the latent cache is on (latent_cache={c.latent_cache!r}), but {why}, so there is no "
                "cache to take the k future frames from: build the policy with dataset_meta (LeRobot's make_policy "
                "does), or train with --policy.latent_cache=off so that LeRobot loads the k+1 frames."
            )
        cached = self._latent_cache.sample(batch)
        states = None if cached.future_states is None else self.normalize_state(cached.future_states)
        actions = None if cached.actions is None else self.normalize_action(cached.actions)
        return replace(cached, future_states=states, actions=actions)

    def _conditioning(
        self, batch: dict[str, Tensor], sample: SampleLatents | None = None
    ) -> tuple[dict[str, Tensor], dict[str, Tensor], Tensor]:
        """(current, present, text): the clean current value and the presence (B,) of each modality,
        and the instruction embedding (B, text_dim). sample: the batch's latents when the caller has them
        (training), else the current frames are encoded."""
        c = self.config
        if c.camera_key not in batch:
            raise KeyError(f"PAD needs {c.camera_key!r} in the batch; got keys {sorted(batch)}.")
        image = batch[c.camera_key]
        image = image[:, 0] if image.ndim == 5 else image  # (B, 3, H, W)
        if image.shape[1] != 3:
            raise ValueError(f"{c.camera_key} has {image.shape[1]} channels; PAD expects RGB (B, 3, H, W).")
        b, device, dtype = image.shape[0], image.device, image.dtype
        pose_present = _presence(batch.get(POSE_IS_PAD), b, device)
        current = {
            IMAGE: _encode(self.encoders.image, image[:, None])[:, 0] if sample is None else sample.image[:, 0],
            POSE: self._current_pose(batch).to(dtype) * pose_present[:, None],  # (B, S); video-only: zeros
        }
        present = {IMAGE: torch.ones(b, device=device), POSE: pose_present}
        if c.extra_feature:
            # A batch without the key (e.g. LeRobot's Meta-World env gives no depth) has no extra modality.
            if sample is not None:
                extra_now = None if sample.extra is None else sample.extra[:, 0]
            else:
                extra = self._extra_frames(batch)
                extra = None if extra is None else extra[:, :1] if extra.ndim == 5 else extra[:, None]
                extra_now = None if extra is None else _encode(self.encoders.extra, extra)[:, 0]
            if extra_now is None:
                present[EXTRA] = torch.zeros(b, device=device)
                current[EXTRA] = torch.zeros(b, *self._extra_latent_shape(1)[1:], device=device, dtype=dtype)
            else:
                present[EXTRA] = _presence(batch.get(EXTRA_IS_PAD), b, device)
                current[EXTRA] = extra_now.to(dtype) * present[EXTRA][:, None, None, None]
        tasks = batch.get("task")
        tasks = [""] * b if tasks is None else [tasks] * b if isinstance(tasks, str) else list(tasks)
        text = self.encoders.text(tasks).to(device=device, dtype=dtype)  # (B, text_dim)
        return current, present, text

    def _targets(
        self,
        batch: dict[str, Tensor],
        present: dict[str, Tensor],
        only: tuple[str, ...] = (IMAGE, POSE, EXTRA),
        sample: SampleLatents | None = None,
    ) -> dict[str, Tensor]:
        """The clean future values the denoiser learns, of the modalities in `only`: image (B, k*C, h, w)
        from the k future frames, pose (B, n*d) from the action chunk or the future states, extra
        (B, k*Ce, he, we). sample: the batch's latents when the caller has them (else made here if needed)."""
        c = self.config
        out = {}
        dtype = batch[c.camera_key].dtype
        # Pose targets a batch holds itself (the action chunk, or the k+1 delta states) need no latents:
        # forward dynamics asks for the poses only, and should not encode the k+1 frames to get them.
        key, in_batch = (ACTION if c.pose_target == "action" else OBS_STATE), None
        if POSE in only:
            if key not in batch:
                raise KeyError(f"PAD needs {key!r} in the batch for its pose targets; got keys {sorted(batch)}.")
            in_batch = batch[key] if batch[key].ndim == 3 else None  # (B, horizon, A) or (B, k+1, S)
            if in_batch is not None and c.pose_target == "state":
                in_batch = in_batch[:, 1:]  # (B, k, S)
        needs_sample = IMAGE in only or (EXTRA in only and c.extra_feature) or (POSE in only and in_batch is None)
        if sample is None and needs_sample:
            sample = self._sample_latents(batch)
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
                out[EXTRA] = torch.zeros(b, *self._extra_latent_shape(c.n_future_frames), dtype=dtype,
                                         device=device).flatten(1, 2)
            else:
                out[EXTRA] = sample.extra[:, 1:].flatten(1, 2).to(dtype)  # (B, k*Ce, he, we)
        return out

    def _extra_frames(self, batch: dict[str, Tensor]) -> Tensor | None:
        """The extra modality's frames, (B, [T,] Ce, H, W), its first `extra_channels` channels; None when
        the batch lacks the key."""
        extra = batch.get(self.config.extra_feature)
        return None if extra is None else extra[..., : self.config.extra_channels, :, :]

    def _extra_latent_shape(self, frames: int) -> tuple[int, int, int, int]:
        s = self.spec
        return (frames, s.extra_channels, s.extra_size, s.extra_size)

    # --- checkpoints ---------------------------------------------------------------------------------
    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        keep_legacy_position_layout(model, model_file)
        if not model._adapting:  # evaluation: the checkpoint must fit as it is
            check_checkpoint_shapes(model, model_file, feature_shapes(model.config))
            model = super()._load_as_safetensor(model, model_file, map_location, strict)
        else:  # fine-tuning on a dataset: what fits is loaded, the rest keeps its fresh initialisation
            loaded, initialised = load_matching_tensors(model, model_file, map_location)
            logging.info(
                "PAD fine-tuning from %s: %d tensors loaded, %d initialised: %s",
                model_file, len(loaded), len(initialised), summarize(initialised),
            )
            model._adapt_to_dataset()
        return model

    def _adapt_to_dataset(self) -> None:
        """After a checkpoint is loaded for fine-tuning: the dataset's statistics replace the checkpoint's,
        and the loss ramp restarts when the dataset is another one (config.restart_loss_ramp_on_new_dataset)."""
        self.state_stats.set((self._given_stats or {}).get(OBS_STATE))
        self.action_stats.set((self._given_stats or {}).get(ACTION))
        new_dataset = self._checkpoint_dataset != self.config.trained_on
        if new_dataset and self.config.restart_loss_ramp_on_new_dataset:
            logging.info(
                "PAD: another dataset than the checkpoint's: the loss-weight ramp restarts at step 0 (was %d).",
                int(self.optimizer_steps),
            )
            self.optimizer_steps.zero_()
        if new_dataset and self.ema is not None:
            self.ema.restart()  # the average starts again from the weights fine-tuning starts from

    def generate_model_card(self, dataset_repo_id, model_type, license, tags) -> ModelCard:  # noqa: A002
        """LeRobot's card (0.4.4 asks the policy for it; 0.5+ renders it from the config and its tags)
        after a PAD section naming the paper and the model."""
        card = super().generate_model_card(dataset_repo_id, model_type, license, tags)
        card.text = model_card_text(self.config) + card.text
        return card


def _encode(encoder: PixelEncoder | VaeEncoder, frames: Tensor) -> Tensor:
    """(B, T, C, H, W) in [0, 1] -> (B, T, Cl, h, w) latents."""
    latents = encoder.encode(frames.flatten(0, 1))
    return latents.view(*frames.shape[:2], *latents.shape[1:])


def _presence(is_pad: Tensor | None, batch_size: int, device: torch.device) -> Tensor:
    """(B,) float, 1 = present, from a dataset's `<modality>_is_pad` flags (absent: all present)."""
    if is_pad is None:
        return torch.ones(batch_size, device=device)
    return (~is_pad.to(device).bool().reshape(batch_size, -1)[:, 0]).float()


def _check_patch_size(config: PadConfig, image: PixelEncoder | VaeEncoder) -> None:
    if image.latent_size % config.patch_size:
        raise ValueError(f"The image latent ({image.latent_size}) is not a multiple of patch_size {config.patch_size}.")
    patch_numbers = (config.n_future_frames + 1) * image.latent_channels * config.patch_size**2
    if patch_numbers > config.hidden_size:
        logging.warning(
            "PAD: an image token carries %d numbers (k+1=%d latents x %d channels x patch %d^2) but "
            "hidden_size is %d: the denoiser cannot pass the noise through at high noise levels and its "
            "imagined frames stay noisy. Use a smaller patch_size or a larger hidden_size.",
            patch_numbers, config.n_future_frames + 1, image.latent_channels, config.patch_size,
            config.hidden_size,
        )
