#!/usr/bin/env python
"""What the paper-scale PAD (configs/pad_xl2_metaworld_paper.json: DiT-XL/2, SD-VAE latents 32x32x4, CLIP
ViT-B/32 text, k=3) costs to train at batch 256 and to evaluate on LeRobot's MT50 protocol, in FLOPs, memory
and GPU hours, beside the paper's anchor (4 A100 x about 3 days).

Nothing here runs the XL/2 at full size on real weights: the FLOPs are counted twice, analytically from the
token counts and widths of the JointDiT PAD builds for the config (`paper_spec`), and with
torch.utils.flop_counter.FlopCounterMode on a meta-device model (shapes only, no memory, no compute); the
activation memory is measured on the CPU, at the XL width with 1 and 2 blocks and batch 1 and 2, by summing
the bytes autograd saves for the backward (fp32 and under bfloat16 autocast), and extrapolated to 28 blocks
and the batch (exact: the blocks are identical and activations are linear in the batch). GPU hours follow
from an assumed sustained fraction of the bf16 dense peak (A100 312, H100 989 TFLOP/s).

Usage (from the repo root; about 1 minute, one thread):
    OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_paper_scale.py
    ... --mfu 0.3,0.4,0.5 --batch_size 256 --gpus 4 --steps 200000,100000
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402
from common import flop_counter  # noqa: E402

from lerobot_pad.configuration_pad import PadConfig  # noqa: E402
from lerobot_pad.model.dit import IMAGE, POSE, JointDiT, JointDiTSpec, Modality  # noqa: E402

PAPER_CONFIG = Path(__file__).parents[1] / "configs" / "pad_xl2_metaworld_paper.json"
# The frozen encoders' shapes the real loaders give: stabilityai/sd-vae-ft-mse (4 levels: x8 down, 4 latent
# channels) and openai/clip-vit-base-patch32 (projection_dim 512); Meta-World's observation.state is 4-d.
SD_VAE_DOWNSAMPLING, SD_VAE_CHANNELS, CLIP_B32_DIM, METAWORLD_STATE_DIM = 8, 4, 512, 4
PEAK_BF16_TFLOPS = {"A100": 312.0, "H100": 989.0}  # dense bf16 tensor-core peaks (A100 SXM/PCIe, H100 SXM)
GPU_MEMORY_GB = {"A100": 80.0, "H100": 80.0}
# The paper (FACTS.md): 200k steps of BridgeData-v2 pretraining, then 100k per robot domain, batch 256, on
# 4 A100s for about 3 days (assumed here to cover both stages).
PAPER_STEPS = (200_000, 100_000)
PAPER_GPUS, PAPER_DAYS = 4, 3.0


def paper_policy_config(*overrides: str) -> PadConfig:
    """The policy of configs/pad_xl2_metaworld_paper.json, parsed as lerobot-train parses it."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    with draccus.config_type("json"):
        cfg = draccus.parse(TrainPipelineConfig, str(PAPER_CONFIG), args=["--dataset.repo_id=local/x", *overrides])
    return cfg.policy


def paper_spec(config: PadConfig, latent_channels: int = SD_VAE_CHANNELS, latent_size: int | None = None,
               text_dim: int = CLIP_B32_DIM, state_dim: int = METAWORLD_STATE_DIM, action_dim: int = 4,
               cameras: int = 1) -> JointDiTSpec:
    """The JointDiTSpec PadPolicy builds for `config` with these encoder shapes (latent_size None: the
    SD-VAE's image_size / 8). tests/test_paper_scale.py checks it equals PadPolicy(config).spec."""
    latent_size = latent_size or config.image_size // SD_VAE_DOWNSAMPLING
    horizon = config.action_horizon or config.n_future_frames * config.frame_interval
    pose_shape = (horizon, action_dim) if config.pose_target == "action" else (config.n_future_frames, state_dim)
    extra_channels = (1 if config.extra_feature == "observation.depth" else 3) if config.extra_feature else 0
    return JointDiTSpec(
        depth=config.depth, hidden_size=config.hidden_size, num_heads=config.num_heads, mlp_ratio=config.mlp_ratio,
        n_future=config.n_future_frames, latent_channels=latent_channels, latent_size=latent_size,
        patch_size=config.patch_size, pose_current_dim=state_dim, pose_target_dim=pose_shape[0] * pose_shape[1],
        text_dim=text_dim, extra_channels=extra_channels, extra_size=config.extra_size,
        extra_patch_size=config.extra_patch_size,
        image_attends_to_other_modalities=config.image_attends_to_other_modalities,
        pose_timestep=config.noise_levels == "independent", timestep_conditioning=config.timestep_conditioning,
        pose_embedding=config.pose_embedding, position_layout=config.position_layout,
        pose_keypoints=config.pose_keypoints, cameras=cameras,
        predicted_cameras=None if config.predicted_cameras is None else config.predicted_camera_indices,
    )


@dataclass(frozen=True)
class ForwardFlops:
    """One sample's forward FLOPs (2 per multiply-add), by part: matmuls and convolutions only."""

    block_linears: float  # qkv, attention projection, MLP, over every token, all blocks
    attention: float  # QK^T and attention x V, all blocks
    conditioning: float  # adaLN modulations (per sample, not per token), timestep MLP, text projection
    embed_and_heads: float  # patch embedding, pose token, output heads

    @property
    def total(self) -> float:
        return self.block_linears + self.attention + self.conditioning + self.embed_and_heads


def analytic_forward_flops(s: JointDiTSpec) -> ForwardFlops:
    """JointDiT.forward of one sample, from its token counts and widths (no extra modality, no keypoints)."""
    if s.extra_channels or s.pose_keypoints or s.pose_timestep:
        raise ValueError("analytic_forward_flops covers the paper's model: no extra modality, keypoints or pose timestep.")
    d, n_tok, hidden_mlp = s.hidden_size, s.num_tokens, int(s.hidden_size * s.mlp_ratio)
    n_img, p2 = s.image_tokens, s.patch_size**2
    block_linears = s.depth * 2 * n_tok * (3 * d * d + d * d + 2 * d * hidden_mlp)
    attention = s.depth * 2 * 2 * n_tok * n_tok * d  # QK^T and AV: L x L x D each, summed over the heads
    conditioning = s.depth * 2 * d * 6 * d + 2 * (256 * d + d * d) + 2 * s.text_dim * d + 2 * 2 * d * 2 * d
    pose_in = s.pose_target_dim + s.pose_current_dim
    pose_embed = 2 * pose_in * d + (2 * d * d if s.pose_embedding == "mlp" else 0)
    patch_embed = 2 * n_img * (s.n_future + 1) * s.latent_channels * p2 * d
    heads = 2 * n_img * d * p2 * s.n_future * s.latent_channels + 2 * d * s.pose_target_dim
    return ForwardFlops(block_linears, attention, conditioning, pose_embed + patch_embed + heads)


def bundle(spec: JointDiTSpec, batch: int, device: str | torch.device = "meta") -> tuple[dict, torch.Tensor, torch.Tensor]:
    """A denoiser input of `batch` samples (random values; on the meta device only shapes)."""
    h, w = spec.latent_size, spec.cameras * spec.latent_size
    x = {
        IMAGE: Modality(torch.randn(batch, spec.n_future * spec.latent_channels, h, w, device=device),
                        torch.randn(batch, spec.latent_channels, h, w, device=device), torch.ones(batch, device=device)),
        POSE: Modality(torch.randn(batch, spec.pose_target_dim, device=device),
                       torch.randn(batch, spec.pose_current_dim, device=device), torch.ones(batch, device=device)),
    }
    t = torch.randint(0, 1000, (batch,), device=device)
    return x, t, torch.randn(batch, spec.text_dim, device=device)


def counted_flops(spec: JointDiTSpec, batch: int = 2) -> tuple[float, float, int]:
    """(forward, forward + backward) FLOPs per sample with FlopCounterMode on the meta device, and the
    parameter count."""
    with torch.device("meta"):
        model = JointDiT(spec)
    x, t, text = bundle(spec, batch)
    with flop_counter() as forward:
        model(x, t, text)
    with flop_counter() as step:
        out = model(x, t, text)
        (out[IMAGE].sum() + out[POSE].sum()).backward()
    return forward.get_total_flops() / batch, step.get_total_flops() / batch, sum(p.numel() for p in model.parameters())


def saved_bytes(spec: JointDiTSpec, batch: int, bf16: bool) -> tuple[int, int]:
    """(bytes autograd saves for the backward in one forward on the CPU, of which attention matrices
    (..., L, L)): each storage counted once, parameters themselves not (their bf16 copies under autocast are)."""
    torch.manual_seed(0)
    model = JointDiT(spec)
    params = {p.untyped_storage().data_ptr() for p in model.parameters()}
    seen: dict[int, int] = {}
    attention = 0

    def pack(t: torch.Tensor) -> torch.Tensor:
        nonlocal attention
        storage = t.untyped_storage()
        ptr = storage.data_ptr()
        if ptr not in params and ptr not in seen:
            seen[ptr] = storage.nbytes()
            if t.ndim >= 2 and t.shape[-1] == t.shape[-2] == spec.num_tokens:
                attention += storage.nbytes()
        return t

    x, t, text = bundle(spec, batch, "cpu")
    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t), \
            torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        out = model(x, t, text)
    del out
    return sum(seen.values()), attention


@dataclass(frozen=True)
class ActivationModel:
    """Saved-for-backward bytes = batch x (per_sample_fixed + depth x per_sample_block) + per_batch_block x depth
    + per_batch_fixed (the bf16 weight copies autocast keeps for the backward are batch-independent)."""

    per_sample_fixed: float
    per_sample_block: float
    per_batch_fixed: float
    per_batch_block: float
    attention_per_sample_block: float

    def bytes(self, depth: int, batch: int) -> float:
        return (batch * (self.per_sample_fixed + depth * self.per_sample_block)
                + self.per_batch_fixed + depth * self.per_batch_block)


def measure_activations(spec: JointDiTSpec, bf16: bool) -> ActivationModel:
    """Saved bytes at depth 1 and 2, batch 1 and 2 (the full width and token count), solved for the model."""
    m = {(d, b): saved_bytes(replace(spec, depth=d), b, bf16) for d in (1, 2) for b in (1, 2)}
    per_sample = {d: m[(d, 2)][0] - m[(d, 1)][0] for d in (1, 2)}
    per_batch = {d: m[(d, 1)][0] - per_sample[d] for d in (1, 2)}
    attention = (m[(2, 2)][1] - m[(2, 1)][1]) - (m[(1, 2)][1] - m[(1, 1)][1])
    return ActivationModel(per_sample[1] - (per_sample[2] - per_sample[1]), per_sample[2] - per_sample[1],
                           per_batch[1] - (per_batch[2] - per_batch[1]), per_batch[2] - per_batch[1], attention)


def vae_encoder_flops(image_size: int) -> float:
    """FLOPs of the SD-VAE (stabilityai/sd-vae-ft-mse's architecture) encoding one image, on the meta device."""
    from diffusers import AutoencoderKL

    with torch.device("meta"):
        vae = AutoencoderKL(block_out_channels=(128, 256, 512, 512), down_block_types=("DownEncoderBlock2D",) * 4,
                            up_block_types=("UpDecoderBlock2D",) * 4, latent_channels=4, layers_per_block=2)
        image = torch.randn(1, 3, image_size, image_size)
    with flop_counter() as counter, torch.no_grad():
        vae.encode(image)
    return float(counter.get_total_flops())


def gpu_hours(total_flops: float, gpu: str, mfu: float) -> float:
    return total_flops / (PEAK_BF16_TFLOPS[gpu] * 1e12 * mfu) / 3600


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch_size", type=int, default=256, help="global batch of a training step (the paper: 256)")
    p.add_argument("--gpus", type=int, default=4, help="data-parallel GPUs sharing the batch (the paper: 4)")
    p.add_argument("--steps", default=",".join(map(str, PAPER_STEPS)),
                   help="optimiser steps of each stage, comma-separated (the paper: 200k pretraining, 100k adaptation)")
    p.add_argument("--mfu", default="0.4,0.5", help="assumed sustained fractions of the bf16 peak, comma-separated")
    p.add_argument("--skip_memory", action="store_true", help="skip the CPU activation measurement (about 30 s)")
    args = p.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    steps = [int(s) for s in args.steps.split(",")]
    mfus = [float(m) for m in args.mfu.split(",")]

    config = paper_policy_config()
    spec = paper_spec(config)
    analytic = analytic_forward_flops(spec)
    forward, train, n_params = counted_flops(spec)
    print(f"PAD {config.model_size} as configs/pad_xl2_metaworld_paper.json builds it: depth {spec.depth}, width "
          f"{spec.hidden_size}, {spec.num_heads} heads, {spec.num_tokens} tokens ({spec.image_tokens} image + 1 pose), "
          f"{n_params / 1e6:.1f}M parameters")
    print("\n## FLOPs per sample (2 per multiply-add)")
    print("| part | analytic GFLOP |\n| --- | --- |")
    for name in ("block_linears", "attention", "conditioning", "embed_and_heads"):
        print(f"| {name} | {getattr(analytic, name) / 1e9:.2f} |")
    print(f"| forward, analytic | {analytic.total / 1e9:.2f} |")
    print(f"| forward, FlopCounterMode (meta device) | {forward / 1e9:.2f} (analytic / counted = {analytic.total / forward:.4f}) |")
    print(f"| training step (forward + backward), FlopCounterMode | {train / 1e9:.2f} ({train / forward:.3f} x forward) |")
    step_flops = train * args.batch_size
    print(f"\nOne training step at batch {args.batch_size}: {step_flops / 1e12:.1f} TFLOP of DiT (latent cache on; "
          "AdamW and the cached CLIP embeddings are negligible).")
    vae = vae_encoder_flops(config.image_size)
    frames = config.n_future_frames + 1
    print(f"SD-VAE encoder, one {config.image_size}x{config.image_size} frame: {vae / 1e9:.1f} GFLOP; with "
          f"--policy.latent_cache=off every sample encodes its {frames} frames: +{frames * vae * args.batch_size / 1e12:.1f} "
          "TFLOP per step (forward only).")

    total_steps = sum(steps)
    total = step_flops * total_steps
    print(f"\n## GPU hours for {' + '.join(f'{s // 1000}k' for s in steps)} = {total_steps // 1000}k steps at batch "
          f"{args.batch_size} ({total / 1e18:.1f} EFLOP)")
    anchor_hours = PAPER_GPUS * PAPER_DAYS * 24
    print(f"Anchor: the paper's {PAPER_GPUS} A100 x about {PAPER_DAYS:g} days = {anchor_hours:.0f} A100-hours "
          f"(implied sustained fraction of the A100's bf16 peak: "
          f"{total / (anchor_hours * 3600 * PEAK_BF16_TFLOPS['A100'] * 1e12):.1%}; "
          f"{(total + frames * vae * args.batch_size * total_steps) / (anchor_hours * 3600 * PEAK_BF16_TFLOPS['A100'] * 1e12):.1%} "
          "if every step had encoded its frames with the SD-VAE).")
    print(f"| GPU | assumed sustained | TFLOP/s per GPU | GPU-hours | days on {args.gpus} GPUs | anchor / this |")
    print("| --- | --- | --- | --- | --- | --- |")
    for gpu in ("A100", "H100"):
        for mfu in mfus:
            hours = gpu_hours(total, gpu, mfu)
            print(f"| {gpu} | {mfu:.0%} of {PEAK_BF16_TFLOPS[gpu]:g} | {PEAK_BF16_TFLOPS[gpu] * mfu:.0f} | {hours:.0f} "
                  f"| {hours / args.gpus / 24:.2f} | {anchor_hours / hours:.2f} |")
    for i, s in enumerate(steps):
        print(f"stage {i + 1} ({s // 1000}k steps): {gpu_hours(step_flops * s, 'A100', mfus[0]):.0f} A100-hours at "
              f"{mfus[0]:.0%}, {gpu_hours(step_flops * s, 'H100', mfus[0]):.0f} H100-hours at {mfus[0]:.0%}")

    replans = config.controller_max_replans or 20
    plan = config.num_inference_steps * forward
    episodes = 50 * 10
    print(f"\n## LeRobot's MT50 protocol (50 tasks x 10 episodes), at most {replans} replans of "
          f"{config.num_inference_steps} DDIM steps per episode")
    print(f"One replan: {plan / 1e12:.2f} TFLOP; the 500 episodes at most {episodes * replans * plan / 1e15:.0f} PFLOP "
          f"= {gpu_hours(episodes * replans * plan, 'A100', mfus[0]):.2f} A100-hours at {mfus[0]:.0%} "
          "(batch-1 denoising runs far below that fraction: count several times more; rendering not included).")

    print("\n## Memory per GPU (bytes of the training state; activations measured on the CPU, see the docstring)")
    weights = n_params * 4
    state = {"parameters (fp32)": weights, "gradients (fp32)": weights, "AdamW moments (2 x fp32)": 2 * weights}
    if config.ema_decay > 0:
        state["EMA copy (fp32)"] = weights
    for name, b in state.items():
        print(f"{name}: {b / 1e9:.2f} GB")
    fixed = sum(state.values())
    print(f"model + optimiser state: {fixed / 1e9:.2f} GB (DDP adds its gradient buckets, about {weights / 1e9:.1f} GB)")
    if args.skip_memory:
        return
    per_gpu = args.batch_size // args.gpus
    print(f"| precision | saved per sample per block | of it (..., L, L) | per sample, all {spec.depth} blocks "
          f"| batch-independent | activations at batch {per_gpu} | at batch {args.batch_size} "
          f"| per GPU at {per_gpu} (+ state, DDP buckets) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for bf16 in (False, True):
        act = measure_activations(spec, bf16)
        per_sample = act.per_sample_fixed + spec.depth * act.per_sample_block
        per_gpu_total = act.bytes(spec.depth, per_gpu) + fixed + weights
        print(f"| {'bf16 autocast' if bf16 else 'fp32'} | {act.per_sample_block / 1e6:.1f} MB | "
              f"{act.attention_per_sample_block / 1e6:.2f} MB | {per_sample / 1e6:.0f} MB | "
              f"{(act.per_batch_fixed + spec.depth * act.per_batch_block) / 1e9:.2f} GB | "
              f"{act.bytes(spec.depth, per_gpu) / 1e9:.1f} GB | {act.bytes(spec.depth, args.batch_size) / 1e9:.1f} GB "
              f"| {per_gpu_total / 1e9:.1f} GB |")
    print(f"(an {GPU_MEMORY_GB['A100']:g} GB A100 or H100 holds a row whose last column is below about "
          f"{GPU_MEMORY_GB['A100'] * 0.9:.0f} GB; otherwise lower --batch_size per GPU and raise the GPU count. The "
          "CPU's SDPA kernel saves no attention probabilities, as a GPU's fused kernels; the PyTorch allocator's "
          "fragmentation and the data loader's pinned batches come on top)")


if __name__ == "__main__":
    sys.exit(main())
