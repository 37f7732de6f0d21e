"""PAD policy: LeRobot glue around the joint image-pose Diffusion Transformer.

Training (`forward`):
    LeRobot batch (frames now, t+i, ..., t+k*i)
      -> frozen image encoder -> current latent + k future latents
      -> frozen text encoder (cached) -> instruction embedding
      -> pose targets: action chunk | future observation.state
      -> DDPM add_noise (one timestep per sample, shared by all modalities)
      -> JointDiT -> per-modality noise (or clean-sample) estimate -> masked, weighted MSE (lambda ramp)
Execution (`select_action`): DDIM over the JointDiT -> predicted poses (+ latents) -> executor.

PadPolicy is the only place that knows LeRobot's batch keys.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from huggingface_hub import ModelCard
from torch import Tensor, nn

from lerobot.configs.types import NormalizationMode
from lerobot.datasets.utils import dataset_to_policy_features
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_pad.configuration_pad import PadConfig
from lerobot_pad.control.executors import PadPrediction, make_executor
from lerobot_pad.model.dit import JointDiT, JointDiTSpec
from lerobot_pad.model.image_encoders import PixelEncoder, VaeEncoder, load_image_encoder
from lerobot_pad.model.text_encoders import TextEncoder, load_text_encoder

# Per-sample modality flags a dataset may add to its batches, (B,) bool, True = present. Absent flags
# mean "present" (an extra modality: present iff its key is in the batch). A video-only sample sets
# POSE_PRESENT False: its pose token is padded, masked out of attention and out of the loss.
POSE_PRESENT = "pad.pose_present"
EXTRA_PRESENT = "pad.extra_present"

PAPER = "Prediction with Action: Visual Policy Learning via Joint Denoising Process (Guo et al., NeurIPS 2024)"
PAPER_URL = "https://arxiv.org/abs/2411.18179"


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
        config.validate_features()
        if dataset_meta is not None:
            _check_dataset_matches(config, dataset_meta)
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
        )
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
        self.model = JointDiT(self.spec)
        # Optimiser steps taken: drives the loss-weight ramp; saved in model.safetensors so it survives
        # save / load and --resume=true.
        self.register_buffer("optimizer_steps", torch.zeros((), dtype=torch.long))
        schedule = dict(
            num_train_timesteps=config.num_train_timesteps,
            beta_schedule=config.beta_schedule,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            prediction_type=config.prediction_type,
            clip_sample=False,
        )
        self.noise_scheduler = DDPMScheduler(**schedule)
        # One DDIM sampler per modality (all stateless, stepped with the same timesteps): they differ only
        # in whether the clean-sample estimate is clipped, which needs a modality bounded to [-1, 1].
        bounded = {
            "images": config.image_encoder == "pixels",
            "poses": config.normalization_mapping["ACTION" if config.pose_target == "action" else "STATE"]
            == NormalizationMode.MIN_MAX,
            "extra": True,
        }
        self.samplers = {
            name: DDIMScheduler(
                **schedule | {"clip_sample": config.clip_sample and is_bounded},
                clip_sample_range=config.clip_sample_range,
                set_alpha_to_one=False,
            )
            for name, is_bounded in bounded.items()
        }
        # Normalisation statistics of the state and action, kept so that executors (the pose-target
        # controller) can work in the robot's units; the processors normalise the batches themselves.
        self.state_stats = FeatureStats(config.state_dim, (dataset_stats or {}).get(OBS_STATE))
        self.action_stats = FeatureStats(config.action_dim, (dataset_stats or {}).get(ACTION))
        self.executor = make_executor(config, policy=self)
        self.last_prediction: PadPrediction | None = None
        self._loss_sums: dict[str, float] = {}  # per-modality losses since the last log
        self._loss_count = 0
        self.reset()

    # --- shapes --------------------------------------------------------------------------------------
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
        return self.state_stats.unnormalize(state, self.config.normalization_mapping["STATE"])

    def normalize_action(self, action: Tensor) -> Tensor:
        """An action in robot units to the policy's space (the postprocessor undoes it)."""
        return self.action_stats.normalize(action, self.config.normalization_mapping["ACTION"])

    # --- LeRobot API ---------------------------------------------------------------------------------
    def get_optim_params(self) -> dict:
        return self.model.parameters()

    def reset(self) -> None:
        self.executor.reset()

    def update(self) -> None:
        """Called by LeRobot's train loop after every optimiser step."""
        self.optimizer_steps += 1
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
        inputs = self._conditioning(batch)
        b = inputs["current_image"].shape[0]
        frames = batch[c.camera_key]  # (B, k+1, 3, H, W)
        if frames.ndim != 5 or frames.shape[1] != c.n_future_frames + 1:
            raise ValueError(
                f"{c.camera_key} should hold k+1={c.n_future_frames + 1} frames per sample, got {tuple(frames.shape)}: "
                "load the dataset with the policy's delta_timestamps (LeRobot's make_dataset does)."
            )
        future_images = self._encode(self.encoders.image, frames[:, 1:]).flatten(1, 2)  # (B, k*C, h, w)
        state = batch[OBS_STATE]  # (B, k+1, S)
        targets = batch[ACTION] if c.pose_target == "action" else state[:, 1:]
        targets = targets.flatten(1).to(future_images.dtype)  # (B, n*d)
        pose_present = inputs["pose_present"]
        targets = targets * pose_present[:, None]  # video-only samples: zero poses (masked anyway)

        t = torch.randint(0, c.num_train_timesteps, (b,), device=future_images.device)
        clean = {"images": future_images, "poses": targets}
        if c.extra_feature:
            clean["extra"] = self._encode(self.encoders.extra, batch[c.extra_feature][:, 1:]).flatten(1, 2)
        noise = {k: torch.randn_like(v) for k, v in clean.items()}
        noisy = {k: self.noise_scheduler.add_noise(v, noise[k], t) for k, v in clean.items()}
        out_images, out_poses, out_extra = self.model(
            noisy["images"],
            inputs["current_image"],
            noisy["poses"],
            inputs["current_pose"],
            t,
            inputs["text"],
            pose_present,
            noisy.get("extra"),
            inputs.get("current_extra"),
            inputs.get("extra_present"),
        )

        target = noise if c.prediction_type == "epsilon" else clean
        w_image, w_pose, w_extra = self.loss_weights()
        per_sample = {
            "image": _mse(out_images, target["images"]),
            "pose": _mse(out_poses, target["poses"]) * pose_present,
        }
        present = {"image": torch.ones_like(pose_present), "pose": pose_present}
        if c.extra_feature:
            per_sample["extra"] = _mse(out_extra, target["extra"]) * inputs["extra_present"]
            present["extra"] = inputs["extra_present"]
        weights = {"image": w_image, "pose": w_pose, "extra": w_extra}
        info = {"pose_loss_weight": w_pose}
        if c.extra_feature:
            info["extra_loss_weight"] = w_extra
        loss_per_sample = torch.zeros_like(per_sample["image"])
        for name, values in per_sample.items():
            loss_per_sample = loss_per_sample + weights[name] * values
            # Mean over the samples that have the modality: a half video-only batch still weighs its
            # pose loss like a full robot batch.
            info[f"{name}_loss"] = (values.sum() / present[name].sum().clamp(min=1)).item()
        if self.training:
            for k, v in info.items():
                self._loss_sums[k] = self._loss_sums.get(k, 0.0) + v
            self._loss_count += 1
        if reduction == "none":
            return loss_per_sample, info
        loss = sum(
            weights[n] * per_sample[n].sum() / present[n].sum().clamp(min=1) for n in per_sample
        )
        return loss, info

    @torch.no_grad()
    def predict(self, batch: dict[str, Tensor], num_inference_steps: int | None = None) -> PadPrediction:
        """One joint DDIM denoising from the current observation: future poses and image latents."""
        c = self.config
        inputs = self._conditioning(batch)
        current = inputs["current_image"]
        b, device, dtype = current.shape[0], current.device, current.dtype
        s = self.spec
        x = {
            "images": torch.randn(b, s.n_future * s.latent_channels, s.latent_size, s.latent_size, device=device, dtype=dtype),
            "poses": torch.randn(b, s.pose_target_dim, device=device, dtype=dtype),
        }
        if c.extra_feature:
            x["extra"] = torch.randn(b, s.n_future * s.extra_channels, s.extra_size, s.extra_size, device=device, dtype=dtype)
        for sampler in self.samplers.values():
            sampler.set_timesteps(num_inference_steps or c.num_inference_steps, device=device)
        for t in self.samplers["images"].timesteps:
            out = self.model(  # noise or clean-sample estimates, as config.prediction_type says
                x["images"],
                current,
                x["poses"],
                inputs["current_pose"],
                t.expand(b),
                inputs["text"],
                inputs["pose_present"],
                x.get("extra"),
                inputs.get("current_extra"),
                inputs.get("extra_present"),
            )
            for (name, value), o in zip(list(x.items()), out, strict=False):
                x[name] = self.samplers[name].step(o, t, value).prev_sample
        latent = (s.latent_channels, s.latent_size, s.latent_size)
        extra = None
        if c.extra_feature:
            extra = x["extra"].view(b, s.n_future, s.extra_channels, s.extra_size, s.extra_size)
        return PadPrediction(
            poses=x["poses"].view(b, *self.pose_shape),
            image_latents=x["images"].view(b, s.n_future, *latent),
            extra_latents=extra,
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
        if self.executor.needs_plan(batch):
            self.last_prediction = self.predict(batch)
            self.executor.set_plan(self.last_prediction, batch)
        return self.executor.next_action(batch)

    # --- inputs --------------------------------------------------------------------------------------
    def _conditioning(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Current image latent, current pose, text embedding and modality flags of a batch."""
        c = self.config
        for key in (c.camera_key, OBS_STATE):
            if key not in batch:
                raise KeyError(f"PAD needs {key!r} in the batch; got keys {sorted(batch)}.")
        image = batch[c.camera_key]
        image = image[:, 0] if image.ndim == 5 else image  # (B, 3, H, W)
        if image.shape[1] != 3:
            raise ValueError(f"{c.camera_key} has {image.shape[1]} channels; PAD expects RGB (B, 3, H, W).")
        state = batch[OBS_STATE]
        state = state[:, 0] if state.ndim == 3 else state  # (B, S)
        if state.shape[-1] != c.state_dim:
            raise ValueError(
                f"observation.state has size {state.shape[-1]} but this policy was built for {c.state_dim}: "
                "use a checkpoint trained on the same robot, or train a new policy for this one."
            )
        b, device = image.shape[0], image.device
        pose_present = batch.get(POSE_PRESENT)
        pose_present = torch.ones(b, device=device) if pose_present is None else pose_present.to(device).float()
        tasks = batch.get("task")
        if tasks is None:
            tasks = [""] * b
        elif isinstance(tasks, str):
            tasks = [tasks] * b
        out = {
            "current_image": self._encode(self.encoders.image, image[:, None])[:, 0],  # (B, C, h, w)
            "current_pose": state.to(image.dtype) * pose_present[:, None],  # (B, S)
            "text": self.encoders.text(list(tasks)).to(device=device, dtype=image.dtype),  # (B, text_dim)
            "pose_present": pose_present,
        }
        if c.extra_feature:
            present = batch.get(EXTRA_PRESENT)
            if c.extra_feature in batch:
                extra = batch[c.extra_feature]
                extra = extra[:, :1] if extra.ndim == 5 else extra[:, None]
                out["current_extra"] = self._encode(self.encoders.extra, extra)[:, 0]
                present = torch.ones(b, device=device) if present is None else present.to(device).float()
            else:
                out["current_extra"] = torch.zeros(
                    b, self.spec.extra_channels, c.extra_size, c.extra_size, device=device, dtype=image.dtype
                )
                present = torch.zeros(b, device=device)
            out["extra_present"] = present
        return out

    @staticmethod
    def _encode(encoder: PixelEncoder | VaeEncoder, frames: Tensor) -> Tensor:
        """(B, T, C, H, W) in [0, 1] -> (B, T, Cl, h, w) latents."""
        latents = encoder.encode(frames.flatten(0, 1))
        return latents.view(*frames.shape[:2], *latents.shape[1:])

    # --- checkpoints ---------------------------------------------------------------------------------
    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        _check_checkpoint_shapes(model, model_file)
        return super()._load_as_safetensor(model, model_file, map_location, strict)

    def generate_model_card(self, dataset_repo_id, model_type, license, tags) -> ModelCard:  # noqa: A002
        card = super().generate_model_card(dataset_repo_id, model_type, license, list(tags or []) + ["pad", "diffusion-transformer"])
        c = self.config
        card.text = (
            f"\n# PAD policy ({c.model_size})\n\n"
            f"This is a **PAD** policy: {PAPER}, {PAPER_URL}. One Diffusion Transformer denoises "
            f"{c.n_future_frames} future image latents (every {c.frame_interval} frames) and the future "
            f"{'actions' if c.pose_target == 'action' else 'robot poses'} jointly, conditioned on the current "
            "image, the current pose and the language instruction.\n\n"
            f"- DiT: depth {c.depth}, hidden {c.hidden_size}, heads {c.num_heads}, patch {c.patch_size}\n"
            f"- Image encoder: {c.image_encoder}" + (f" ({c.vae})" if c.image_encoder == "sd-vae" else "") + "\n"
            f"- Text encoder: {c.text_encoder} (frozen, loaded by name, not stored here)\n"
            f"- Trained with lerobot_policy_pad (`pip install lerobot_policy_pad`); load with "
            "`PadPolicy.from_pretrained(<repo id>)` or `lerobot-eval --policy.path=<repo id>`.\n\n"
            "```bibtex\n@inproceedings{guo2024pad,\n  title={Prediction with Action: Visual Policy Learning via "
            "Joint Denoising Process},\n  author={Guo, Yanjiang and Hu, Yucheng and Zhang, Jianke and Wang, "
            "Yen-Jen and Chen, Xiaoyu and Lu, Chaochao and Chen, Jianyu},\n  booktitle={NeurIPS},\n  year={2024}\n}\n```\n"
            + card.text
        )
        return card


class FeatureStats(nn.Module):
    """min / max / mean / std of one feature as buffers saved with the weights (NaN when unknown)."""

    def __init__(self, dim: int, stats: dict | None):
        super().__init__()
        for name in ("min", "max", "mean", "std"):
            value = (stats or {}).get(name)
            value = torch.full((dim,), float("nan")) if value is None else torch.as_tensor(value).float().reshape(dim)
            self.register_buffer(name, value)

    def _check(self, *names: str) -> None:
        if any(torch.isnan(getattr(self, n)).any() for n in names):
            raise ValueError(
                "This policy has no normalisation statistics for its state / action (it was built without "
                "dataset_stats): train it with lerobot-train on a dataset, or pass dataset_stats=dataset.meta.stats."
            )

    def normalize(self, x: Tensor, mode: NormalizationMode) -> Tensor:
        if mode is NormalizationMode.IDENTITY:
            return x
        if mode is NormalizationMode.MIN_MAX:
            self._check("min", "max")
            return (x - self.min) / (self.max - self.min).clamp(min=1e-8) * 2 - 1
        if mode is NormalizationMode.MEAN_STD:
            self._check("mean", "std")
            return (x - self.mean) / (self.std + 1e-8)
        raise NotImplementedError(f"PAD's executors support IDENTITY, MIN_MAX and MEAN_STD, not {mode}.")

    def unnormalize(self, x: Tensor, mode: NormalizationMode) -> Tensor:
        if mode is NormalizationMode.IDENTITY:
            return x
        if mode is NormalizationMode.MIN_MAX:
            self._check("min", "max")
            return (x + 1) / 2 * (self.max - self.min).clamp(min=1e-8) + self.min
        if mode is NormalizationMode.MEAN_STD:
            self._check("mean", "std")
            return x * (self.std + 1e-8) + self.mean
        raise NotImplementedError(f"PAD's executors support IDENTITY, MIN_MAX and MEAN_STD, not {mode}.")


def _mse(prediction: Tensor, target: Tensor) -> Tensor:
    """Per-sample mean squared error: (B, ...) -> (B,)."""
    return (prediction.float() - target.float()).pow(2).flatten(1).mean(1)


def _check_dataset_matches(config: PadConfig, dataset_meta) -> None:
    """A config loaded from a checkpoint must fit the dataset it is fine-tuned on."""
    features = dataset_to_policy_features(dataset_meta.features)
    for key, expected in {**config.input_features, **config.output_features}.items():
        if key in (config.camera_key, OBS_STATE, ACTION) and key in features:
            if tuple(features[key].shape) != tuple(expected.shape) and key != config.camera_key:
                raise ValueError(
                    f"{key} has shape {tuple(features[key].shape)} in the dataset but the policy config says "
                    f"{tuple(expected.shape)} (e.g. a checkpoint trained on another robot). Train a new policy "
                    "(--policy.type=pad) or use a dataset with the same state and action sizes."
                )


def _check_checkpoint_shapes(model: PadPolicy, model_file: str) -> None:
    """Stops with the features to blame when a checkpoint's tensors do not fit the policy built."""
    from safetensors import safe_open

    expected = model.state_dict()
    with safe_open(model_file, framework="pt") as f:
        bad = [
            (key, tuple(f.get_slice(key).get_shape()), tuple(expected[key].shape))
            for key in f.keys()  # noqa: SIM118 - safe_open has no __iter__
            if key in expected and tuple(f.get_slice(key).get_shape()) != tuple(expected[key].shape)
        ]
    if not bad:
        return
    trained = ""
    config_file = Path(model_file).with_name("config.json")
    if config_file.is_file():
        cfg = json.loads(config_file.read_text())
        shapes = {k: v.get("shape") for k, v in {**cfg.get("input_features", {}), **cfg.get("output_features", {})}.items()}
        trained = f" The checkpoint was trained with features {shapes}."
    c = model.config
    now = {k: tuple(v.shape) for k, v in {**c.input_features, **c.output_features}.items()}
    logging.error("Checkpoint tensors that do not fit: %s", bad)
    raise ValueError(
        f"This checkpoint does not fit the features it is loaded for ({now}): {len(bad)} tensors differ, e.g. "
        f"{bad[0][0]} {bad[0][1]} in the checkpoint vs {bad[0][2]} here.{trained} The state or action size of "
        "the dataset / env differs from the one it was trained on: evaluate it on the same robot, or train a "
        "new policy for this one."
    )
