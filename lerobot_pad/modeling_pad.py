"""PAD policy: LeRobot's policy API around PAD's joint diffusion over images and poses.

    training  : LeRobot batch -> PadInputs.training (the door, lerobot_pad.inputs: frozen encoders, latent
                cache) -> PadDiffusion.compute_loss -> weighted by the lambda ramp -> (loss, logged losses)
    execution : observation -> PadInputs.observation -> PadDiffusion.sample -> PadPrediction -> executor
                -> (B, action_dim)

Normalisation is LeRobot's: its processors normalise the batches, and the pose controller's maps to robot
units are LeRobot's normaliser steps with the statistics kept in the checkpoint.
"""

from __future__ import annotations

import logging
import os

import torch
from huggingface_hub import ModelCard
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import NormalizerProcessorStep, TransitionKey, UnnormalizerProcessorStep
from lerobot.processor.converters import create_transition
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_pad.checkpoints import (
    check_checkpoint_shapes,
    dataset_fingerprint,
    feature_shapes,
    keep_legacy_settings,
    load_matching_tensors,
    model_card_text,
    summarize,
    take_dataset_features,
)
from lerobot_pad.configuration_pad import PadConfig
from lerobot_pad.control.executors import RobotUnits, make_executor
from lerobot_pad.diffusion import Inpainting, NoiseSchedule, PadDiffusion, PadPrediction
from lerobot_pad.feature_stats import FeatureStats, normalizer_step
from lerobot_pad.inputs import FrozenEncoders, PadInputs
from lerobot_pad.latents.training import TrainingLatents
from lerobot_pad.model.dit import EXTRA, IMAGE, POSE, JointDiT, JointDiTSpec
from lerobot_pad.model.ema import DenoiserEma
from lerobot_pad.model.image_encoders import PixelEncoder, VaeEncoder, load_image_encoder
from lerobot_pad.model.text_encoders import load_text_encoder


class PadPolicy(PreTrainedPolicy):
    """PAD: one DiT denoising future image latents and future poses jointly (Guo et al., 2024)."""

    config_class = PadConfig
    name = "pad"

    def __init__(self, config: PadConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        if dataset_meta is not None:
            take_dataset_features(config, dataset_meta)
            config.use_fps(dataset_meta.fps)
            config.check_episode_lengths(_episode_lengths(dataset_meta))
        config.require_frames()
        config.validate_features()
        self.config = config
        image = load_image_encoder(config.image_encoder, config.vae, config.image_size)
        extra = PixelEncoder(config.extra_channels, config.extra_size) if config.extra_feature else None
        self.encoders = FrozenEncoders(image, load_text_encoder(config.text_encoder, config.text_max_length), extra)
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
            timestep_conditioning=config.timestep_conditioning,
            pose_embedding=config.pose_embedding,
            position_layout=config.position_layout,
            pose_keypoints=config.pose_keypoints,
            cameras=len(config.camera_keys),
            predicted_cameras=None if config.predicted_cameras is None else config.predicted_camera_indices,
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
                num_train_timesteps=config.num_train_timesteps,
                beta_schedule=config.beta_schedule,
                beta_start=config.beta_start,
                beta_end=config.beta_end,
                prediction_type=config.prediction_type,
                noise_levels=config.noise_levels,
                noise_mix=dict(config.noise_level_mix),
                snr_gamma=config.snr_gamma,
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
        # The batch -> bundle door; with the dataset's encoded frames when training on one (config.latent_cache).
        self.inputs = PadInputs(config, self.spec, self.encoders,
                                TrainingLatents.for_policy(config, dataset_meta, image, extra),
                                self.normalize_state, self.normalize_action)
        self._normalizers: dict[tuple, object] = {}  # LeRobot steps over the kept statistics, built once
        self.executor = make_executor(config, RobotUnits(self.unnormalize_state, self.normalize_action))
        self.last_prediction: PadPrediction | None = None
        self._rtc_processor = None  # LeRobot's RTC helper, built on the first RTC plan (init_rtc_processor)
        self._rtc_logged = False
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

    def _normalizer(self, step_class, key: str, stats: FeatureStats):
        """LeRobot's (un)normaliser step for `key`, rebuilt only when the statistics changed (set, loaded or
        moved): the pose controller converts units at every env step."""
        version = (step_class, key, *((t.data_ptr(), t._version) for t in stats.buffers()))
        if version not in self._normalizers:
            self._normalizers = {k: v for k, v in self._normalizers.items() if k[:2] != (step_class, key)}
            self._normalizers[version] = normalizer_step(step_class, self.config, key, stats)
        return self._normalizers[version]

    def unnormalize_state(self, state: Tensor) -> Tensor:
        """observation.state (or predicted future states) from the policy's space to robot units."""
        step = self._normalizer(UnnormalizerProcessorStep, OBS_STATE, self.state_stats)
        return step(create_transition(observation={OBS_STATE: state}))[TransitionKey.OBSERVATION][OBS_STATE]

    def normalize_state(self, state: Tensor) -> Tensor:
        """observation.state in robot units to the policy's space, as LeRobot's preprocessor does."""
        step = self._normalizer(NormalizerProcessorStep, OBS_STATE, self.state_stats)
        return step(create_transition(observation={OBS_STATE: state}))[TransitionKey.OBSERVATION][OBS_STATE]

    def normalize_action(self, action: Tensor) -> Tensor:
        """An action in robot units to the policy's space (the postprocessor undoes it)."""
        step = self._normalizer(NormalizerProcessorStep, ACTION, self.action_stats)
        return step(create_transition(action=action))[TransitionKey.ACTION]

    # --- LeRobot API ---------------------------------------------------------------------------------
    def get_optim_params(self) -> dict:
        return self.diffusion.parameters()

    def reset(self) -> None:
        self.executor.reset()

    def count_queued_actions(self) -> int:
        """Actions planned and not yet executed (LeRobot 0.5+'s robot rollout times a plan when it is 0)."""
        queued = getattr(self.executor, "queued", None)
        return 0 if queued is None else int(queued())

    def drop_queued_actions(self) -> None:
        """Forgets the plan being executed, so that the next select_action plans anew (LeRobot 0.5+'s robot
        rollout calls it when the instruction changes)."""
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
        current, present, text, clean = self.inputs.training(batch, shift=self.training)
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
        self, batch: dict[str, Tensor], num_inference_steps: int | None = None, mode: str = "policy",
        inpaint: dict[str, Inpainting] | None = None,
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
        inpaint: values held fixed in the denoised modalities (`PadDiffusion.sample`), e.g. the pose targets'
        committed actions of Real-Time Chunking (`predict_action_chunk`).
        """
        c, s = self.config, self.spec
        if mode == "policy":
            current, present, text = self.inputs.observation(batch)
            given = {}
        else:
            current, present, text, given = self.inputs.analysis(batch, mode)
        shapes = {
            IMAGE: (s.n_future * s.latent_channels, s.latent_size, s.cameras * s.latent_size),
            POSE: (s.pose_target_dim,),
        }
        if c.extra_feature:
            shapes[EXTRA] = (s.n_future * s.extra_channels, s.extra_size, s.extra_size)
        given = {n: v for n, v in given.items() if n in shapes}
        steps = num_inference_steps or c.num_inference_steps
        b, n = text.shape[0], c.plan_samples if mode == "policy" else 1
        if n > 1:  # n draws per observation in one batch: (B*n, ...), each observation's n in a row
            current = {k: v.repeat_interleave(n, 0) for k, v in current.items()}
            present = {k: v.repeat_interleave(n, 0) for k, v in present.items()}
            text = text.repeat_interleave(n, 0)
            inpaint = {k: Inpainting(v.value.repeat_interleave(n, 0), v.weight) for k, v in (inpaint or {}).items()}
        x = self.diffusion.sample(shapes, current, present, text, steps, mode=mode, given=given, model=self.acting_model,
                                  inpaint=inpaint)
        if n > 1:  # the poses' mean over the n draws; the first draw's frames
            x = {k: v.view(b, n, *v.shape[1:]).mean(1) if k == POSE else v.view(b, n, *v.shape[1:])[:, 0]
                 for k, v in x.items()}
        h = s.latent_size  # the predicted cameras' latents, side by side
        image = torch.cat([x[IMAGE][..., i * h : (i + 1) * h] for i in s.predicted], dim=-1)
        return PadPrediction(
            poses=x[POSE].view(b, *self.pose_shape),
            image_latents=image.view(b, s.n_future, s.latent_channels, h, len(s.predicted) * h),
            extra_latents=x[EXTRA].view(b, s.n_future, s.extra_channels, s.extra_size, s.extra_size)
            if c.extra_feature
            else None,
        )

    @torch.no_grad()
    def decode_frames(self, prediction: PadPrediction) -> Tensor:
        """Predicted future frames as images in [0, 1]: (B, k, 3, S, P*S), the P predicted cameras
        (`config.predicted_cameras`) side by side, each decoded on its own."""
        latents = prediction.image_latents  # (B, k, C, h, P*h)
        per_camera = latents.split(self.spec.latent_size, dim=-1)
        frames = [self.encoders.image.decode(part.flatten(0, 1)) for part in per_camera]
        frames = torch.cat(frames, dim=-1)
        return frames.view(*latents.shape[:2], *frames.shape[1:])

    @torch.no_grad()
    def predict_action_chunk(
        self,
        batch: dict[str, Tensor],
        num_inference_steps: int | None = None,
        *,
        inference_delay: int = 0,
        prev_chunk_left_over: Tensor | None = None,
        **kwargs,
    ) -> Tensor:
        """(B, chunk_size, action_dim) normalised actions (pose_target="action"): one plan.

        Real-Time Chunking (LeRobot 0.7's `lerobot-rollout --inference.type=rtc`): `prev_chunk_left_over`
        ((T, action_dim) or (B, T, action_dim), normalised) are the previous plan's actions not yet executed
        when this one started, `inference_delay` how many of them the robot executes while it is denoised.
        They are inpainted into the pose token at every denoising step (`PadDiffusion.sample`'s `inpaint`),
        weighted by LeRobot's RTC prefix weights (`RTCProcessor.get_prefix_weights` of the rollout's
        `rtc_config`: 1 for the first `inference_delay` actions, which come back exactly as given, then
        falling to 0 at `execution_horizon`), so the new plan continues the committed actions; the rest of
        the chunk and the imagined frames are denoised conditioned on them. docs/own_robot.md, "Deploy",
        argues this choice against LeRobot's guidance for flow policies.
        """
        if self.config.pose_target != "action":
            raise NotImplementedError(
                "With pose_target='state' PAD predicts future poses, not actions: use select_action, whose "
                "executor turns them into actions, or predict() for the raw poses."
            )
        if _is_compiling():
            _say_compiling()
        inpaint = None
        if prev_chunk_left_over is not None and prev_chunk_left_over.numel():
            inpaint = {POSE: self.committed_actions(prev_chunk_left_over, inference_delay, len(batch[OBS_STATE]))}
        self.last_prediction = self.predict(batch, num_inference_steps, inpaint=inpaint)
        return self.last_prediction.poses

    # --- Real-Time Chunking (LeRobot 0.7's lerobot-rollout --inference.type=rtc) --------------------------
    def supports_rtc(self) -> bool:
        """PAD continues the committed actions of the previous plan (`predict_action_chunk`) when it plans
        actions (pose_target="action")."""
        return self.config.pose_target == "action"

    def init_rtc_processor(self) -> None:
        """LeRobot's RTC helper for the rollout's `config.rtc_config` (lerobot-rollout sets it, then calls
        this); PAD uses its prefix weights."""
        from lerobot.policies.rtc.configuration_rtc import RTCConfig
        from lerobot.policies.rtc.modeling_rtc import RTCProcessor

        rtc_config = getattr(self.config, "rtc_config", None) or RTCConfig()
        if getattr(rtc_config, "mode", "guided") != "guided":  # LeRobot 0.4.4 has the guided mode only
            raise ValueError(
                f"PAD runs RTC by inpainting at inference time, LeRobot's 'guided' mode; --inference.rtc.mode="
                f"{rtc_config.mode} needs a checkpoint trained for it: drop the flag (the default is guided)."
            )
        self._rtc_processor = RTCProcessor(rtc_config)

    def committed_actions(self, left_over: Tensor, inference_delay: int, batch_size: int) -> Inpainting:
        """The previous plan's left-over actions as the pose token's inpainting: values (B, horizon *
        action_dim), the left-over padded with zeros to the chunk, and their RTC prefix weights."""
        horizon, dim = self.pose_shape
        given = tuple(left_over.shape)
        left_over = left_over if left_over.ndim == 3 else left_over.unsqueeze(0)
        if left_over.ndim != 3 or left_over.shape[-1] != dim or left_over.shape[0] not in (1, batch_size):
            raise ValueError(f"prev_chunk_left_over {given} must be (T, {dim}) or ({batch_size}, T, {dim}): the "
                             "previous plan's actions not yet executed, normalised.")
        if inference_delay < 0:
            raise ValueError(f"inference_delay must be >= 0, got {inference_delay}.")
        if self._rtc_processor is None:
            self.init_rtc_processor()
        left_over = left_over[:, :horizon].to(self.optimizer_steps.device, torch.float32)
        known = left_over.shape[1]
        rtc = self._rtc_processor.rtc_config
        weights = self._rtc_processor.get_prefix_weights(inference_delay, min(rtc.execution_horizon, known), horizon)
        if not self._rtc_logged:
            logging.info("PAD RTC: a plan of %d actions continues %d left-over ones, %d of them held (inference delay), "
                         "the rest weighted %s up to execution_horizon %d.", horizon, known, min(inference_delay, known),
                         rtc.prefix_attention_schedule, rtc.execution_horizon)
            self._rtc_logged = True
        value = torch.zeros(batch_size, horizon, dim, device=left_over.device)
        value[:, :known] = left_over
        weight = weights.to(left_over.device).view(1, horizon, 1).expand(1, horizon, dim)
        return Inpainting(value.flatten(1), weight.flatten(1))

    def validate_chunk_input_features(self, features) -> None:
        """LeRobot 0.7's serving contract (lerobot-policy-server's `--features`): exactly the inputs PAD reads
        (`config.input_features`); a camera as HWC uint8 RGB of any size, since PAD resizes every camera to
        `image_size`; the state and other tensors of the checkpoint's shape."""
        expected = self.config.input_features or {}
        supplied = {feature.name: feature for feature in features}
        if supplied.keys() != expected.keys():
            raise ValueError(
                f"The served features {sorted(supplied)} must be the inputs this PAD checkpoint reads, {sorted(expected)} "
                "(its config.json input_features; rename the robot's cameras to them on the rollout's side)."
            )
        for name, feature in expected.items():
            given = supplied[name]
            if feature.type is FeatureType.VISUAL:
                if given.kind != "rgb" or len(given.shape) != 3 or given.shape[-1] != feature.shape[0]:
                    raise ValueError(f"{name} must be served as an RGB image (H, W, {feature.shape[0]}) uint8 (any size: "
                                     f"PAD resizes it to {self.config.image_size}), got {given.kind} {given.shape}.")
            elif given.kind != "tensor" or tuple(given.shape) != tuple(feature.shape):
                raise ValueError(f"{name} must be served as a tensor of shape {tuple(feature.shape)}, got "
                                 f"{given.kind} {given.shape}.")

    def chunk_inference_spec(self):
        """What LeRobot 0.7's chunk runners (rtc, remote) may ask of PAD: plans of `chunk_size` actions from
        the current observation alone (the k+1 frames of `observation_delta_indices` are training's),
        `n_action_steps` of them executed per plan, plain or with guided RTC."""
        from lerobot.policies.chunk import ChunkPolicySpec, ExecutionMode

        c = self.config
        if c.pose_target != "action":
            raise ValueError(
                "with pose_target='state' PAD plans future poses that its pose controller follows one env step at "
                "a time (select_action), so it has no action chunk to run asynchronously."
            )
        return ChunkPolicySpec(prediction_steps=c.chunk_size, execution_steps=c.n_action_steps,
                               modes=(ExecutionMode.CHUNK, ExecutionMode.RTC_GUIDED))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, action_dim) normalised; replans when the executor has run out of plan."""
        self.eval()
        pose = self.inputs.current_pose(batch)
        if self.executor.needs_plan(pose):
            self.last_prediction = self.predict(batch)
            self.executor.set_plan(self.last_prediction, pose)
        return self.executor.next_action(pose)

    # --- checkpoints ---------------------------------------------------------------------------------
    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        keep_legacy_settings(model, model_file)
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


def _episode_lengths(dataset_meta) -> list[int]:
    """The frame count of each episode of a LeRobotDatasetMetadata (none for a stand-in without episodes)."""
    episodes = getattr(dataset_meta, "episodes", None)
    try:
        return [int(length) for length in episodes["length"]] if episodes is not None else []
    except (KeyError, TypeError, IndexError):
        return []


def _is_compiling() -> bool:
    is_compiling = getattr(getattr(torch, "compiler", None), "is_compiling", None)
    return bool(is_compiling and is_compiling())


_COMPILE_NOTE = (
    "PAD: torch.compile (--use_torch_compile=true) traces the whole plan, the text encoder and every solver step: "
    "the first plans (with and without RTC's left-over) compile for one to three minutes on a CPU (the tiny "
    "preset here: 52-187 s, then 10 ms a plan instead of 19-27 ms); give lerobot-rollout --inference.startup_timeout_s=600 and a "
    "--duration past the compilation, or drop the flag."
)


@torch.compiler.disable
def _say_compiling() -> None:
    """One log line when torch.compile starts tracing PAD's plan (once per process)."""
    global _COMPILE_NOTE
    if _COMPILE_NOTE:
        logging.warning(_COMPILE_NOTE)
        _COMPILE_NOTE = ""


def _check_patch_size(config: PadConfig, image: PixelEncoder | VaeEncoder) -> None:
    if image.latent_size % config.patch_size:
        raise ValueError(f"The image latent ({image.latent_size}) is not a multiple of patch_size {config.patch_size}.")
    patch_numbers = (config.n_future_frames + 1) * image.latent_channels * config.patch_size**2
    if patch_numbers > config.hidden_size and config.n_future_frames > 0:  # frames to imagine
        logging.warning(
            "PAD: an image token carries %d numbers (k+1=%d latents x %d channels x patch %d^2) but "
            "hidden_size is %d: the denoiser cannot pass the noise through at high noise levels and its "
            "imagined frames stay noisy. Use a smaller patch_size or a larger hidden_size.",
            patch_numbers, config.n_future_frames + 1, image.latent_channels, config.patch_size,
            config.hidden_size,
        )
