"""The DiT sizes a PAD config names with `model_size`: the paper's, DiT's S sizes and the CPU presets."""

from __future__ import annotations

# (depth, hidden size, heads, patch size). The paper's sizes (appendix table) and DiT's S sizes, plus
# presets small enough to train on a laptop CPU. Any field can be overridden one by one. A patch token
# carries (k+1) x latent channels x patch^2 numbers: they must fit in the hidden size, or the denoiser
# cannot reproduce the noise at high noise levels (tiny with patch 4 on pixels: 192 > 128, and its
# imagined frames stayed noise), hence tiny's patch 2. "compact" keeps patch 4 and widens the tokens to
# fit them (192 = 192): 65 tokens instead of tiny's 257, a cheaper step for more weights (docs/results.md).
MODEL_SIZES: dict[str, tuple[int, int, int, int]] = {
    "XL/2": (28, 1152, 16, 2),
    "XL/4": (28, 1152, 16, 4),
    "XL/8": (28, 1152, 16, 8),
    "L/2": (24, 1024, 16, 2),
    "L/4": (24, 1024, 16, 4),
    "B/2": (12, 768, 12, 2),
    "B/4": (12, 768, 12, 4),
    "S/2": (12, 384, 6, 2),
    "S/4": (12, 384, 6, 4),
    "small": (8, 256, 8, 4),
    "compact": (4, 192, 4, 4),
    "tiny": (4, 128, 4, 2),
}
CPU_PRESETS = ("small", "compact", "tiny")
