"""Frozen image encoders: images in [0, 1] <-> the latents the DiT denoises.

    pixels : the image resized to `size` and mapped to [-1, 1] is its own latent (the paper's depth path)
    sd-vae : a diffusers AutoencoderKL (the paper: stabilityai/sd-vae-ft-mse), latents scaled by its
             scaling factor; a 256x256 image gives a 32x32x4 latent
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_pad.model.errors import first_line


def resize(images: Tensor, size: int) -> Tensor:
    """(N, C, H, W) -> (N, C, size, size), antialiased; any camera resolution works."""
    if images.shape[-2:] == (size, size):
        return images
    return F.interpolate(images, size=(size, size), mode="bilinear", antialias=True, align_corners=False)


def side_by_side(frames: list[Tensor], size: int) -> Tensor:
    """Cameras' frames (..., C, H_i, W_i) each resized to size x size and laid side by side along the width:
    (..., C, size, N*size), the layout of the image modality of several cameras."""
    squares = [resize(f.flatten(0, -4), size).view(*f.shape[:-2], size, size) for f in frames]
    return torch.cat(squares, dim=-1)


def full_precision(like: Tensor) -> torch.autocast:
    """Autocast off on `like`'s device: a frozen encoder's output does not depend on the caller's mixed
    precision (lerobot-eval --policy.use_amp=true, accelerate's bf16), so the latent of a frame at execution
    is the one the latent cache stored for training, which is built in float32."""
    return torch.autocast(like.device.type, enabled=False)


class PixelEncoder(nn.Module):
    """No weights: latent = resized image in [-1, 1]."""

    def __init__(self, channels: int, size: int):
        super().__init__()
        self.latent_channels = channels
        self.latent_size = size
        self.size = size

    @torch.no_grad()
    def encode(self, images: Tensor) -> Tensor:  # (N, C, H, W) in [0, 1] -> (N, C, size, size)
        return resize(images, self.size) * 2 - 1

    @torch.no_grad()
    def decode(self, latents: Tensor) -> Tensor:  # -> (N, C, size, size) in [0, 1]
        return ((latents + 1) / 2).clamp(0, 1)


class VaeEncoder(nn.Module):
    """A frozen diffusers AutoencoderKL."""

    def __init__(self, vae: nn.Module, size: int):
        super().__init__()
        self.vae = vae.eval().requires_grad_(False)
        self.size = size
        factor = 2 ** (len(vae.config.block_out_channels) - 1)
        if size % factor:
            raise ValueError(f"image_size {size} must be a multiple of the VAE's downsampling factor {factor}.")
        self.latent_channels = vae.config.latent_channels
        self.latent_size = size // factor
        self.scaling_factor = float(vae.config.scaling_factor)

    @torch.no_grad()
    def encode(self, images: Tensor) -> Tensor:  # (N, 3, H, W) in [0, 1] -> (N, 4, size/8, size/8) float32
        x = resize(images, self.size) * 2 - 1
        with full_precision(x):
            return self.vae.encode(x.float()).latent_dist.mode().float() * self.scaling_factor

    @torch.no_grad()
    def decode(self, latents: Tensor) -> Tensor:  # -> (N, 3, size, size) in [0, 1], float32
        with full_precision(latents):
            x = self.vae.decode(latents.float() / self.scaling_factor).sample.float()
        return ((x + 1) / 2).clamp(0, 1)


def load_image_encoder(kind: str, vae_id: str, size: int) -> PixelEncoder | VaeEncoder:
    """Builds the RGB encoder named by the config; a VAE that cannot be loaded stops with the fix."""
    if kind == "pixels":
        return PixelEncoder(3, size)
    from diffusers import AutoencoderKL

    try:
        vae = AutoencoderKL.from_pretrained(vae_id)
    except Exception as e:  # noqa: BLE001 - diffusers raises many kinds; all mean "cannot load"
        raise RuntimeError(
            f"Could not load the SD-VAE {vae_id!r} ({first_line(e)}). Without Hub access, download it "
            "where you have network (e.g. `huggingface-cli download stabilityai/sd-vae-ft-mse`) and pass its "
            "local folder with --policy.vae=<dir>, or use --policy.image_encoder=pixels, which needs no weights."
        ) from e
    return VaeEncoder(vae, size)
