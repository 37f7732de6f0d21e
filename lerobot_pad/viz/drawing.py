"""Drawing and saving pictures of imagined futures: tiles, the current | imagined (| true) grid, PNG and
MP4 files written atomically."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from torch import Tensor

from lerobot_pad.atomic import replacing

SEPARATOR = 4  # pixels between tiles
GREY = 200  # a true future frame that does not exist (past the end of an episode)


def to_uint8(images: Tensor, size: int) -> np.ndarray:
    """(N, 3, H, W) in [0, 1] -> (N, size, size * W / H, 3) uint8: resized to a common tile height, the
    aspect kept (several cameras side by side make a wide tile)."""
    import torch.nn.functional as F  # noqa: N812

    from lerobot_pad.model.image_encoders import resize

    images = images.float().cpu()
    h, w = images.shape[-2:]
    if h == w:
        images = resize(images, size)
    else:
        images = F.interpolate(images, size=(size, round(size * w / h)), mode="bilinear", antialias=True,
                               align_corners=False)
    return (images.clamp(0, 1).permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)


def imagination_grid(
    current: Tensor, predicted: Tensor, truth: Tensor | None = None, truth_valid: Tensor | None = None, tile: int = 128
) -> np.ndarray:
    """One sample as a picture. current (3, H, W); predicted (k, 3, h, w); truth (k, 3, H, W) or None;
    truth_valid (k,) bool: which true frames exist (False past the end of an episode).

    Row 1: the current frame, then the k imagined future frames. Row 2 (with truth): blank, then the
    true future frames (grey where the episode had ended). Always the same size for the same k. Tiles are
    `tile` high and as wide as the frames' aspect says (several cameras side by side: wider).
    Returns (rows*tile + gaps, (k+1)*width + gaps, 3) uint8 on a white background.
    """
    k = predicted.shape[0]
    imagined = to_uint8(predicted, tile)
    width = imagined.shape[2]
    rows = [[_fit(to_uint8(current[None], tile)[0], width), *imagined]]
    if truth is not None:
        true_tiles = np.stack([_fit(t, width) for t in to_uint8(truth, tile)])
        if truth_valid is not None:
            true_tiles[~truth_valid.cpu().numpy().astype(bool)] = GREY
        rows.append([np.full((tile, width, 3), 255, np.uint8), *true_tiles])
    step_y, step_x = tile + SEPARATOR, width + SEPARATOR
    grid = np.full((len(rows) * step_y - SEPARATOR, (k + 1) * step_x - SEPARATOR, 3), 255, np.uint8)
    for r, row in enumerate(rows):
        for c, image in enumerate(row):
            grid[r * step_y : r * step_y + tile, c * step_x : c * step_x + width] = image
    return grid


def _fit(image: np.ndarray, width: int) -> np.ndarray:
    """A tile cut or padded (white) to `width`, for frames whose aspect differs from the imagined ones'."""
    if image.shape[1] >= width:
        return image[:, :width]
    return np.pad(image, ((0, 0), (0, width - image.shape[1]), (0, 0)), constant_values=255)


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Writes (H, W, 3) uint8 as a PNG (never a half-written picture); returns the path."""
    from PIL import Image

    with replacing(path) as tmp:
        Image.fromarray(image).save(tmp, format="PNG")
    return Path(path)


def save_mp4(frames: Sequence[np.ndarray], path: str | Path, fps: int = 4) -> Path:
    """Writes (H, W, 3) uint8 frames as an H.264 MP4 (cropped to even sizes, atomically); returns the path."""
    try:
        import imageio.v2 as imageio
    except ModuleNotFoundError as error:
        raise ModuleNotFoundError("Videos need imageio: pip install 'lerobot_policy_pad[viz]'.") from error

    # even sizes for yuv420p
    h, w = (frames[0].shape[0] // 2) * 2, (frames[0].shape[1] // 2) * 2
    with replacing(path, suffix=".mp4") as tmp, imageio.get_writer(
        tmp, fps=fps, codec="libx264", macro_block_size=1, quality=8
    ) as writer:
        for frame in frames:
            writer.append_data(frame[:h, :w])
    return Path(path)
