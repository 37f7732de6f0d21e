"""PAD's diffusion process over the joint DiT: noising, the masked per-modality loss, the DDIM sampler.

    training : clean targets {image, pose[, extra]} -> DDPM add_noise at one timestep per sample (shared
               by all modalities, as the paper) -> JointDiT -> per-sample MSE against the noise (or the
               clean sample), zero for the samples that lack a modality
    sampling : Gaussian noise -> DDIM steps over the JointDiT -> the clean estimate of every modality

Schedulers are diffusers' (DDPMScheduler for training, DDIMScheduler for sampling). The room knows
tensors, masks and schedules, never LeRobot batches: `PadPolicy` turns a batch into the bundle.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import Tensor, nn

from lerobot_pad.model.dit import EXTRA, IMAGE, POSE, JointDiT, Modality


@dataclass
class PadPrediction:
    """What one joint denoising returns, normalised, before any decoding."""

    poses: Tensor  # (B, n, d): the action chunk (n = action_horizon) or the k future states
    image_latents: Tensor  # (B, k, C, h, w)
    extra_latents: Tensor | None = None  # (B, k, Ce, he, we)


@dataclass(frozen=True)
class NoiseSchedule:
    """The forward process and what the denoiser predicts (see PadConfig for each field)."""

    num_train_timesteps: int = 1000
    beta_schedule: str = "linear"
    beta_start: float = 1e-4
    beta_end: float = 0.02
    prediction_type: str = "epsilon"

    def scheduler_kwargs(self) -> dict:
        return dict(
            num_train_timesteps=self.num_train_timesteps,
            beta_schedule=self.beta_schedule,
            beta_start=self.beta_start,
            beta_end=self.beta_end,
            prediction_type=self.prediction_type,
        )


@dataclass
class LossTerms:
    """Per-sample losses of each modality, (B,) each, zero where the sample lacks the modality."""

    per_sample: dict[str, Tensor]
    present: dict[str, Tensor]  # (B,) float, 1 = the sample has the modality

    def means(self) -> dict[str, Tensor]:
        """Mean over the samples that have each modality: a half video-only batch still weighs its pose
        loss like a full robot batch."""
        return {n: v.sum() / self.present[n].sum().clamp(min=1) for n, v in self.per_sample.items()}

    def combine(self, weights: dict[str, float], reduction: str = "mean") -> Tensor:
        """sum_n weights[n] * means()[n]; with reduction="none", (B,) values whose batch mean is that."""
        if reduction == "mean":
            means = self.means()
            return sum(weights[n] * means[n] for n in self.per_sample)
        if reduction != "none":
            raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}.")
        b = next(iter(self.per_sample.values())).shape[0]
        return sum(
            weights[n] * v * b / self.present[n].sum().clamp(min=1) for n, v in self.per_sample.items()
        )


class PadDiffusion(nn.Module):
    """The DDPM loss and the DDIM sampler of the joint denoiser.

    Args:
        model: The JointDiT.
        schedule: The noise schedule and prediction type shared by training and sampling.
        clip: Per modality, whether DDIM clips its clean-sample estimate to [-clip_range, clip_range]
            (only for modalities that live there: pixel latents, MIN_MAX poses, extra modalities).
    """

    def __init__(self, model: JointDiT, schedule: NoiseSchedule, clip: dict[str, bool], clip_range: float = 1.0):
        super().__init__()
        self.model = model
        self.schedule = schedule
        self.noise_scheduler = DDPMScheduler(**schedule.scheduler_kwargs(), clip_sample=False)
        # One DDIM sampler per modality (stateless, stepped with the same timesteps): they differ only in
        # whether the clean-sample estimate is clipped.
        self.samplers = {
            name: DDIMScheduler(
                **schedule.scheduler_kwargs(),
                clip_sample=clip.get(name, False),
                clip_sample_range=clip_range,
                set_alpha_to_one=False,
            )
            for name in (IMAGE, POSE, EXTRA)
        }

    def compute_loss(
        self, clean: dict[str, Tensor], current: dict[str, Tensor], present: dict[str, Tensor], text: Tensor
    ) -> LossTerms:
        """clean / current / present keyed by modality (see `Modality` for shapes); text (B, text_dim)."""
        b, device = text.shape[0], text.device
        t = torch.randint(0, self.schedule.num_train_timesteps, (b,), device=device)
        noise = {n: torch.randn_like(v) for n, v in clean.items()}
        x = {
            n: Modality(self.noise_scheduler.add_noise(v, noise[n], t), current[n], present[n])
            for n, v in clean.items()
        }
        out = self.model(x, t, text)
        target = noise if self.schedule.prediction_type == "epsilon" else clean
        per_sample = {n: _mse(out[n], target[n]) * present[n] for n in clean}
        return LossTerms(per_sample, {n: present[n] for n in clean})

    @torch.no_grad()
    def sample(
        self,
        shapes: dict[str, tuple[int, ...]],
        current: dict[str, Tensor],
        present: dict[str, Tensor],
        text: Tensor,
        num_inference_steps: int,
    ) -> dict[str, Tensor]:
        """DDIM from Gaussian noise; shapes: per modality, the shape of one sample's noisy input."""
        b, device, dtype = text.shape[0], text.device, text.dtype
        x = {n: torch.randn(b, *shape, device=device, dtype=dtype) for n, shape in shapes.items()}
        for name in x:
            self.samplers[name].set_timesteps(num_inference_steps, device=device)
        for t in self.samplers[IMAGE].timesteps:
            bundle = {n: Modality(v, current[n], present[n]) for n, v in x.items()}
            out = self.model(bundle, t.expand(b), text)  # noise or clean-sample estimates
            x = {n: self.samplers[n].step(out[n], t, v).prev_sample for n, v in x.items()}
        return x


def _mse(prediction: Tensor, target: Tensor) -> Tensor:
    """Per-sample mean squared error: (B, ...) -> (B,)."""
    return (prediction.float() - target.float()).pow(2).flatten(1).mean(1)
