"""PAD's diffusion process over the joint DiT: noising, the masked per-modality loss, the samplers and the
four questions one joint model answers.

    training : clean targets {image, pose[, extra]} -> DDPM add_noise -> JointDiT -> per-sample MSE against
               the noise (or the clean sample), zero for the samples that lack a modality. Noise levels:
               "shared" (the paper: one timestep per sample for every modality) or "independent" (each
               sample draws one of the cases of `NOISE_CASES`: the image/extra and the pose modality at
               their own levels, one of them clean or fully noised)
    sampling : Gaussian noise -> a diffusers solver (DDIM, DPM-Solver++, UniPC) over the JointDiT -> the
               clean estimate of the modalities asked for (`PREDICT_MODES`), the given ones untouched

Schedulers are diffusers'. The room knows tensors, masks and schedules, never LeRobot batches: `PadPolicy`
turns a batch into the bundle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, UniPCMultistepScheduler
from torch import Tensor, nn

from lerobot_pad.model.dit import CAMERAS, EXTRA, IMAGE, POSE, JointDiT, Modality, image_loss_mask

SOLVERS = {"ddim": DDIMScheduler, "dpmsolver++": DPMSolverMultistepScheduler, "unipc": UniPCMultistepScheduler}

# What `PadDiffusion.sample` can be asked, as (modalities denoised, modalities given clean):
#   policy           : both from noise (what lerobot-eval runs)
#   forward_dynamics : the frames, given the pose targets (the action chunk or the future states)
#   inverse_dynamics : the pose targets, given the future frames
#   video            : the frames, the poses marginalised (independent: held at pure noise; shared: denoised
#                      along and discarded)
PREDICT_MODES = ("policy", "forward_dynamics", "inverse_dynamics", "video")
OBSERVATIONS = (IMAGE, EXTRA)  # the extra modality (depth) is an observation: it follows the image

# The training cases of independent noise levels, per sample:
#   shared           : one random timestep for both (the paper's case; the policy mode samples it)
#   independent      : a random timestep each
#   forward_dynamics : the pose clean (timestep 0, no pose loss), the frames at a random timestep
#   inverse_dynamics : the frames clean (timestep 0, no image/extra loss), the pose at a random timestep
#   video            : the pose pure noise at the last timestep (no pose loss), the frames at a random one
NOISE_CASES = ("shared", "independent", "forward_dynamics", "inverse_dynamics", "video")
DEFAULT_NOISE_MIX = {"shared": 0.3, "independent": 0.3, "forward_dynamics": 0.15, "inverse_dynamics": 0.15,
                     "video": 0.1}


@dataclass
class PadPrediction:
    """What one joint denoising returns, normalised, before any decoding."""

    poses: Tensor  # (B, n, d): the action chunk (n = action_horizon) or the k future states
    image_latents: Tensor  # (B, k, C, h, P*h): the P predicted cameras side by side
    extra_latents: Tensor | None = None  # (B, k, Ce, he, we)


@dataclass(frozen=True)
class Inpainting:
    """Part of a modality held fixed while the rest is denoised (`PadDiffusion.sample`'s `inpaint`)."""

    value: Tensor  # (B, *shape): the values held, as the modality's sample
    weight: Tensor  # broadcastable to value, in [0, 1]: 1 held exactly, 0 free, between: pulled towards value

    def blend(self, held: Tensor, sample: Tensor) -> Tensor:
        """`weight * held + (1 - weight) * sample`."""
        return torch.lerp(sample, held, self.weight.to(sample.dtype))


@dataclass(frozen=True, kw_only=True)
class NoiseSchedule:
    """The forward process, what the denoiser predicts and how noise levels are drawn (see PadConfig); built
    by keywords only."""

    num_train_timesteps: int = 1000
    beta_schedule: str = "linear"
    beta_start: float = 1e-4
    beta_end: float = 0.02
    prediction_type: str = "epsilon"
    noise_levels: str = "shared"
    noise_mix: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_NOISE_MIX))
    snr_gamma: float | None = None  # min-SNR-gamma loss weighting (None: every level weighs the same)

    def scheduler_kwargs(self) -> dict:
        return dict(
            num_train_timesteps=self.num_train_timesteps,
            beta_schedule=self.beta_schedule,
            beta_start=self.beta_start,
            beta_end=self.beta_end,
        )


@dataclass
class LossTerms:
    """Per-sample losses of each modality, (B,) each, zero where the sample has no loss for it."""

    per_sample: dict[str, Tensor]
    present: dict[str, Tensor]  # (B,) float, 1 = the modality is denoised for this sample (has a loss)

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


@dataclass
class NoiseLevels:
    """Per-sample timesteps of the two timestep groups (observations: image/extra; pose) and which
    modalities are fed clean or as pure noise (those have no loss)."""

    image: Tensor  # (B,) long
    pose: Tensor  # (B,) long
    clean: dict[str, Tensor]  # (B,) bool per modality
    pure_noise: dict[str, Tensor]  # (B,) bool per modality

    def of(self, name: str) -> Tensor:
        return self.pose if name == POSE else self.image


class PadDiffusion(nn.Module):
    """The DDPM loss and the samplers of the joint denoiser.

    Args:
        model: The JointDiT (built with `pose_timestep` for independent noise levels).
        schedule: The noise schedule, prediction type and noise-level drawing shared by training and sampling.
        clip: Per modality, whether the sampler clips its clean-sample estimate to [-clip_range, clip_range]
            (only for modalities that live there: pixel latents, MIN_MAX poses, extra modalities).
        solver: The diffusers solver of `sample` ("ddim", "dpmsolver++" or "unipc"); any works with any
            checkpoint.
    """

    def __init__(
        self, model: JointDiT, schedule: NoiseSchedule, clip: dict[str, bool], clip_range: float = 1.0,
        solver: str = "ddim",
    ):
        super().__init__()
        if solver not in SOLVERS:
            raise ValueError(f"Unknown solver {solver!r}: choose one of {sorted(SOLVERS)}.")
        self.model = model
        self.spec = model.spec
        self.schedule = schedule
        self.clip = {name: clip.get(name, False) for name in (IMAGE, POSE, EXTRA)}
        self.clip_range = clip_range
        self.solver = solver
        self.noise_scheduler = DDPMScheduler(
            **schedule.scheduler_kwargs(), prediction_type=schedule.prediction_type, clip_sample=False
        )
        self.samplers = {name: self._make_sampler(solver) for name in (IMAGE, POSE, EXTRA)}

    def _make_sampler(self, solver: str):
        # Every solver is handed the (clipped) clean-sample estimate, computed here from the model's output
        # whatever it predicts: for DDIM this is exactly its own clip_sample; multistep solvers get the same
        # clipping. One instance per modality: the multistep ones keep a history of their modality.
        kwargs = self.schedule.scheduler_kwargs() | {"prediction_type": "sample"}
        if solver == "ddim":
            return DDIMScheduler(**kwargs, clip_sample=False, set_alpha_to_one=False)
        return SOLVERS[solver](**kwargs)

    # --- noise levels --------------------------------------------------------------------------------
    def draw_noise_levels(self, present: dict[str, Tensor]) -> NoiseLevels:
        """The timesteps of one training batch (see `NOISE_CASES`); present: (B,) per modality."""
        b, device = present[IMAGE].shape[0], present[IMAGE].device
        n_t = self.schedule.num_train_timesteps
        t_image = torch.randint(0, n_t, (b,), device=device)
        none = torch.zeros(b, dtype=torch.bool, device=device)
        if self.schedule.noise_levels == "shared":
            return NoiseLevels(t_image, t_image, dict.fromkeys(present, none), dict.fromkeys(present, none))
        mix = self.schedule.noise_mix
        weights = torch.tensor([float(mix.get(case, 0.0)) for case in NOISE_CASES], device=device)
        case = torch.multinomial(weights, b, replacement=True)
        t_pose = torch.randint(0, n_t, (b,), device=device)
        pose_clean = case == NOISE_CASES.index("forward_dynamics")
        # A sample without poses (video) learns nothing from clean frames: its frames stay noised.
        image_clean = (case == NOISE_CASES.index("inverse_dynamics")) & present[POSE].bool()
        pose_noise = case == NOISE_CASES.index("video")
        t_pose = torch.where(case == NOISE_CASES.index("shared"), t_image, t_pose)
        t_pose = torch.where(pose_clean, 0, torch.where(pose_noise, n_t - 1, t_pose))
        t_image = torch.where(image_clean, 0, t_image)
        clean = {n: pose_clean if n == POSE else image_clean for n in present}
        pure_noise = {n: pose_noise if n == POSE else none for n in present}
        return NoiseLevels(t_image, t_pose, clean, pure_noise)

    # --- training ------------------------------------------------------------------------------------
    def compute_loss(
        self, clean: dict[str, Tensor], current: dict[str, Tensor], present: dict[str, Tensor], text: Tensor
    ) -> LossTerms:
        """clean / current / present keyed by modality (see `Modality` for shapes); text (B, text_dim)."""
        # 1. noise levels per sample (and which modalities are fed clean or as pure noise)
        levels = self.draw_noise_levels(present)
        # 2. the noised inputs
        noise = {n: torch.randn_like(v) for n, v in clean.items()}
        x = {}
        for n, v in clean.items():
            noisy = self.noise_scheduler.add_noise(v, noise[n], levels.of(n))
            noisy = torch.where(_per_sample(levels.clean[n], v), v, noisy)
            noisy = torch.where(_per_sample(levels.pure_noise[n], v), noise[n], noisy)
            x[n] = _modality(n, noisy, current, present)
        # 3. one joint denoiser call
        out = self.model(x, levels.image, text, pose_timesteps=levels.pose)
        # 4. which samples have a loss for which modality; a modality with nothing to predict (no future frame: PAD without its image half) has no loss
        has_loss = {n: present[n] * ~(levels.clean[n] | levels.pure_noise[n]) * (clean[n][0].numel() > 0)
                    for n in clean}
        image_mask = image_loss_mask(self.spec, present.get(CAMERAS), out[IMAGE])  # (B, 1, 1, N*h) or None
        if image_mask is not None:  # a sample whose predicted cameras are all missing has no image loss
            has_loss[IMAGE] = has_loss[IMAGE] * (image_mask.flatten(1).sum(1) > 0)
        # 5. the masked, weighted per-sample losses
        per_sample = {
            n: _mse(out[n], self._target(clean[n], noise[n], levels.of(n)), image_mask if n == IMAGE else None)
            * self._loss_weight(levels.of(n)) * has_loss[n]
            for n in clean
        }
        return LossTerms(per_sample, has_loss)

    def _target(self, clean: Tensor, noise: Tensor, t: Tensor) -> Tensor:
        kind = self.schedule.prediction_type
        if kind == "v_prediction":
            return self.noise_scheduler.get_velocity(clean, noise, t)
        return noise if kind == "epsilon" else clean

    def _loss_weight(self, t: Tensor) -> Tensor | float:
        """Min-SNR-gamma (Hang et al., 2023): the loss at level t weighted so that it equals an x0 loss
        weighted by min(SNR(t), gamma): low-noise levels, easy and many, stop dominating the gradient."""
        gamma = self.schedule.snr_gamma
        if gamma is None:
            return 1.0
        alpha = self.noise_scheduler.alphas_cumprod.to(t.device)[t]
        snr = alpha / (1 - alpha)
        clipped = snr.clamp(max=gamma)
        kind = self.schedule.prediction_type
        return clipped / snr if kind == "epsilon" else clipped / (snr + 1) if kind == "v_prediction" else clipped

    # --- sampling ------------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        shapes: dict[str, tuple[int, ...]],
        current: dict[str, Tensor],
        present: dict[str, Tensor],
        text: Tensor,
        num_inference_steps: int,
        mode: str = "policy",
        given: dict[str, Tensor] | None = None,
        model: JointDiT | None = None,
        inpaint: dict[str, Inpainting] | None = None,
    ) -> dict[str, Tensor]:
        """Denoises from Gaussian noise what `mode` asks (see `PREDICT_MODES`); shapes: per modality, the
        shape of one sample's noisy input; given: the clean values of the modalities the mode conditions on
        (forward_dynamics: POSE; inverse_dynamics: IMAGE and EXTRA if the model has it), returned as they are.

        A given modality reaches an independent-noise model clean at timestep 0; a shared-timestep model
        never saw clean inputs beside noisy ones, so it gets the given value noised to the current level
        at every step (the replacement method of inpainting). model: the denoiser to sample with, if not
        `self.model` (e.g. the average of its weights).

        inpaint: per denoised modality, part of its value held fixed (`Inpainting`: the value and a weight
        per element in [0, 1]) by the same replacement method: before every denoiser call the sample is
        `w * value noised to the step's level + (1 - w) * sample`, and the returned sample is
        `w * value + (1 - w) * sample`, so elements of weight 1 come back exactly as given and the rest is
        denoised conditioned on them (Real-Time Chunking's committed actions, `PadPolicy.predict_action_chunk`).
        """
        # 1. check what the mode needs
        if mode not in PREDICT_MODES:
            raise ValueError(f"Unknown prediction mode {mode!r}: choose one of {list(PREDICT_MODES)}.")
        given = dict(given or {})
        needed = {"forward_dynamics": (POSE,), "inverse_dynamics": tuple(n for n in OBSERVATIONS if n in shapes)}
        missing = [n for n in needed.get(mode, ()) if n not in given]
        if missing:
            raise ValueError(f"Prediction mode {mode!r} needs the clean {missing} (given: {sorted(given)}).")
        independent = self.schedule.noise_levels == "independent"
        held = {POSE} if mode == "video" and independent else set()  # pure noise at the last timestep
        denoiser = self.model if model is None else model
        # 2. start from Gaussian noise, set the solvers' timesteps
        b, device, dtype = text.shape[0], text.device, text.dtype
        x = {n: torch.randn(b, *shape, device=device, dtype=dtype) for n, shape in shapes.items()}
        # an empty modality (no future frame) is only conditioning: nothing of it is denoised
        denoised = [n for n in x if n not in given and n not in held and x[n].numel() > 0]
        for name in denoised:
            self.samplers[name].set_timesteps(num_inference_steps, device=device)
        # Levels that stay put through the loop: held modalities at the last one, given ones (independent) at 0.
        fixed = {n: torch.full((b,), self.schedule.num_train_timesteps - 1, device=device, dtype=torch.long) for n in held}
        if independent:
            fixed |= {n: torch.zeros(b, device=device, dtype=torch.long) for n in given}
        inpaint = inpaint or {}
        if unknown := sorted(set(inpaint) - set(denoised)):
            raise ValueError(f"Only denoised modalities can be inpainted; {unknown} are not denoised in mode {mode!r}.")
        # 3. the denoising loop: inpaint, feed the given modalities at the step's level, denoise, step
        for t in self.samplers[denoised[0]].timesteps:
            t_b = t.expand(b)
            for n, part in inpaint.items():
                x[n] = part.blend(self.noise_scheduler.add_noise(part.value, torch.randn_like(part.value), t_b), x[n])
            inputs = dict(x)
            for n, value in given.items():
                inputs[n] = value if independent else self.noise_scheduler.add_noise(value, torch.randn_like(value), t_b)
            bundle = {n: _modality(n, v, current, present) for n, v in inputs.items()}
            out = denoiser(bundle, fixed.get(IMAGE, t_b), text, pose_timesteps=fixed.get(POSE, t_b))
            for n in denoised:
                x0 = self._clean_estimate(n, out[n], x[n], t)
                x[n] = self.samplers[n].step(x0, t, x[n]).prev_sample
        # 4. the held elements exactly as given
        for n, part in inpaint.items():
            x[n] = part.blend(part.value, x[n])
        return x | given

    def _clean_estimate(self, name: str, output: Tensor, x_t: Tensor, t: Tensor) -> Tensor:
        """The model's estimate of the clean sample at timestep t, clipped where `clip` says."""
        kind = self.schedule.prediction_type
        if kind != "sample":
            alpha = self.noise_scheduler.alphas_cumprod.to(x_t.device)[t].to(x_t.dtype)
            if kind == "epsilon":
                output = (x_t - (1 - alpha).sqrt() * output) / alpha.sqrt()
            else:  # v = sqrt(a) eps - sqrt(1 - a) x0
                output = alpha.sqrt() * x_t - (1 - alpha).sqrt() * output
        return output.clamp(-self.clip_range, self.clip_range) if self.clip[name] else output


def _per_sample(flags: Tensor, like: Tensor) -> Tensor:
    """(B,) bool -> broadcastable to `like` (B, ...)."""
    return flags.view(-1, *([1] * (like.ndim - 1)))


def _modality(name: str, noisy: Tensor, current: dict[str, Tensor], present: dict[str, Tensor]) -> Modality:
    return Modality(noisy, current[name], present[name], present.get(CAMERAS) if name == IMAGE else None)


def _mse(prediction: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Per-sample mean squared error: (B, ...) -> (B,); over the elements where `mask` (broadcastable to
    the prediction) is 1 when given."""
    error = (prediction.float() - target.float()).pow(2)
    if error[0].numel() == 0:  # nothing to predict: no error
        return error.new_zeros(error.shape[0])
    if mask is None:
        return error.flatten(1).mean(1)
    mask = mask.float().expand_as(error)
    return (error * mask).flatten(1).sum(1) / mask.flatten(1).sum(1).clamp(min=1)
