"""The joint Diffusion Transformer of PAD.

One DiT with adaLN-Zero blocks denoises three modalities at once:
    image  : k noisy future latents + the clean current latent, stacked on channels, patchified; with
             several cameras their latents sit side by side along the width (B, C, h, N*h), each camera
             patchified on its own with the same position table and told apart by a learned camera
             embedding; a camera can be conditioning only (its future is neither fed nor learned)
    pose   : k noisy future poses (or an action chunk) + the current pose [+ keypoints of the current
             frame] -> MLP (or the authors' Linear) -> ONE token
    extra  : (optional, e.g. depth) same layout as the image, its own patchifier
The conditioning vector of every block is timestep embedding + projected text embedding. With independent
noise levels (`pose_timestep`) each token group is modulated by its own level: the image and extra tokens
by the observations' timestep, the pose token by the pose's ("per_modality"; "summed", of checkpoints
written before it, adds both levels into one vector for every token). Tokens of a modality a sample lacks
are padded: nobody attends to them and their predictions are discarded.

The network takes one bundle, {modality name: Modality(noisy, current, present)}, and returns the
per-modality estimate (noise or clean sample) shaped like each noisy input. The module knows tensors
and masks only, no LeRobot batches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

IMAGE, POSE, EXTRA = "image", "pose", "extra"  # the modality names of a bundle
CAMERAS = "cameras"  # the presence bundle's (B, N) camera presence, beside each modality's (B,)


@dataclass
class Modality:
    """One modality of a denoiser input: what is denoised, what it is conditioned on, who has it."""

    noisy: Tensor  # image (B, k*C, h, N*h) for N cameras side by side; extra (B, k*Ce, he, we); pose (B, pose_target_dim)
    current: Tensor  # image (B, C, h, N*h); extra (B, Ce, he, we); pose (B, pose_current_dim)
    present: Tensor  # (B,) float, 1 = the sample has this modality, 0 = padded (masked, no loss)
    cameras: Tensor | None = None  # image only: (B, N) float, 1 = the sample has this camera (None: all)


@dataclass(frozen=True)
class JointDiTSpec:
    """Shapes the DiT is built for (see PadConfig for their meaning)."""

    depth: int
    hidden_size: int
    num_heads: int
    mlp_ratio: float
    n_future: int  # k
    latent_channels: int  # C of one image latent
    latent_size: int  # side of the image latent
    patch_size: int
    pose_current_dim: int  # size of the current pose
    pose_target_dim: int  # flattened size of the future poses / action chunk
    text_dim: int
    extra_channels: int = 0  # 0: no extra modality
    extra_size: int = 32
    extra_patch_size: int = 8
    image_attends_to_other_modalities: bool = False
    pose_timestep: bool = False  # a second timestep embedding: the pose's own noise level (independent)
    timestep_conditioning: str = "per_modality"  # with pose_timestep: "per_modality" or "summed" (see above)
    pose_embedding: str = "mlp"  # "mlp" (Linear-SiLU-Linear) or "linear" (the authors': Linear + 1-D sin-cos)
    position_layout: str = "dit"  # of the fixed 2-D sin-cos table, see sincos_2d
    pose_keypoints: int = 0  # spatial-softmax keypoints of the current frame in the pose token's input (0: none)
    cameras: int = 1  # N, cameras side by side in the image modality
    predicted_cameras: tuple[int, ...] | None = None  # the cameras whose future is denoised (None: all)

    @property
    def camera_tokens(self) -> int:
        return (self.latent_size // self.patch_size) ** 2

    @property
    def image_tokens(self) -> int:
        return self.cameras * self.camera_tokens

    @property
    def predicted(self) -> tuple[int, ...]:
        return tuple(range(self.cameras)) if self.predicted_cameras is None else tuple(self.predicted_cameras)

    @property
    def extra_tokens(self) -> int:
        return (self.extra_size // self.extra_patch_size) ** 2 if self.extra_channels else 0

    @property
    def num_tokens(self) -> int:
        return self.image_tokens + 1 + self.extra_tokens


TIMESTEP_CONDITIONINGS = ("per_modality", "summed")


Segments = tuple[tuple[int, int, int], ...]  # (first token, end, group): contiguous token groups


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


def modulate_groups(x: Tensor, shift: Tensor, scale: Tensor, segments: Segments | None) -> Tensor:
    """x (B, L, D) modulated by one (shift, scale) per token group: (B, D) for every token (segments None)
    or (B, G, D) with `segments` saying which tokens are in which group."""
    if segments is None:
        return modulate(x, shift, scale)
    return torch.cat([modulate(x[:, a:b], shift[:, g], scale[:, g]) for a, b, g in segments], dim=1)


def gate_groups(gate: Tensor, x: Tensor, segments: Segments | None) -> Tensor:
    """x (B, L, D) times one gate (B, D) for every token, or per token group (B, G, D)."""
    if segments is None:
        return gate.unsqueeze(1) * x
    return torch.cat([gate[:, g].unsqueeze(1) * x[:, a:b] for a, b, g in segments], dim=1)


class TimestepEmbedder(nn.Module):
    """Sinusoidal embedding of the diffusion step followed by a two-layer MLP (as DiT)."""

    def __init__(self, hidden_size: int, frequency_size: int = 256):
        super().__init__()
        self.frequency_size = frequency_size
        self.mlp = nn.Sequential(
            nn.Linear(frequency_size, hidden_size), nn.SiLU(), nn.Linear(hidden_size, hidden_size)
        )

    def forward(self, t: Tensor) -> Tensor:  # (B,) -> (B, D)
        half = self.frequency_size // 2
        freqs = torch.exp(-math.log(10_000) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
        args = t.float()[:, None] * freqs[None]
        return self.mlp(torch.cat([torch.cos(args), torch.sin(args)], dim=-1))


class PatchEmbed(nn.Module):
    """(B, C, H, W) -> (B, (H/p)*(W/p), D) plus a fixed position embedding `pos` ((H/p)*(W/p), D)."""

    def __init__(self, channels: int, patch: int, hidden_size: int, pos: Tensor):
        super().__init__()
        self.proj = nn.Conv2d(channels, hidden_size, kernel_size=patch, stride=patch)
        self.register_buffer("pos", pos[None], persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2) + self.pos


def sincos_1d(dim: int, positions: Tensor) -> Tensor:
    """Fixed 1-D sin-cos embedding (MAE / DiT): positions (M,) -> (M, dim), [sin(p*w_i), cos(p*w_i)] with
    w_i = 10000^(-i/(dim/2)), i < dim/2."""
    omega = 1.0 / 10_000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim / 2))
    out = positions.double().reshape(-1, 1) * omega[None]
    return torch.cat([torch.sin(out), torch.cos(out)], dim=1)


POSITION_LAYOUTS = ("dit", "rows_first")


def sincos_2d(dim: int, grid: int, layout: str = "dit") -> Tensor:
    """Fixed 2-D sin-cos position embedding of a grid x grid patch map: (grid*grid, dim), tokens row-major.

    "dit": DiT's layout (its get_2d_sincos_pos_embed): the first dim/2 features encode the column index,
    the last dim/2 the row index, so DiT and PAD-authors weights see the positions they were trained with.
    "rows_first": the halves swapped, the table of lerobot-pad 0.1 checkpoints."""
    if dim % 4:
        raise ValueError(f"hidden_size ({dim}) must be a multiple of 4 for the 2-D sin-cos position table.")
    if layout not in POSITION_LAYOUTS:
        raise ValueError(f"Unknown position layout {layout!r}: choose one of {list(POSITION_LAYOUTS)}.")
    rows, cols = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")
    halves = [sincos_1d(dim // 2, cols), sincos_1d(dim // 2, rows)]
    return torch.cat(halves if layout == "dit" else halves[::-1], dim=1).float()


def aligned_positions(table: Tensor, grid: int, coarse: int) -> Tensor:
    """Rows of a grid x grid position table for a coarser coarse x coarse patch map of the same picture:
    each coarse patch takes the position of the fine cell at its top-left corner, so an extra-modality
    (depth) patch and the image patches it covers share positions (the authors subsample the image table
    the same way). table (grid*grid, D) -> (coarse*coarse, D)."""
    cells = torch.arange(coarse) * grid // coarse
    return table.view(grid, grid, -1)[cells][:, cells].reshape(coarse * coarse, -1)


class Attention(nn.Module):
    def __init__(self, hidden_size: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(hidden_size, 3 * hidden_size)
        self.proj = nn.Linear(hidden_size, hidden_size)

    def forward(self, x: Tensor, mask: Tensor | None) -> Tensor:  # x (B, L, D), mask (B, 1, L, L) bool
        b, n, d = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.num_heads, d // self.num_heads).permute(2, 0, 3, 1, 4)
        x = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(x.transpose(1, 2).reshape(b, n, d))


class DiTBlock(nn.Module):
    """Transformer block with adaLN-Zero conditioning."""

    def __init__(self, hidden_size: int, num_heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(hidden_size, num_heads)
        self.norm2 = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        hidden_mlp = int(hidden_size * mlp_ratio)
        self.mlp = nn.Sequential(
            nn.Linear(hidden_size, hidden_mlp), nn.GELU(approximate="tanh"), nn.Linear(hidden_mlp, hidden_size)
        )
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden_size, 6 * hidden_size))  # noqa: N815

    def forward(self, x: Tensor, c: Tensor, mask: Tensor | None, segments: Segments | None = None) -> Tensor:
        """x (B, L, D); c (B, D), or (B, G, D) per token group with `segments`; mask (B, 1, L, L)."""
        shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = self.adaLN_modulation(c).chunk(6, dim=-1)
        attended = self.attn(modulate_groups(self.norm1(x), shift_msa, scale_msa, segments), mask)
        x = x + gate_groups(gate_msa, attended, segments)
        return x + gate_groups(gate_mlp, self.mlp(modulate_groups(self.norm2(x), shift_mlp, scale_mlp, segments)), segments)


class FinalLayer(nn.Module):
    """adaLN head mapping tokens back to one modality's values."""

    def __init__(self, hidden_size: int, out_size: int):
        super().__init__()
        self.norm = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(hidden_size, out_size)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden_size, 2 * hidden_size))  # noqa: N815

    def forward(self, x: Tensor, c: Tensor) -> Tensor:  # c (B, D): the conditioning of these tokens
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=1)
        return self.linear(modulate(self.norm(x), shift, scale))


class PoseLinearEmbed(nn.Linear):
    """The authors' pose token: one Linear over [noisy future poses, current pose] plus the fixed 1-D
    sin-cos embedding of token position 0 (their only pose token), i.e. [0]*D/2 + [1]*D/2."""

    def __init__(self, in_size: int, hidden_size: int):
        super().__init__(in_size, hidden_size)
        self.register_buffer("pos", sincos_1d(hidden_size, torch.zeros(1)).float()[0], persistent=False)

    def forward(self, x: Tensor) -> Tensor:  # (B, in_size) -> (B, D)
        return super().forward(x) + self.pos


class CurrentFrameKeypoints(nn.Module):
    """Where things are in the current frame, for the pose token: two 3x3 convolutions, then LeRobot's
    SpatialSoftmax (the diffusion policy's keypoints): the expected (x, y) in [-1, 1] of each of
    `num_keypoints` learned feature maps. (B, C, H, W) -> (B, 2 * num_keypoints)."""

    def __init__(self, channels: int, size: int, num_keypoints: int, width: int = 32):
        # Imported here, not at the top: importing LeRobot's diffusion policy logs through the root logger at
        # import time, which configures it at WARNING before our command-line tools set INFO.
        from lerobot.policies.diffusion.modeling_diffusion import SpatialSoftmax

        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(channels, width, 3, padding=1), nn.SiLU(), nn.Conv2d(width, width, 3, padding=1), nn.SiLU()
        )
        self.softmax = SpatialSoftmax((width, size, size), num_kp=num_keypoints)

    def forward(self, frame: Tensor) -> Tensor:
        return self.softmax(self.features(frame)).flatten(1)


def unpatchify(x: Tensor, channels: int, patch: int) -> Tensor:
    """(B, (H/p)*(W/p), p*p*C) -> (B, C, H, W)."""
    b, n, _ = x.shape
    g = int(math.isqrt(n))
    x = x.reshape(b, g, g, patch, patch, channels)
    return torch.einsum("bhwpqc->bchpwq", x).reshape(b, channels, g * patch, g * patch)


def camera_columns(per_camera: Tensor, width: int) -> Tensor:
    """(B, N) values per camera -> (B, 1, 1, width): each camera's value over its columns of the image
    modality, whose N cameras sit side by side along the width."""
    return per_camera.repeat_interleave(width // per_camera.shape[1], dim=1)[:, None, None, :]


def image_loss_mask(spec: JointDiTSpec, cameras: Tensor | None, like: Tensor) -> Tensor | None:
    """Which elements of an image estimate `like` (B, k*C, h, N*h) have a loss: those of the predicted
    cameras a sample has (`cameras` (B, N), None: all), as (B, 1, 1, N*h) float; None when every one has."""
    if cameras is None and len(spec.predicted) == spec.cameras:
        return None
    keep = torch.zeros(spec.cameras, device=like.device, dtype=like.dtype)
    keep[list(spec.predicted)] = 1
    per_camera = keep[None] if cameras is None else cameras.to(like.dtype) * keep[None]  # (B or 1, N)
    return camera_columns(per_camera.expand(like.shape[0], -1), like.shape[-1])


class JointDiT(nn.Module):
    """Denoiser of image latents, poses and an optional extra modality in one token sequence."""

    def __init__(self, spec: JointDiTSpec):
        super().__init__()
        self.spec = spec
        s = spec
        d = s.hidden_size
        grid = s.latent_size // s.patch_size
        image_pos = sincos_2d(d, grid, s.position_layout)
        self.image_embed = PatchEmbed((s.n_future + 1) * s.latent_channels, s.patch_size, d, image_pos)
        if s.cameras > 1:  # which camera a token shows (one camera: none, as the paper and DiT)
            self.camera_embed = nn.Parameter(torch.zeros(s.cameras, d))
        pose_in = s.pose_target_dim + s.pose_current_dim + 2 * s.pose_keypoints
        if s.pose_keypoints:
            self.keypoints = CurrentFrameKeypoints(s.latent_channels, s.latent_size, s.pose_keypoints)
        if s.pose_embedding == "linear":
            self.pose_embed = PoseLinearEmbed(pose_in, d)
        else:
            self.pose_embed = nn.Sequential(nn.Linear(pose_in, d), nn.SiLU(), nn.Linear(d, d))
        self.t_embed = TimestepEmbedder(d)
        if s.pose_timestep:
            self.pose_t_embed = TimestepEmbedder(d)
        self.text_proj = nn.Linear(s.text_dim, d)
        self.blocks = nn.ModuleList([DiTBlock(d, s.num_heads, s.mlp_ratio) for _ in range(s.depth)])
        self.image_head = FinalLayer(d, s.patch_size**2 * s.n_future * s.latent_channels)
        self.pose_head = FinalLayer(d, s.pose_target_dim)
        if s.extra_channels:
            extra_pos = aligned_positions(image_pos, grid, s.extra_size // s.extra_patch_size)
            self.extra_embed = PatchEmbed((s.n_future + 1) * s.extra_channels, s.extra_patch_size, d, extra_pos)
            self.extra_head = FinalLayer(d, s.extra_patch_size**2 * s.n_future * s.extra_channels)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """DiT's init (xavier linears, zeroed adaLN and heads); text and pose layers zeroed as the paper."""

        def _basic(module: nn.Module) -> None:
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)

        self.apply(_basic)
        embeds = [self.image_embed] + ([self.extra_embed] if self.spec.extra_channels else [])
        for embed in embeds:
            w = embed.proj.weight.data
            nn.init.xavier_uniform_(w.view(w.shape[0], -1))
            nn.init.zeros_(embed.proj.bias)
        for layer in (self.t_embed.mlp[0], self.t_embed.mlp[2]):
            nn.init.normal_(layer.weight, std=0.02)
        if self.spec.cameras > 1:  # zero: a pretrained image pathway starts unperturbed, and it learns
            nn.init.zeros_(self.camera_embed)
        if self.spec.pose_timestep:
            # Zero output at init: the model starts as the shared-timestep one (also when a shared-noise
            # checkpoint is fine-tuned with independent noise levels).
            nn.init.normal_(self.pose_t_embed.mlp[0].weight, std=0.02)
            nn.init.zeros_(self.pose_t_embed.mlp[2].weight)
        for block in self.blocks:
            nn.init.zeros_(block.adaLN_modulation[-1].weight)
            nn.init.zeros_(block.adaLN_modulation[-1].bias)
        heads = [self.image_head, self.pose_head] + ([self.extra_head] if self.spec.extra_channels else [])
        for head in heads:
            for layer in (head.adaLN_modulation[-1], head.linear):
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)
        nn.init.zeros_(self.text_proj.weight)
        last = self.pose_embed if isinstance(self.pose_embed, PoseLinearEmbed) else self.pose_embed[-1]
        nn.init.zeros_(last.weight)

    def use_position_layout(self, layout: str) -> None:
        """Rebuilds the fixed position tables (not saved with the weights) in another layout."""
        s = self.spec = replace(self.spec, position_layout=layout)
        grid = s.latent_size // s.patch_size
        image_pos = sincos_2d(s.hidden_size, grid, layout)
        self.image_embed.pos.copy_(image_pos[None])
        if s.extra_channels:
            self.extra_embed.pos.copy_(aligned_positions(image_pos, grid, s.extra_size // s.extra_patch_size)[None])

    def attention_mask(
        self, pose_present: Tensor, extra_present: Tensor | None = None, cameras: Tensor | None = None
    ) -> Tensor:
        """(B, 1, L, L) bool, True where query token i may attend to key token j.

        Keys of a missing modality (or camera, `cameras` (B, N)) are blocked for every query; image
        queries may not attend to pose and extra keys unless `image_attends_to_other_modalities`. Every
        token keeps itself as a key, so no row is empty (a missing token's output is discarded).
        """
        s = self.spec
        b, device = pose_present.shape[0], pose_present.device
        n_img = s.image_tokens
        key_ok = torch.ones(b, s.num_tokens, dtype=torch.bool, device=device)
        if cameras is not None:
            key_ok[:, :n_img] = cameras.bool().repeat_interleave(s.camera_tokens, dim=1)
        key_ok[:, n_img] = pose_present
        if s.extra_channels:
            key_ok[:, n_img + 1 :] = extra_present[:, None]
        mask = key_ok[:, None, :].expand(b, s.num_tokens, s.num_tokens).clone()
        if not s.image_attends_to_other_modalities:
            mask[:, :n_img, n_img:] = False
        diagonal = torch.arange(s.num_tokens, device=device)
        mask[:, diagonal, diagonal] = True
        return mask[:, None]

    def _embed_image(self, image: Modality) -> Tensor:
        """(B, (k+1)*C, h, N*h) -> (B, N*T_I, D): each camera patchified on its own, then its embedding."""
        s = self.spec
        noisy = image.noisy
        if len(s.predicted) < s.cameras:  # conditioning-only cameras: their futures are not fed
            noisy = noisy * image_loss_mask(s, None, noisy)
        x = torch.cat([noisy, image.current], dim=1)  # the noisy futures first, the clean current frame last
        b = x.shape[0]
        per_camera = torch.stack(x.chunk(s.cameras, dim=-1), dim=1).flatten(0, 1)  # (B*N, (k+1)*C, h, h)
        tokens = self.image_embed(per_camera).reshape(b, s.image_tokens, -1)
        if s.cameras > 1:
            tokens = tokens + self.camera_embed.repeat_interleave(s.camera_tokens, dim=0)
        return tokens

    def _image_out(self, tokens: Tensor, c: Tensor) -> Tensor:
        """(B, N*T_I, D) -> (B, k*C, h, N*h)."""
        s = self.spec
        b = tokens.shape[0]
        out = self.image_head(tokens, c).reshape(b * s.cameras, s.camera_tokens, -1)
        out = unpatchify(out, s.n_future * s.latent_channels, s.patch_size)  # (B*N, k*C, h, h)
        return torch.cat(out.view(b, s.cameras, *out.shape[1:]).unbind(1), dim=-1)

    def conditioning(
        self, timesteps: Tensor, pose_timesteps: Tensor | None, text: Tensor
    ) -> tuple[Tensor, Tensor, Segments | None]:
        """(c of the image and extra tokens, c of the pose token, the token groups (0: image and extra, 1:
        pose) or None when one c serves every token), each c (B, D): timestep embedding + projected text."""
        s = self.spec
        text_c = self.text_proj(text)
        c = self.t_embed(timesteps) + text_c
        if not s.pose_timestep:
            return c, c, None
        t_pose = timesteps if pose_timesteps is None else pose_timesteps
        if s.timestep_conditioning == "summed":
            c = c + self.pose_t_embed(t_pose)
            return c, c, None
        # The pose token at its own level; pose_t_embed, zero at init, is what it learns beyond the shared
        # embedding, so a shared-noise checkpoint fine-tuned with independent levels starts as itself.
        c_pose = self.t_embed(t_pose) + self.pose_t_embed(t_pose) + text_c
        n_img = s.image_tokens
        segments = ((0, n_img, 0), (n_img, n_img + 1, 1)) + (((n_img + 1, s.num_tokens, 0),) if s.extra_tokens else ())
        return c, c_pose, segments

    def forward(
        self, x: dict[str, Modality], timesteps: Tensor, text: Tensor, pose_timesteps: Tensor | None = None
    ) -> dict[str, Tensor]:
        """x: {IMAGE, POSE[, EXTRA]: Modality}; timesteps (B,): the noise level of the image (and extra)
        modality, of all modalities for a shared-timestep model; pose_timesteps (B,): the pose's own level,
        read only by a model built with `pose_timestep` (None: the same as `timesteps`); text (B, text_dim).
        Returns the estimate of each modality, shaped like its noisy input."""
        s = self.spec
        image, pose = x[IMAGE], x[POSE]
        extra = x.get(EXTRA) if s.extra_channels else None
        # Channel order as the authors: the noisy futures first, the clean current frame last.
        tokens = [self._embed_image(image)]  # (B, N*T_I, D)
        main_now = image.current[..., : s.latent_size]  # the main camera's current latent (B, C, h, h)
        pose_in = [pose.noisy, pose.current] + ([self.keypoints(main_now)] if s.pose_keypoints else [])
        tokens.append(self.pose_embed(torch.cat(pose_in, dim=1))[:, None])  # (B, 1, D)
        if s.extra_channels:
            tokens.append(self.extra_embed(torch.cat([extra.noisy, extra.current], dim=1)))  # (B, T_E, D)
        h = torch.cat(tokens, dim=1)  # (B, L, D)
        c, c_pose, segments = self.conditioning(timesteps, pose_timesteps, text)  # (B, D) each
        mask = self.attention_mask(pose.present.bool(), extra.present.bool() if extra is not None else None,
                                   image.cameras)
        per_group = c if segments is None else torch.stack([c, c_pose], dim=1)  # (B, D) or (B, 2, D)
        for block in self.blocks:
            h = block(h, per_group, mask, segments)
        n_img = s.image_tokens
        out = {
            IMAGE: self._image_out(h[:, :n_img], c),
            POSE: self.pose_head(h[:, n_img : n_img + 1], c_pose)[:, 0],
        }
        if s.extra_channels:
            out[EXTRA] = unpatchify(
                self.extra_head(h[:, n_img + 1 :], c), s.n_future * s.extra_channels, s.extra_patch_size
            )
        return out
