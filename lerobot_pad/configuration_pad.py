"""Configuration of the PAD policy (Prediction with Action, Guo et al., NeurIPS 2024)."""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import DiffuserSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_pad.diffusion import DEFAULT_NOISE_MIX, NOISE_CASES, SOLVERS
from lerobot_pad.features import DEPTH
from lerobot_pad.model.dit import POSITION_LAYOUTS, TIMESTEP_CONDITIONINGS
from lerobot_pad.model.sizes import CPU_PRESETS, MODEL_SIZES
from lerobot_pad.model.text_encoders import DEFAULT_SENTENCE_MODEL

HUB_TAGS: tuple[str, ...] = ("pad", "diffusion-transformer", "arxiv:2411.18179")


IMAGE_ENCODERS = ("sd-vae", "pixels")
POSE_TARGETS = ("action", "state")
EXECUTORS = ("action_queue", "pose_controller")
PREDICTION_TYPES = ("epsilon", "sample", "v_prediction")
NOISE_LEVELS = ("shared", "independent")
POSE_EMBEDDINGS = ("mlp", "linear")
LATENT_CACHE_DTYPES = ("float16", "float32")

LATENT_CACHE_ENV = "LEROBOT_PAD_LATENT_CACHE"  # overrides the folder of latent_cache="auto"
LATENT_CACHE_OFF = (None, "", "off", "none", "null", "false")

# The paper's training and sampling settings where the defaults differ from them (the defaults are this
# project's small-data measurements): what configs/pad_xl2_metaworld_paper.json sets and what imported DiT
# and authors' checkpoints, trained that way, are given.
PAPER_SETTINGS: dict[str, object] = {
    "prediction_type": "epsilon",
    "solver": "ddim",
    "num_inference_steps": 75,
    "n_action_steps": 1,
    "controller_max_replans": 20,
    "pose_loss_weight_start": 0.0,
    "loss_weight_ramp_steps": 100_000,
    "optimizer_lr": 1e-4,
    "ema_decay": 0.0,
}

# Frozen encoders the paper uses (the CPU presets' offline sentence model: DEFAULT_SENTENCE_MODEL).
DEFAULT_VAE = "stabilityai/sd-vae-ft-mse"
DEFAULT_CLIP = "openai/clip-vit-base-patch32"


@PreTrainedConfig.register_subclass("pad")
@dataclass
class PadConfig(PreTrainedConfig):
    """Configuration of `PadPolicy`: one Diffusion Transformer that denoises k future image latents and
    the future robot poses (or actions) jointly, conditioned on the current image, the current pose and a
    language instruction.

    The defaults are the settings this project measured best for small data (tens of demos) on one
    machine (docs/own_robot.md lists them); the paper's XL/2 GPU recipe (`PAPER_SETTINGS`) is
    configs/pad_xl2_metaworld_paper.json. docs/model.md, "Configuration fields", explains the fields at
    length.

    Inputs / outputs (taken from the dataset or the env by LeRobot):
        - the RGB cameras among the `observation.image*` features (all, or those `cameras` names), each
          resized to `image_size`;
        - `observation.state` (the current pose) and `action`;
        - optionally an extra image-like modality such as depth (`extra_feature`);
        - the instruction, as `batch["task"]`.

    Args:
        model_size: A named size ("XL/2", ..., "S/4" as in the paper and DiT, or the CPU presets "small",
            "compact", "tiny"); `depth`, `hidden_size`, `num_heads`, `patch_size` override it one by one.
        depth, hidden_size, num_heads, patch_size: DiT blocks, token width, heads, image patch size (None:
            from `model_size`).
        mlp_ratio: Width of the block MLP relative to `hidden_size`.
        pose_embedding: How the pose token is made: "mlp" or "linear" (the authors' code, one Linear plus
            the 1-D sin-cos embedding of position 0).
        pose_keypoints: Spatial-softmax keypoints of the current latent added to the pose token's input
            (0, the paper: none).
        position_layout: The image tokens' sin-cos table: "dit" (DiT's and the authors') or "rows_first"
            (lerobot-pad 0.1 checkpoints, set when one loads).
        n_future_frames: k, the number of future frames (and poses) predicted jointly; 0 predicts none (PAD
            without its image half: the DiT denoises the actions alone, from the current frame; it then
            needs `action_horizon`).
        frame_interval: Dataset frames between two predicted frames (the paper: 4).
        frame_interval_s: The same in seconds, counted in frames at `fps` (None: `frame_interval` counts).
        action_horizon_s: `action_horizon` in seconds, counted in steps at `fps`.
        fps: The frame rate the frame counts are for: set from the dataset when the policy is built and
            kept in the checkpoint; by hand only for horizons in seconds with `latent_cache="off"`.
        cameras: The cameras PAD sees, in order; the first is the main camera. None: every RGB camera.
        predicted_cameras: The cameras whose future frames are denoised; the others only condition. None:
            every camera.
        image_feature: One camera: the same as `cameras=[image_feature]` (older checkpoints name it).
        image_encoder: "sd-vae" (frozen diffusers AutoencoderKL) or "pixels" (the resized image is its own
            latent, runs offline). None: "pixels" for the CPU presets, "sd-vae" otherwise.
        vae: Hugging Face id or local folder of the AutoencoderKL of "sd-vae".
        image_size: Side of the square image fed to the encoder (None: 256 for "sd-vae", 32 for "pixels").
        text_encoder: Hugging Face id or folder of a frozen text encoder (CLIP: its projected embedding;
            others mean pooled). None: the offline all-MiniLM-L6-v2 for the CPU presets, CLIP otherwise.
        text_max_length: Tokens kept of an instruction.
        latent_cache: Where training keeps the frozen encoders' latents of every stored frame: "auto"
            (~/.cache/lerobot_pad/latents or $LEROBOT_PAD_LATENT_CACHE), a folder, or "off".
        latent_cache_dtype: "float16" or "float32" (exactly the encoder's latents).
        pose_target: What the pose token predicts: "action" (the dataset's actions over `action_horizon`)
            or "state" (the future `observation.state` at the k frames, as the paper).
        action_horizon: Future actions predicted with `pose_target="action"` (None: k * frame_interval).
        n_action_steps: Actions executed from one prediction before replanning (the paper: 1).
        executor: "action_queue" (needs pose_target="action") or "pose_controller" (the Meta-World
            pose-target controller, needs pose_target="state"). None: the one that fits `pose_target`.
        controller_speed, controller_slow_speed, controller_slow_radius, controller_tolerance: The pose
            controller's speeds (Meta-World action units), slow-down radius and tolerance (metres).
        controller_max_steps_per_target: Env steps per predicted target before replanning (the authors: 50).
        controller_max_replans: Predictions per episode, then the hand is held (the authors: 20). None:
            unlimited.
        extra_feature: Dataset key of an extra image-like modality in [0, 1], e.g. depth. None: off.
        extra_size: Side the extra modality is resized to (the paper: 32).
        extra_patch_size: Patch size of the extra modality (the paper: 8).
        image_attends_to_other_modalities: Whether image tokens attend to the pose and extra tokens. None:
            False with shared noise levels (the authors' mask), True with independent ones.
        num_train_timesteps: DDPM steps of the forward process.
        beta_schedule, beta_start, beta_end: DDPM noise schedule (the authors: linear 1e-4..0.02).
        num_inference_steps: Solver steps at execution (the paper: 75 DDIM steps).
        solver: The diffusers solver at execution: "ddim", "dpmsolver++" or "unipc" (no weights: any
            checkpoint samples with any).
        plan_samples: Plans drawn at once per observation, their poses averaged (1, the paper: one draw).
        noise_levels: "shared" (the paper: one timestep per sample) or "independent" (the observations and
            the pose each at their own level; `PadPolicy.predict(batch, mode=...)` then answers four
            questions).
        timestep_conditioning: With independent levels: "per_modality" (each token group modulated by its
            own level) or "summed" (one vector for all, lerobot-pad before 0.5).
        noise_level_mix: With independent levels, the weight of each training case per sample ("shared",
            "independent", "forward_dynamics", "inverse_dynamics", "video").
        prediction_type: What the denoiser predicts: "epsilon" (the paper), "sample" or "v_prediction".
        snr_gamma: Min-SNR-gamma loss weighting (Hang et al., 2023). None: every level weighs the same.
        clip_sample: Clip each step's clean-sample estimate to +-`clip_sample_range` for the modalities that
            live there (pixels latents, extra modalities, MIN_MAX poses; never SD-VAE latents).
        clip_sample_range: See `clip_sample`.
        image_loss_weight: lambda_I, fixed.
        pose_loss_weight_start, pose_loss_weight_end: lambda_A ramps linearly between them.
        extra_loss_weight_start, extra_loss_weight_end: lambda_E ramps linearly between them.
        loss_weight_ramp_steps: Optimiser steps of the ramps (the paper: 0 -> 2 over 100k).
        restart_loss_ramp_on_new_dataset: Fine-tuning on another dataset restarts the ramps (and the
            weights' average); resuming never does.
        trained_on: Set by PadPolicy: a fingerprint of the dataset the weights were last trained on.
        loss_log_freq: Optimiser steps between two logs of each modality's loss (0: never).
        ema_decay: Decay of the weights' average the policy acts with (0: the last step's weights).
        optimizer_lr: AdamW's learning rate (the paper's XL/2: 1e-4).
        random_shift: Training augmentation: all frames of a sample shifted by up to this many latent
            pixels (DrQ's random shift). 0: off.
    """

    # Architecture.
    model_size: str = "compact"
    depth: int | None = None
    hidden_size: int | None = None
    num_heads: int | None = None
    patch_size: int | None = None
    mlp_ratio: float = 4.0
    pose_embedding: str = "mlp"
    pose_keypoints: int = 0
    position_layout: str = "dit"

    # Prediction structure.
    n_future_frames: int = 3
    frame_interval: int = 4
    pose_target: str = "action"
    action_horizon: int | None = None
    frame_interval_s: float | None = None
    action_horizon_s: float | None = None
    fps: float | None = None
    n_action_steps: int = 4
    executor: str | None = None

    # Pose-target controller (executor="pose_controller"); the authors' Meta-World values.
    controller_speed: float = 0.6
    controller_slow_speed: float = 0.3
    controller_slow_radius: float = 0.03
    controller_tolerance: float = 0.005
    controller_max_steps_per_target: int = 50
    controller_max_replans: int | None = None

    # Encoders.
    cameras: list[str] | None = None
    predicted_cameras: list[str] | None = None
    image_feature: str | None = None
    image_encoder: str | None = None
    vae: str = DEFAULT_VAE
    image_size: int | None = None
    text_encoder: str | None = None
    text_max_length: int = 77
    latent_cache: str | None = "auto"
    latent_cache_dtype: str = "float16"

    # Extra modality (depth).
    extra_feature: str | None = None
    extra_size: int = 32
    extra_patch_size: int = 8
    image_attends_to_other_modalities: bool | None = None

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    # Diffusion.
    num_train_timesteps: int = 1000
    beta_schedule: str = "linear"
    beta_start: float = 1e-4
    beta_end: float = 0.02
    num_inference_steps: int = 10
    solver: str = "dpmsolver++"
    plan_samples: int = 1
    prediction_type: str = "sample"
    snr_gamma: float | None = None
    noise_levels: str = "shared"
    timestep_conditioning: str = "per_modality"
    noise_level_mix: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_NOISE_MIX))
    clip_sample: bool = True
    clip_sample_range: float = 1.0

    # Loss.
    image_loss_weight: float = 1.0
    pose_loss_weight_start: float = 1.0
    pose_loss_weight_end: float = 2.0
    extra_loss_weight_start: float = 0.0
    extra_loss_weight_end: float = 2.0
    loss_weight_ramp_steps: int = 2000
    restart_loss_ramp_on_new_dataset: bool = True
    trained_on: str | None = None
    loss_log_freq: int = 100

    # Training presets (the paper: AdamW, lr 1e-4).
    optimizer_lr: float = 1e-3
    optimizer_betas: tuple[float, float] = (0.9, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 1.0
    scheduler_name: str = "constant"
    scheduler_warmup_steps: int = 0
    ema_decay: float = 0.999
    random_shift: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        # The Hub tags of every PAD checkpoint (LeRobot's model card lists them; arxiv: links the paper).
        self.tags = list(dict.fromkeys([*(self.tags or []), *HUB_TAGS]))
        if self.model_size not in MODEL_SIZES:
            raise ValueError(
                f"Unknown PAD model_size {self.model_size!r}. Choose one of {sorted(MODEL_SIZES)} "
                "(e.g. --policy.model_size=tiny), and override depth/hidden_size/num_heads/patch_size if needed."
            )
        depth, hidden, heads, patch = MODEL_SIZES[self.model_size]
        self.depth = self.depth or depth
        self.hidden_size = self.hidden_size or hidden
        self.num_heads = self.num_heads or heads
        self.patch_size = self.patch_size or patch
        if self.hidden_size % self.num_heads:
            raise ValueError(
                f"hidden_size ({self.hidden_size}) must be divisible by num_heads ({self.num_heads})."
            )
        cpu = self.model_size in CPU_PRESETS
        self.image_encoder = self.image_encoder or ("pixels" if cpu else "sd-vae")
        self.text_encoder = self.text_encoder or (DEFAULT_SENTENCE_MODEL if cpu else DEFAULT_CLIP)
        self.image_size = self.image_size or (256 if self.image_encoder == "sd-vae" else 32)
        for name in ("frame_interval_s", "action_horizon_s", "fps"):
            if getattr(self, name) is not None and getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0 (or None), got {getattr(self, name)}.")
        if self.fps is not None:
            self._frames_from_seconds()
        self.executor = self.executor or ("action_queue" if self.pose_target == "action" else "pose_controller")
        _check_choice("image_encoder", self.image_encoder, IMAGE_ENCODERS)
        _check_choice("pose_target", self.pose_target, POSE_TARGETS)
        _check_choice("executor", self.executor, EXECUTORS)
        _check_choice("prediction_type", self.prediction_type, PREDICTION_TYPES)
        _check_choice("solver", self.solver, tuple(SOLVERS))
        _check_choice("noise_levels", self.noise_levels, NOISE_LEVELS)
        _check_choice("timestep_conditioning", self.timestep_conditioning, TIMESTEP_CONDITIONINGS)
        if self.image_attends_to_other_modalities is None:
            self.image_attends_to_other_modalities = self.noise_levels == "independent"
        if self.noise_levels == "independent" and not self.image_attends_to_other_modalities:
            raise ValueError(
                "noise_levels='independent' needs image tokens that see the pose token (its forward-dynamics "
                "mode predicts the frames from the actions): drop --policy.image_attends_to_other_modalities=false."
            )
        unknown = sorted(set(self.noise_level_mix) - set(NOISE_CASES))
        if unknown or any(w < 0 for w in self.noise_level_mix.values()) or sum(self.noise_level_mix.values()) <= 0:
            raise ValueError(
                f"noise_level_mix {self.noise_level_mix} must weigh the cases {list(NOISE_CASES)} with "
                f"non-negative weights, not all zero{f' (unknown: {unknown})' if unknown else ''}, e.g. "
                "--policy.noise_level_mix='{\"shared\": 0.5, \"forward_dynamics\": 0.5}'."
            )
        _check_choice("pose_embedding", self.pose_embedding, POSE_EMBEDDINGS)
        _check_choice("position_layout", self.position_layout, POSITION_LAYOUTS)
        _check_choice("latent_cache_dtype", self.latent_cache_dtype, LATENT_CACHE_DTYPES)
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1) (e.g. 0.999; 0 turns the average off), got {self.ema_decay}.")
        if self.pose_keypoints < 0:
            raise ValueError(f"pose_keypoints must be >= 0 (e.g. 32; 0 turns them off), got {self.pose_keypoints}.")
        if self.random_shift < 0:
            raise ValueError(f"random_shift must be >= 0 latent pixels (e.g. 2; 0 turns it off), got {self.random_shift}.")
        if self.snr_gamma is not None and self.snr_gamma <= 0:
            raise ValueError(f"snr_gamma must be > 0 (e.g. 5) or None, got {self.snr_gamma}.")
        for name in ("frame_interval", "n_action_steps", "num_inference_steps", "plan_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}.")
        if self.n_future_frames < 0:
            raise ValueError(f"n_future_frames must be >= 0 (0: no image prediction), got {self.n_future_frames}.")
        if self.n_future_frames == 0 and self.pose_target != "action":
            raise ValueError("n_future_frames=0 predicts no future frame, so there is no future state to predict "
                             "either: use --policy.pose_target=action, or n_future_frames >= 1.")
        if not self.seconds_pending:
            self._check_horizon()
        if self.executor == "pose_controller" and self.pose_target != "state":
            raise ValueError("executor='pose_controller' needs pose_target='state' (it follows predicted poses).")
        if self.executor == "action_queue" and self.pose_target != "action":
            raise ValueError(
                "executor='action_queue' executes predicted actions, but pose_target='state' predicts future "
                "observation.state values, which are not actions: use --policy.executor=pose_controller "
                "(Meta-World) or --policy.pose_target=action."
            )
        if self.image_size % self.patch_size and self.image_encoder == "pixels":
            raise ValueError(f"image_size ({self.image_size}) must be a multiple of patch_size ({self.patch_size}).")
        if self.extra_size % self.extra_patch_size:
            raise ValueError(
                f"extra_size ({self.extra_size}) must be a multiple of extra_patch_size ({self.extra_patch_size})."
            )
        if self.input_features:  # a checkpoint's config.json: older ones declare every dataset feature
            self.keep_read_features()

    # --- Horizons in seconds --------------------------------------------------------------------------
    @property
    def horizons_in_seconds(self) -> bool:
        """Whether a horizon is given in seconds (frame_interval_s or action_horizon_s)."""
        return self.frame_interval_s is not None or self.action_horizon_s is not None

    @property
    def seconds_pending(self) -> bool:
        """Whether a horizon is given in seconds but the frame rate that turns it into frames is not known yet."""
        return self.fps is None and self.horizons_in_seconds

    def use_fps(self, fps: float) -> None:
        """The frame counts for data recorded at `fps` (the dataset's; PadPolicy calls it with the dataset it
        is built on): horizons given in seconds become frames at that rate.

        A config whose frames were counted for another rate (a checkpoint fine-tuned on another robot):
        `frame_interval_s` is counted again at the new rate (the latent cache serves those frames), while
        the action chunk keeps its length, a shape of the network. With the latent cache off, LeRobot has
        already loaded the frames at the old spacing, so the mismatch is refused."""
        fps, previous = float(fps), self.fps
        if previous is not None and abs(previous - fps) > 1e-6:
            if not self.horizons_in_seconds:
                logging.warning("PAD: the dataset runs at %g fps; the frame counts, meant for %g fps, are kept "
                                "(give the horizons in seconds to keep their duration instead).", fps, previous)
            elif cache_root(self) is None:
                raise ValueError(
                    f"The dataset runs at {fps:g} fps but the policy counted its frames for {previous:g} fps, and "
                    "with --policy.latent_cache=off LeRobot loaded the frames before the policy saw the dataset: "
                    f"pass --policy.fps={fps:g} (or turn the latent cache on)."
                )
            else:
                logging.warning(
                    "PAD: the dataset runs at %g fps, the config counted its frames for %g fps: frame_interval_s "
                    "is counted again; the action chunk keeps its %d steps (a shape of the network).",
                    fps, previous, self.action_horizon,
                )
        self.fps = fps
        self._frames_from_seconds(keep_horizon=previous is not None and self.action_horizon is not None)
        self._check_horizon()
        # LeRobot prints the config before the policy sees the dataset: say what the counts became.
        logging.info("PAD at %g fps: %s", fps, self.describe_horizons())

    def describe_horizons(self) -> str:
        """The frame counts in use, with their seconds when the fps is known: 'k=3 frames every 6 (0.2 s), so
        0.6 s ahead; 24 actions per plan (0.8 s), 8 executed'."""
        def seconds(frames: int) -> str:
            return f" ({frames / self.fps:.3g} s)" if self.fps else ""

        ahead = self.n_future_frames * self.frame_interval
        text = f"k={self.n_future_frames} frames every {self.frame_interval}{seconds(self.frame_interval)}, so {ahead}{seconds(ahead)} ahead"
        if self.pose_target == "action":
            text += f"; {self.action_horizon} actions per plan{seconds(self.action_horizon)}, {self.n_action_steps} executed"
        return text

    def check_episode_lengths(self, lengths: list[int]) -> None:
        """Warns when a training sample reaches past the end of the dataset's shortest episodes: those frames
        and actions are LeRobot's padding (the last frame repeated), which the model then learns as the future."""
        if not lengths:
            return
        span = max(self.n_future_frames * self.frame_interval, (self.action_horizon or 1) - 1 if self.pose_target == "action" else 0)
        shortest = min(lengths)
        if span >= shortest:
            short = sum(length <= span for length in lengths)
            logging.warning(
                "PAD: a training sample spans %d frames (%s) but %d of the dataset's %d episodes are %d frames or "
                "shorter (the shortest %d%s): every sample of those reaches past the episode's end, into padding. "
                "Shorten the horizons (--policy.frame_interval_s / --policy.action_horizon_s, or the frame counts) "
                "or record longer episodes.", span + 1, self.describe_horizons(), short, len(lengths), span, shortest,
                f", {shortest / self.fps:.3g} s" if self.fps else "",
            )

    def _frames_from_seconds(self, keep_horizon: bool = False) -> None:
        if self.frame_interval_s is not None:
            self.frame_interval = _frames(self.frame_interval_s, self.fps)
        if self.action_horizon_s is not None and not keep_horizon:
            self.action_horizon = _frames(self.action_horizon_s, self.fps)

    def _check_horizon(self) -> None:
        self.action_horizon = self.action_horizon or self.n_future_frames * self.frame_interval
        if not self.action_horizon:
            raise ValueError("n_future_frames=0 sets no action chunk: give its length, e.g. --policy.action_horizon=12.")
        if self.pose_target == "action" and self.n_action_steps > self.action_horizon:
            if not self.horizons_in_seconds:
                raise ValueError(
                    f"n_action_steps ({self.n_action_steps}) cannot exceed action_horizon ({self.action_horizon})."
                )
            logging.warning("PAD: at %g fps the action chunk holds %d steps: n_action_steps %d -> %d.",
                            self.fps, self.action_horizon, self.n_action_steps, self.action_horizon)
            self.n_action_steps = self.action_horizon

    def require_frames(self) -> None:
        """Raises, naming the fix, while the horizons in seconds cannot be counted in frames yet."""
        if self.seconds_pending:
            raise ValueError(
                f"frame_interval_s={self.frame_interval_s} / action_horizon_s={self.action_horizon_s} need the "
                "dataset's frame rate, which LeRobot gives the policy only after it asked which frames to load: "
                "keep the latent cache on (--policy.latent_cache=auto, the default), or give --policy.fps=<the "
                "dataset's fps>, or count the horizons in frames (--policy.frame_interval, --policy.action_horizon)."
            )

    # --- LeRobot hooks -------------------------------------------------------------------------------
    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        return DiffuserSchedulerConfig(name=self.scheduler_name, num_warmup_steps=self.scheduler_warmup_steps)

    @property
    def frame_delta_indices(self) -> list[int]:
        """The frames a training sample is made of: the current one and the k future ones, `frame_interval`
        apart. What the offline tools load from a dataset, whether the latent cache is on or not."""
        self.require_frames()
        return [i * self.frame_interval for i in range(self.n_future_frames + 1)]

    @property
    def observation_delta_indices(self) -> list[int] | None:
        # What LeRobot loads of every observation key (image, state, extra): the k+1 frames, or only the
        # current one when the latent cache serves training (the policy then takes the future latents and
        # states from it; decided from the config alone, as LeRobot asks before the policy exists).
        return None if cache_root(self) is not None else self.frame_delta_indices

    @property
    def action_chunk_indices(self) -> list[int] | None:
        """The action rows a training sample's chunk is made of (pose_target="action"): now and the next
        action_horizon - 1. What the offline tools load, whether the latent cache is on or not; None for
        state targets, which need no action sequence."""
        self.require_frames()
        return list(range(self.action_horizon)) if self.pose_target == "action" else None

    @property
    def action_delta_indices(self) -> list[int] | None:
        # With the latent cache on, the policy takes the chunk from the dataset's action column (read
        # once), as it takes the future states: LeRobot 0.4.4's per-sample query of the chunk rows decodes
        # their images too (whole rows), the data workers' bottleneck (docs/model.md, latent cache).
        return None if cache_root(self) is not None else self.action_chunk_indices

    @property
    def reward_delta_indices(self) -> None:
        return None

    @property
    def chunk_size(self) -> int | None:
        """Actions one plan predicts (`action_horizon`; pose_target="state": None, no action chunk), the
        name LeRobot 0.7's chunk runners (lerobot-rollout --inference.type=rtc|remote) read; they execute
        `n_action_steps` of them per plan, or the whole chunk with RTC."""
        return self.action_horizon if self.pose_target == "action" else None

    # --- Features ------------------------------------------------------------------------------------
    @property
    def camera_keys(self) -> list[str]:
        """The `observation.image*` keys PAD sees, the main camera first (validated by `validate_features`)."""
        if self.cameras:
            return list(self.cameras)
        return [self.image_feature] if self.image_feature is not None else self._cameras()

    @property
    def camera_key(self) -> str:
        """The main camera: the extra modality, the pose keypoints and the latent cache's check follow it."""
        cameras = self.camera_keys
        return cameras[0] if cameras else ""

    @property
    def predicted_camera_keys(self) -> list[str]:
        """The cameras whose future is denoised, in `camera_keys` order."""
        return [self.camera_keys[i] for i in self.predicted_camera_indices]

    @property
    def predicted_camera_indices(self) -> tuple[int, ...]:
        """Positions in `camera_keys` of the cameras whose future is denoised."""
        cameras = self.camera_keys
        chosen = cameras if self.predicted_cameras is None else self.predicted_cameras
        return tuple(sorted(cameras.index(key) for key in chosen))

    def _cameras(self) -> list[str]:
        """The RGB cameras among the image features: not the extra modality, never a depth image."""
        return [k for k in self.image_features if k not in (self.extra_feature, DEPTH)]

    @property
    def state_dim(self) -> int:
        return self.input_features[OBS_STATE].shape[0]

    @property
    def action_dim(self) -> int:
        return self.output_features[ACTION].shape[0]

    def validate_features(self) -> None:
        """Checks the features against what PAD needs and fixes `cameras` to the ones it sees, so that a
        checkpoint names them."""
        available = self._cameras()
        fix = "PAD needs an RGB camera (observation.image*), observation.state and action."
        if not available:
            raise ValueError(f"The dataset has no camera image feature. {fix} Features: {self._feature_names()}")
        chosen = self.camera_keys
        if unknown := [key for key in chosen if key not in available]:
            flag = "--policy.cameras" if self.cameras else "--policy.image_feature"
            raise ValueError(f"{flag}: {unknown} not among the dataset's cameras {available}.")
        if len(set(chosen)) != len(chosen):
            raise ValueError(f"--policy.cameras names a camera twice: {chosen}.")
        predicted = self.predicted_cameras
        if predicted is not None and (not predicted or any(k not in chosen for k in predicted)):
            raise ValueError(
                f"--policy.predicted_cameras={predicted} must name one or more of the cameras PAD sees, "
                f"{chosen} (None: all of them)."
            )
        for key in chosen:
            channels = self.input_features[key].shape[0]
            if channels != 3:
                raise ValueError(
                    f"{key} has {channels} channels, PAD's image modality expects RGB (3, H, W). "
                    "Pass a depth or other single-channel image as --policy.extra_feature instead."
                )
        if self.cameras is None and len(chosen) > 2:
            logging.warning(
                "PAD sees all %d cameras of the dataset, %s: %dx the image tokens of one. Choose some with "
                "--policy.cameras='[\"<key>\", ...]' if some are empty or redundant.", len(chosen), chosen, len(chosen),
            )
        self.cameras = chosen
        if self.robot_state_feature is None:
            raise ValueError(f"The dataset has no observation.state feature. {fix} Features: {self._feature_names()}")
        if self.action_feature is None:
            raise ValueError(f"The dataset has no action feature. {fix} Features: {self._feature_names()}")
        if self.extra_feature is not None and self.extra_feature not in self.input_features:
            raise ValueError(
                f"extra_feature {self.extra_feature!r} is not an input feature: {self._feature_names()}."
            )
        self.keep_read_features()

    @property
    def read_feature_keys(self) -> list[str]:
        """The input features PAD reads: its cameras, observation.state and the extra modality, if any."""
        keys = [*self.camera_keys, OBS_STATE]
        return keys + [self.extra_feature] if self.extra_feature is not None else keys

    def keep_read_features(self) -> list[str]:
        """Drops from `input_features` what PAD never reads (e.g. Meta-World's 39-d
        observation.environment_state, a depth image that is no extra modality) and returns the dropped keys.

        A checkpoint declares only the features it needs, so that LeRobot's deployment (lerobot-rollout's and
        lerobot-eval's `validate_checkpoint`, the remote server's feature contract) asks a robot for nothing
        more. Called when the policy is built on a dataset and when an (older) config.json is read."""
        read = set(self.read_feature_keys)
        if not read <= set(self.input_features):  # a camera or the state is missing: validate_features says which
            return []
        dropped = [key for key in self.input_features if key not in read]
        if dropped:
            logging.info("PAD reads %s; not declared as inputs: %s", sorted(read & set(self.input_features)), dropped)
            self.input_features = {key: ft for key, ft in self.input_features.items() if key in read}
        return dropped

    def _feature_names(self) -> list[str]:
        return sorted({**(self.input_features or {}), **(self.output_features or {})})

    @property
    def extra_channels(self) -> int:
        """Channels of the extra modality PAD denoises; our depth is stored as 3 equal channels (LeRobot
        0.4.4 stores no 1-channel image), of which the policy takes one."""
        if self.extra_feature is None:
            return 0
        feature: PolicyFeature = self.input_features[self.extra_feature]
        return 1 if self.extra_feature == DEPTH else feature.shape[0]

    def is_visual(self, key: str) -> bool:
        feature = (self.input_features or {}).get(key)
        return feature is not None and feature.type is FeatureType.VISUAL


def cache_root(config: PadConfig) -> Path | None:
    """The folder of the latent caches, or None when `config.latent_cache` turns the cache off."""
    setting = config.latent_cache
    if setting is None or str(setting).lower() in LATENT_CACHE_OFF:
        return None
    if setting == "auto":
        if os.environ.get(LATENT_CACHE_ENV):
            return Path(os.environ[LATENT_CACHE_ENV]).expanduser()
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        return base / "lerobot_pad" / "latents"
    return Path(setting).expanduser()


def _frames(seconds: float, fps: float) -> int:
    """Seconds -> frames at `fps`, rounded half up, at least 1."""
    return max(1, math.floor(seconds * fps + 0.5))


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"Unknown {name} {value!r}: choose one of {list(choices)} (--policy.{name}=...).")
