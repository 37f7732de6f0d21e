"""ImageNet DiT (facebookresearch/DiT) -> PAD's JointDiT: the paper's initialisation.

Input: the DiT release file (DiT-XL-2-256x256.pt: a bare state dict) or a DiT train.py checkpoint
({"model", "ema", "opt", "args"}: the EMA weights are taken, as DiT's own sample.py does).

    x_embedder.proj (D, C, p, p)   -> image_embed.proj (D, (k+1)*C, p, p)   adapted, see PATCH_INITS
    pos_embed (1, N, D)            -> checked against PAD's fixed table (DiT's 2-D sin-cos layout)
    t_embedder.mlp.0/2             -> t_embed.mlp.0/2                        as they are
    blocks.i.attn.qkv/proj         -> blocks.i.attn.qkv/proj                 as they are
    blocks.i.mlp.fc1/fc2 (timm)    -> blocks.i.mlp.0/2                       as they are
    blocks.i.adaLN_modulation.1    -> blocks.i.adaLN_modulation.1            as they are
    final_layer.adaLN_modulation.1 -> image_head.adaLN_modulation.1          as they are
    final_layer.linear (p*p*2C, D) -> image_head.linear (p*p*k*C, D)         adapted: per patch DiT's
                                      channels are [eps (C), variance (C)] (channel-last, as its
                                      unpatchify 'nhwpqc'); the eps rows are copied for each of the k
                                      future frames (PAD's channel index f*C + c), the variance dropped
    y_embedder.embedding_table     -> dropped (ImageNet class labels)
    text_proj, pose_embed, pose_head, extra_* -> initialised: zero text and robot layers (the paper)

Patch embedding (`patch_init`):
    replicate  (default) the paper's recipe: DiT's kernel in all k+1 slots, divided by k+1. Replicating
               without dividing multiplies the patch activations by k+1 when the k+1 latents agree (a
               still scene, low noise), and the residual stream would carry image content k+1 times
               stronger than the fixed position table DiT was trained with (LayerNorm removes one global
               scale, not that ratio). Divided, k+1 copies of one latent give exactly DiT's tokens.
    noisy_only the authors' code (train_cotrain.py): DiT's kernel unscaled in each of the k noisy slots,
               the clean current slot zero; the current frame then enters only through training.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_pad.convert import PATCH_INITS
from lerobot_pad.convert.common import ConversionError, Report, TensorMap, check_fits
from lerobot_pad.model.dit import JointDiT, JointDiTSpec

BLOCK_RENAMES = {  # DiT / PAD-authors name inside blocks.i -> PAD's
    "attn.qkv": "attn.qkv",
    "attn.proj": "attn.proj",
    "mlp.fc1": "mlp.0",
    "mlp.fc2": "mlp.2",
    "adaLN_modulation.1": "adaLN_modulation.1",
}


def dit_state_dict(obj: object) -> dict[str, Tensor]:
    """The weights of a DiT file: a bare state dict, or the "ema" (else "model") of a train.py checkpoint."""
    if isinstance(obj, dict) and "ema" in obj and isinstance(obj["ema"], dict):
        obj = obj["ema"]
    elif isinstance(obj, dict) and "model" in obj and isinstance(obj["model"], dict):
        obj = obj["model"]
    if not isinstance(obj, dict) or "x_embedder.proj.weight" not in obj:
        keys = sorted(obj)[:5] if isinstance(obj, dict) else type(obj).__name__
        raise ConversionError(f"Not a DiT checkpoint (no x_embedder.proj.weight; found {keys}).")
    return {k: v for k, v in obj.items() if isinstance(v, Tensor)}


@dataclass(frozen=True)
class DitSizes:
    """What a DiT-style state dict says about the network's size."""

    depth: int
    hidden_size: int
    patch_size: int
    in_channels: int  # channels of x_embedder's input
    grid: int | None  # patches per side (from pos_embed), None if absent
    head_channels: int  # channels per patch of final_layer.linear

    @property
    def latent_size(self) -> int | None:
        return None if self.grid is None else self.grid * self.patch_size


def read_sizes(sd: dict[str, Tensor]) -> DitSizes:
    w = sd["x_embedder.proj.weight"]  # (D, C_in, p, p)
    blocks = {int(m.group(1)) for k in sd if (m := re.match(r"blocks\.(\d+)\.", k))}
    pos = sd.get("pos_embed")
    grid = int(round(pos.shape[1] ** 0.5)) if pos is not None else None
    head = sd.get("final_layer.linear.weight")
    p = w.shape[-1]
    return DitSizes(
        depth=len(blocks),
        hidden_size=w.shape[0],
        patch_size=p,
        in_channels=w.shape[1],
        grid=grid,
        head_channels=head.shape[0] // (p * p) if head is not None else 0,
    )


def backbone_pairs(sizes: DitSizes, spec: JointDiTSpec, in_channels: int, why: str) -> list:
    """Shapes the config needs for the file's key tensors (check_fits pairs)."""
    d, p = spec.hidden_size, spec.patch_size
    pairs = [
        ("blocks (count)", (sizes.depth,), (spec.depth,), f"depth {spec.depth}"),
        ("x_embedder.proj.weight", (sizes.hidden_size, sizes.in_channels, sizes.patch_size, sizes.patch_size),
         (d, in_channels, p, p), why),
    ]
    if sizes.grid is not None:
        grid = spec.latent_size // p
        pairs.append(("pos_embed", (1, sizes.grid**2, sizes.hidden_size), (1, grid**2, d),
                      f"latent {spec.latent_size}x{spec.latent_size}, patch_size {p}"))
    return pairs


def check_dit_fits(sizes: DitSizes, spec: JointDiTSpec) -> None:
    c = spec.latent_channels
    why = f"hidden_size {spec.hidden_size}, patch_size {spec.patch_size}, {c}-channel image latents"
    check_fits(backbone_pairs(sizes, spec, c, why))
    if sizes.head_channels not in (c, 2 * c):
        raise ConversionError(
            f"final_layer.linear gives {sizes.head_channels} channels per patch; a DiT over {c}-channel "
            f"latents gives {c} (or {2 * c} with learn_sigma)."
        )


def copy_backbone(tm: TensorMap, depth: int) -> None:
    """Blocks and timestep embedder: the same tensors under DiT's names (shared by DiT and PAD-authors)."""
    for i in range(depth):
        for theirs, ours in BLOCK_RENAMES.items():
            for leaf in ("weight", "bias"):
                tm.copy(f"blocks.{i}.{ours}.{leaf}", f"blocks.{i}.{theirs}.{leaf}")
    for j in (0, 2):
        for leaf in ("weight", "bias"):
            tm.copy(f"t_embed.mlp.{j}.{leaf}", f"t_embedder.mlp.{j}.{leaf}")


def eps_rows(linear: Tensor, patch: int, channels: int, keep: int) -> Tensor:
    """Rows of a per-patch output Linear (p*p*channels, ...) laid out channel-last ('pqc'), keeping the
    first `keep` channels of every patch position: -> (p*p*keep, ...)."""
    rest = linear.shape[1:]
    return linear.reshape(patch * patch, channels, *rest)[:, :keep].reshape(patch * patch * keep, *rest)


def load_dit(model: JointDiT, sd: dict[str, Tensor], patch_init: str = "replicate") -> Report:
    """Fills `model` from a DiT state dict (see the module docstring); returns the report."""
    if patch_init not in PATCH_INITS:
        raise ConversionError(f"Unknown patch_init {patch_init!r}: choose one of {list(PATCH_INITS)}.")
    s = model.spec
    sizes = read_sizes(sd)
    check_dit_fits(sizes, s)
    report = Report()
    tm = TensorMap(model, sd, report)
    k, c, p = s.n_future, s.latent_channels, s.patch_size

    w, b = tm.get("x_embedder.proj.weight"), tm.get("x_embedder.proj.bias")
    if patch_init == "replicate":
        tm.put("image_embed.proj.weight", torch.cat([w] * (k + 1), dim=1) / (k + 1), "x_embedder.proj.weight",
               f"replicated into all k+1={k + 1} slots, divided by {k + 1} (patch_init=replicate)")
    else:
        tm.put("image_embed.proj.weight", torch.cat([w] * k + [torch.zeros_like(w)], dim=1),
               "x_embedder.proj.weight", f"copied into the k={k} noisy slots, clean slot zero (patch_init=noisy_only)")
    tm.put("image_embed.proj.bias", b, "x_embedder.proj.bias")
    tm.check("pos_embed", model.image_embed.pos[0], "2-D sin-cos table")
    copy_backbone(tm, s.depth)

    head_w, head_b = tm.get("final_layer.linear.weight"), tm.get("final_layer.linear.bias")
    sigma = sizes.head_channels == 2 * c
    how = f"eps rows copied for each of the k={k} future frames" + (", learned-variance half dropped" if sigma else "")
    tm.put("image_head.linear.weight", eps_rows(head_w, p, sizes.head_channels, c).reshape(p * p, 1, c, -1)
           .expand(-1, k, -1, -1).reshape(p * p * k * c, -1), "final_layer.linear.weight", how)
    tm.put("image_head.linear.bias", eps_rows(head_b, p, sizes.head_channels, c).reshape(p * p, 1, c)
           .expand(-1, k, -1).reshape(-1), "final_layer.linear.bias", how)
    for leaf in ("weight", "bias"):
        tm.copy(f"image_head.adaLN_modulation.1.{leaf}", f"final_layer.adaLN_modulation.1.{leaf}")
    tm.drop("y_embedder.embedding_table.weight", "ImageNet class labels (PAD conditions on text)")
    tm.apply()
    return report
